"""The conventional two-level GA (the paper's baseline): whole generations evaluated in
parallel, tournament selection, BLX crossover, mutation and two elites, for a fixed number of
generations; then it ends the run. Same operators as the GA improver, so the comparison is of
the architecture, not of the operators."""

from __future__ import annotations

import numpy as np

from agents.search.base import Context
from agents.search.ga import GAImprover
from agents.search.space import latin_hypercube
from population_store.protocol import Member, RunConfig
from population_store.ranking import sort_members

ELITES = 2


class BaselineGA:
    kind = "baseline"

    def __init__(self, seed: int, population: int = 30, generations: int = 11) -> None:
        self.rng = np.random.default_rng(seed)
        self.population, self.generations = population, generations
        self.generation = 0
        self.current: list[Member] = []
        self.operators = GAImprover(screen=False)  # the paper's GA: no energy screen

    def configure(self, config: RunConfig) -> None:
        self.population, self.generations = config.population_size, config.generations

    def next_generation(self, ctx: Context) -> list[list[float]]:
        if self.generation == 0 or len(self.current) < 2:
            return [ctx.space.from_unit(u) for u in latin_hypercube(self.rng, self.population)]
        elites = [m.params for m in self.current[:ELITES]]
        return elites + self.operators.children(self.current, ctx, n=self.population - len(elites))

    def step(self, ctx: Context) -> None:
        if self.generation >= self.generations:
            ctx.stop(f"baseline: {self.generations} generations of {self.population}")
            return
        results = ctx.evaluate(self.next_generation(ctx))
        self.current = sort_members([m for m in results if m is not None])
        self.generation += 1
