"""Constructor: Latin-hypercube plans until the population holds n feasible members.

A depot's niche seeds (the destroyer keeps each depot's best ``destroyer.NICHE`` members,
feasible first, then the least infeasible: ``niche_keys``) that are infeasible do not count:
while they hold places, the constructor goes on sampling as many plans as the pool is short of
feasible ones (a trickle of one or two a step), fresh starts for the GA. On scenario 1,
where depot 3 never yields a feasible plan and depot 1 rarely does but holds the best ones, that
trickle is what finds depot 1 (measured: with the seeds counted as filled, 3 of 4 seeds stayed
on depot 2). After a whole pool's worth of plans it samples two at a time: the destroyer's
clearing keeps the pool short of n feasible members most of the time, and at eight a step the
constructor took about 30% of an asynchronous run's evaluations on scenario 1, where random
plans are almost never feasible.

Each plan is screened for the UGV's energy (``ParamSpace.over_energy_mj``, no solver needed): a
plan over it has its stops and waits drawn again, its depot kept, up to TRIES times, and the
least over of them is sent when none fits. On scenario 1 only 8% of random depot-1 plans are
within the energy, and 5 of 6 of those were feasible; depot 1 holds that scenario's best basin,
which runs that never had a feasible depot-1 plan missed."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from agents.search.base import Context
from agents.search.space import DEPOT, latin_hypercube

BATCH = 8
TRICKLE = 2  # plans a step once the constructor has sampled a whole initial pool
TRIES = 200  # draws of a plan's stops and waits for one within the UGV's energy


class Constructor:
    kind = "constructor"

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.sampled = 0

    def proposals(self, ctx: Context) -> list[list[float]]:
        short = ctx.capacity - sum(m.feasible for m in ctx.population())
        if short <= 0:
            return []
        left = ctx.capacity - self.sampled  # of the initial pool
        n = min(short, BATCH, left) if left > 0 else min(short, TRICKLE)
        self.sampled += n
        return [self.within_energy(ctx, u) for u in latin_hypercube(self.rng, n)]

    def within_energy(self, ctx: Context, u: np.ndarray) -> list[float]:
        """The plan of a unit point, its stops and waits drawn again while it is over the
        UGV's energy (the depot's third of the cube kept); the least over when none fits."""

        def draws() -> Iterator[list[float]]:
            v = u
            for _ in range(TRIES):
                yield ctx.space.from_unit(v)
                v = v.copy()
                v[:DEPOT] = self.rng.random(DEPOT)

        return ctx.space.first_within_energy(draws())

    def step(self, ctx: Context) -> None:
        batch = self.proposals(ctx)
        if batch:
            ctx.evaluate(batch)
        else:
            ctx.wait_for_change(2.0)
