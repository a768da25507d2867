"""Nelder-Mead improver: a simplex over the six continuous genes (bounded; the depot held),
each function value an evaluation job, two at a time (``polish``). Each polish starts from the
best member it has not polished yet among the overall best, the best of each depot and the next
few: re-polishing an unchanged best wastes the budget, and the best of another depot may sit
in a better basin. When all of those are done it restarts from one of them with a fresh random
simplex, so ties and plateaus do not stall it. A plan that ties with a polished start of its
depot counts as polished (``Polished``). A vertex over the UGV's energy
(``ParamSpace.over_energy_mj``) is given ``screened``'s value without an evaluation: the
simplex walks along the energy's edge, where the best plans are, and a polish spends its
MAX_EVALS on plans within it."""

from __future__ import annotations

import contextlib
from collections.abc import Callable

import numpy as np

from agents.search.base import Context, penalised, screened, warmed_up
from agents.search.space import DEPOT
from population_store.protocol import Member
from population_store.ranking import IMPROVEMENT_MIN

MAX_EVALS = 40
# A polish also ends after this many evaluations without an improvement (two simplexes' worth):
# on scenario 2 (asynchronous dev seed 101) a polish from d2's 28.07 spent its 40 evaluations
# on plans that tie it (flat in w1 and stop 1 there) while d3's best waited for a polish.
STALL_EVALS = 14
CALLS = 4 * MAX_EVALS  # the simplex's function values in all, screened ones included
XATOL, FATOL = 1e-3, 0.01  # converged: every vertex this close to the best, in genes and value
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
    # A polish from the run's best asks for its jobs at priority 1, to be leased first. A polish
    # is a short walk: in lockstep, where it runs whole in one turn, it took scenario 2 (dev seed
    # 100) from 42.1 to 24.7 in 27 evaluations. Asynchronous, one job at a time in turns with
    # three other agents, the same walk took four times as long and its start went stale under
    # it. Two jobs at a time (``polish``) at the front of the queue give it both workers while it
    # walks from the best, as the lockstep does; the others' jobs fill the gaps between its
    # steps. A polish from anything else (another depot's best, the next few, a restart) waits
    # its turn: always first, the NM took half a run's evaluations and scenario 3, whose basin
    # the compass's wait transfers find, got slower (dev seeds 100-109: median time to the GA's
    # final 0.59 of the GA's time against 0.34 and 0.44 on scenarios 1 and 2).

    def __init__(self) -> None:
        self.polished = Polished()

    def choose(self, feasible: list[Member], rng: np.random.Generator) -> Member:
        candidates = start_candidates(feasible)
        for m in candidates:
            if m not in self.polished:
                return m
        return candidates[int(rng.integers(len(candidates)))]

    def step(self, ctx: Context) -> None:
        everyone = ctx.population()
        pop = [m for m in everyone if m.feasible]
        if not pop or not warmed_up(everyone):
            ctx.wait_for_change(2.0)
            return
        space, rng = ctx.space, ctx.rng
        best = self.choose(pop, rng)
        self.polished.add(best)
        ctx.priority = 1 if best.key == pop[0].key else 0
        depot = best.params[DEPOT]
        x0 = np.array(best.params[:DEPOT])
        span = space.span[:DEPOT]
        steps = rng.choice([-1.0, 1.0], DEPOT) * SIMPLEX_SCALE * span * rng.uniform(0.5, 1.5, DEPOT)
        steps = inward(x0, steps, space.low[:DEPOT], space.high[:DEPOT])
        simplex = np.vstack([x0, x0 + np.diag(steps)])
        simplex = np.clip(simplex, space.low[:DEPOT], space.high[:DEPOT])

        walk_best, since, spent = penalised(best), 0, 0

        def f(xs: list[np.ndarray]) -> list[float]:
            """The values of a batch of points: screened ones without an evaluation, the rest
            evaluated together; raises _Stalled once the polish is spent or stalled."""
            nonlocal walk_best, since, spent
            if spent >= MAX_EVALS or since >= STALL_EVALS:
                raise _Stalled
            plans = [space.clip([*x, depot]) for x in xs]
            values = [screened(o) if (o := space.over_energy_mj(p)) > 0.0 else None for p in plans]
            todo = [i for i, v in enumerate(values) if v is None]
            if todo:
                spent += len(todo)
                for i, m in zip(todo, ctx.evaluate([plans[i] for i in todo]), strict=True):
                    values[i] = penalised(m)
                    if values[i] < walk_best - IMPROVEMENT_MIN:
                        walk_best, since = values[i], 0
                    else:
                        since += 1
            return values

        with contextlib.suppress(_Stalled):
            polish(
                f, simplex, [penalised(best), *f(list(simplex[1:]))], space.low[:DEPOT], space.high[:DEPOT]
            )


def inward(x0: np.ndarray, steps: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """``steps`` from ``x0``, each turned round where it would leave the bounds. Why: a step out
    of the box clipped back to ``x0``'s own value, and a simplex with two vertices equal in a
    gene never moves that gene (every move is a combination of vertices): from a wait at its
    bound, as scenario 2's plateau plans are (w2 = 2), half the polishes could not change it."""
    out = (x0 + steps > high) | (x0 + steps < low)
    return np.where(out, -steps, steps)


def polish(
    f: Callable[[list[np.ndarray]], list[float]],
    simplex: np.ndarray,
    values: list[float],
    low: np.ndarray,
    high: np.ndarray,
) -> None:
    """Nelder-Mead from ``simplex`` (its vertices' ``values`` known), within the bounds, until
    CALLS function values or convergence; ``f`` may end it by raising. The reflection and the
    expansion are asked together: the expansion is wasted when the reflection does not beat the
    best, but the step takes one round of the workers instead of two."""
    x = np.array(simplex, dtype=float)
    v = np.array(values, dtype=float)
    calls = len(v) - 1
    while calls < CALLS:
        order = np.argsort(v, kind="stable")
        x, v = x[order], v[order]
        if np.max(np.abs(x[1:] - x[0])) <= XATOL and np.max(np.abs(v[1:] - v[0])) <= FATOL:
            return
        c = x[:-1].mean(axis=0)
        xr = np.clip(2 * c - x[-1], low, high)
        xe = np.clip(3 * c - 2 * x[-1], low, high)
        fr, fe = f([xr, xe])
        calls += 2
        if fr < v[0]:
            x[-1], v[-1] = (xe, fe) if fe < fr else (xr, fr)
        elif fr < v[-2]:
            x[-1], v[-1] = xr, fr
        else:
            outside = fr < v[-1]
            xc = np.clip(c + 0.5 * ((xr if outside else x[-1]) - c), low, high)
            (fc,) = f([xc])
            calls += 1
            if (fc <= fr) if outside else (fc < v[-1]):
                x[-1], v[-1] = xc, fc
            else:  # shrink towards the best
                x[1:] = x[0] + 0.5 * (x[1:] - x[0])
                v[1:] = f(list(x[1:]))
                calls += len(x) - 1


class _Stalled(Exception):
    """Raised from the objective to end a polish that has stopped improving."""
