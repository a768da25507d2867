"""Constructor: Latin-hypercube plans until the population holds n feasible members."""

from __future__ import annotations

from agents.search.base import Context

BATCH = 8


class Constructor:
    kind = "constructor"

    def __init__(self, seed: int) -> None:
        from scipy.stats import qmc  # heavy: imported by the one process that samples

        self.sampler = qmc.LatinHypercube(d=7, seed=seed)

    def proposals(self, ctx: Context) -> list[list[float]]:
        feasible = sum(m.feasible for m in ctx.population())
        short = ctx.capacity - feasible
        if short <= 0:
            return []
        return [ctx.space.from_unit(u) for u in self.sampler.random(min(short, BATCH))]

    def step(self, ctx: Context) -> None:
        batch = self.proposals(ctx)
        if batch:
            ctx.evaluate(batch)
        else:
            ctx.wait_for_change(2.0)
