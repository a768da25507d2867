"""GA improver: tournament selection, blend crossover, Gaussian mutation; the depot is an
integer gene inherited from a parent or mutated to another depot. The two parents are two
members, and share a depot where the pool allows: each depot has its own basin (model note),
so blending the stops and waits of plans from two depots mostly lands between basins.

A child over the UGV's energy (``ParamSpace.over_energy_mj``) is bred again, up to TRIES times,
and the least over is sent when none fits: the best plans sit on the energy's edge, so many
children of two of them fall over it, and each would cost an evaluation to learn what the
roads already say. The paper's GA (the baseline) breeds without the screen."""

from __future__ import annotations

import numpy as np

from agents.search.base import Context
from agents.search.space import DEPOT
from population_store.protocol import Member

BATCH = 4
TOURNAMENT = 3
ALPHA = 0.3  # BLX-alpha
MUTATION_RATE = 0.2
MUTATION_SIGMA = 0.1  # of each gene's range
DEPOT_MUTATION = 0.1
TRIES = 20  # breedings of a child for one within the UGV's energy


class GAImprover:
    kind = "ga"

    def __init__(self, screen: bool = True) -> None:
        self.screen = screen

    def children(self, pop: list[Member], ctx: Context, n: int = BATCH) -> list[list[float]]:
        return [self._child(pop, ctx) for _ in range(n)]

    def _child(self, pop: list[Member], ctx: Context) -> list[float]:
        """A child within the UGV's energy if one of TRIES is (with the screen on)."""
        if not self.screen:
            return self._breed(pop, ctx)
        return ctx.space.first_within_energy(self._breed(pop, ctx) for _ in range(TRIES))

    def _breed(self, pop: list[Member], ctx: Context) -> list[float]:
        rng, space = ctx.rng, ctx.space
        first = self._select(pop, rng)
        others = [m for m in pop if m.key != first.key] or pop
        same = [m for m in others if m.params[DEPOT] == first.params[DEPOT]]
        a = np.array(first.params)
        b = np.array(self._select(same or others, rng).params)
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        d = hi - lo
        child = rng.uniform(lo - ALPHA * d, hi + ALPHA * d)
        child[DEPOT] = a[DEPOT] if rng.random() < 0.5 else b[DEPOT]
        # The Gaussian moves the six real genes only: on the depot it changed it now and then
        # past DEPOT_MUTATION, and a depot nudged below its integer made the mutation below
        # "to another depot" pick the same one (int(1.9) is 1, the depot 2).
        mutate = rng.random(7) < MUTATION_RATE
        mutate[DEPOT] = False
        child = child + mutate * rng.normal(0.0, MUTATION_SIGMA, 7) * space.span
        if rng.random() < DEPOT_MUTATION:
            child[DEPOT] = rng.choice([d for d in space.depots if d != round(child[DEPOT])])
        return space.clip(space.reflect(child))

    @staticmethod
    def _select(pop: list[Member], rng: np.random.Generator) -> Member:
        """Tournament on rank: the population is sorted best first."""
        picks = rng.integers(0, len(pop), TOURNAMENT)
        return pop[int(picks.min())]

    def step(self, ctx: Context) -> None:
        pop = ctx.population()
        if len(pop) < 2:
            ctx.wait_for_change(2.0)
            return
        ctx.evaluate(self.children(pop, ctx))
