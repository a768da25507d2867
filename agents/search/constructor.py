"""Constructor: Latin-hypercube plans until the population holds n feasible members.

A depot's niche seeds, which the destroyer keeps while that depot has no feasible plan, do not
count: while they hold places, the constructor goes on sampling as many plans as the pool is
short of feasible ones (a trickle of one or two a step), fresh starts for the GA. On scenario 1,
where depot 3 never yields a feasible plan and depot 1 rarely does but holds the best ones, that
trickle is what finds depot 1 (measured: with the seeds counted as filled, 3 of 4 seeds stayed
on depot 2). After a whole pool's worth of plans it samples two at a time: the destroyer's
clearing keeps the pool short of n feasible members most of the time, and at eight a step the
constructor took about 30% of an asynchronous run's evaluations on scenario 1, where random
plans are almost never feasible."""

from __future__ import annotations

import numpy as np

from agents.search.base import Context
from agents.search.space import latin_hypercube

BATCH = 8
TRICKLE = 2  # plans a step once the constructor has sampled a whole initial pool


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
        return [ctx.space.from_unit(u) for u in latin_hypercube(self.rng, n)]

    def step(self, ctx: Context) -> None:
        batch = self.proposals(ctx)
        if batch:
            ctx.evaluate(batch)
        else:
            ctx.wait_for_change(2.0)
