"""Nelder-Mead improver: scipy's simplex from the current best over the six continuous
genes (bounded; the depot held), each function value an evaluation job; restarts from
the new best, with a randomised initial simplex so that ties and plateaus do not stall it."""

from __future__ import annotations

import numpy as np

from agents.search.base import Context, penalised
from agents.search.space import DEPOT

MAX_EVALS = 40
SIMPLEX_SCALE = 0.1  # of each gene's range


class NelderMeadImprover:
    kind = "nm"

    def step(self, ctx: Context) -> None:
        from scipy.optimize import minimize  # heavy: imported by the one process that uses it

        pop = [m for m in ctx.population() if m.feasible]
        if not pop:
            ctx.wait_for_change(2.0)
            return
        best = pop[0]
        space, rng = ctx.space, ctx.rng
        depot = best.params[DEPOT]
        x0 = np.array(best.params[:DEPOT])
        span = space.span[:DEPOT]
        steps = rng.choice([-1.0, 1.0], DEPOT) * SIMPLEX_SCALE * span * rng.uniform(0.5, 1.5, DEPOT)
        simplex = np.vstack([x0, x0 + np.diag(steps)])
        simplex = np.clip(simplex, space.low[:DEPOT], space.high[:DEPOT])

        def f(x: np.ndarray) -> float:
            (m,) = ctx.evaluate([space.clip([*x, depot])])
            return penalised(m)

        minimize(
            f,
            x0,
            method="Nelder-Mead",
            bounds=list(zip(space.low[:DEPOT], space.high[:DEPOT], strict=True)),
            options={"maxfev": MAX_EVALS, "initial_simplex": simplex, "xatol": 1e-3, "fatol": 0.01},
        )
