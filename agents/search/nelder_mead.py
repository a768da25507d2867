"""Nelder-Mead improver: scipy's simplex over the six continuous genes (bounded; the depot
held), each function value an evaluation job. Each polish starts from the best member it has
not polished yet among the overall best, the best of each depot and the next few: re-polishing
an unchanged best wastes the budget, and the best of another depot may sit in a better basin.
When all of those are done it restarts from one of them with a fresh random simplex, so ties
and plateaus do not stall it. A plan that ties with a polished start of its depot counts as
polished (``Polished``). A vertex over the UGV's energy (``ParamSpace.over_energy_mj``) is
given ``screened``'s value without an evaluation: the simplex walks along the energy's edge,
where the best plans are, and a polish spends its MAX_EVALS on plans within it."""

from __future__ import annotations

import contextlib

import numpy as np

from agents.search.base import Context, penalised, screened
from agents.search.space import DEPOT
from population_store.protocol import Member
from population_store.ranking import IMPROVEMENT_MIN

MAX_EVALS = 40
# A polish also ends after this many evaluations without an improvement (two simplexes' worth):
# on scenario 2 (asynchronous dev seed 101) a polish from d2's 28.07 spent its 40 evaluations
# on plans that tie it (flat in w1 and stop 1 there) while d3's best waited for a polish.
STALL_EVALS = 14
CALLS = 4 * MAX_EVALS  # the simplex's function values in all, screened ones included
SIMPLEX_SCALE = 0.1  # of each gene's range
TOP = 4  # the next best members a polish may start from


class Polished:
    """The plans a local search has started from (or walked to). A feasible plan of the same
    depot whose objective is within IMPROVEMENT_MIN of one of them counts as polished too: it
    is the same plateau. Measured on scenario 2 (asynchronous dev seed 101): the NM's walk left
    fourteen d2 plans at 28.07 that differ in w1 alone, each a new best by its total time; the
    NM and the compass polished them in turn, d3's best (32.65) was never polished, and the run
    stopped at 28.07 where d3's basin ends at 24.7."""

    def __init__(self) -> None:
        self.keys: set[str] = set()
        self.values: dict[float, list[float]] = {}

    def add(self, m: Member) -> None:
        self.keys.add(m.key)
        if m.feasible:
            self.values.setdefault(m.params[DEPOT], []).append(m.objective_min)

    def __contains__(self, m: Member) -> bool:
        if m.key in self.keys:
            return True
        ties = self.values.get(m.params[DEPOT], ()) if m.feasible else ()
        return any(abs(v - m.objective_min) <= IMPROVEMENT_MIN for v in ties)


def start_candidates(feasible: list[Member]) -> list[Member]:
    """Of a feasible population sorted best first: the best, then each other depot's best, then
    the next TOP members not listed yet, in that order."""
    out = feasible[:1]
    for m in feasible:
        if all(m.params[DEPOT] != o.params[DEPOT] for o in out):
            out.append(m)
    keys = {m.key for m in out}
    return out + [m for m in feasible[1 : 1 + TOP] if m.key not in keys]


class NelderMeadImprover:
    kind = "nm"
    # No priority: the store leases by turns among the agents, so its one job at a time waits
    # for at most one job of each other agent (in submission order alone it got 45 of 380).

    def __init__(self) -> None:
        self.polished = Polished()

    def choose(self, feasible: list[Member], rng: np.random.Generator) -> Member:
        candidates = start_candidates(feasible)
        for m in candidates:
            if m not in self.polished:
                return m
        return candidates[int(rng.integers(len(candidates)))]

    def step(self, ctx: Context) -> None:
        from scipy.optimize import minimize  # heavy: imported by the one process that uses it

        pop = [m for m in ctx.population() if m.feasible]
        if not pop:
            ctx.wait_for_change(2.0)
            return
        space, rng = ctx.space, ctx.rng
        best = self.choose(pop, rng)
        self.polished.add(best)
        depot = best.params[DEPOT]
        x0 = np.array(best.params[:DEPOT])
        span = space.span[:DEPOT]
        steps = rng.choice([-1.0, 1.0], DEPOT) * SIMPLEX_SCALE * span * rng.uniform(0.5, 1.5, DEPOT)
        simplex = np.vstack([x0, x0 + np.diag(steps)])
        simplex = np.clip(simplex, space.low[:DEPOT], space.high[:DEPOT])

        walk_best, since, spent = penalised(best), 0, 0

        def f(x: np.ndarray) -> float:
            nonlocal walk_best, since, spent
            params = space.clip([*x, depot])
            over = space.over_energy_mj(params)
            if over > 0.0:
                return screened(over)
            if spent >= MAX_EVALS:
                raise _Stalled
            spent += 1
            (m,) = ctx.evaluate([params])
            value = penalised(m)
            if value < walk_best - IMPROVEMENT_MIN:
                walk_best, since = value, 0
            else:
                since += 1
                if since >= STALL_EVALS:
                    raise _Stalled
            return value

        with contextlib.suppress(_Stalled):
            minimize(
                f,
                x0,
                method="Nelder-Mead",
                bounds=list(zip(space.low[:DEPOT], space.high[:DEPOT], strict=True)),
                options={"maxfev": CALLS, "initial_simplex": simplex, "xatol": 1e-3, "fatol": 0.01},
            )


class _Stalled(Exception):
    """Raised from the objective to end a polish that has stopped improving."""
