"""Constructor: Latin-hypercube plans until the population holds n feasible members (a
depot's niche seeds, kept infeasible by the destroyer, count as filled: else it would sample
for the whole run, and the destroyer trim every sample again)."""

from __future__ import annotations

from agents.search.base import Context
from agents.search.destroyer import niche_keys

BATCH = 8


class Constructor:
    kind = "constructor"

    def __init__(self, seed: int) -> None:
        from scipy.stats import qmc  # heavy: imported by the one process that samples

        self.sampler = qmc.LatinHypercube(d=7, seed=seed)

    def proposals(self, ctx: Context) -> list[list[float]]:
        pop = ctx.population()
        filled = {m.key for m in pop if m.feasible} | niche_keys(pop, ctx.capacity)
        short = ctx.capacity - len(filled)
        if short <= 0:
            return []
        return [ctx.space.from_unit(u) for u in self.sampler.random(min(short, BATCH))]

    def step(self, ctx: Context) -> None:
        batch = self.proposals(ctx)
        if batch:
            ctx.evaluate(batch)
        else:
            ctx.wait_for_change(2.0)
