"""Destroyer: drops infeasible and crowded members and trims the population to capacity."""

from __future__ import annotations

import numpy as np

from agents.search.base import Context
from agents.search.space import DEPOT
from population_store.protocol import Member
from population_store.ranking import FAILED_DROPPED

STOP_TOL_KM = 0.010
OBJECTIVE_TOL_MIN = 0.01
CROWD = 0.05  # of each gene's range: plans this close share a niche, and only its best stays
NICHE = 2  # the best members of each start depot (feasible first) survive trimming


def near_duplicate(a: Member, b: Member) -> bool:
    """The architecture note's duplicate: same objective within 0.01 min, stops within 10 m,
    waits and depot equal."""
    pa, pb = a.params, b.params
    return (
        abs(a.objective_min - b.objective_min) <= OBJECTIVE_TOL_MIN
        and ((pa[0] - pb[0]) ** 2 + (pa[1] - pb[1]) ** 2) ** 0.5 <= STOP_TOL_KM
        and ((pa[2] - pb[2]) ** 2 + (pa[3] - pb[3]) ** 2) ** 0.5 <= STOP_TOL_KM
        and pa[4:] == pb[4:]
    )


def same_niche(a: Member, b: Member, span: np.ndarray) -> bool:
    """Same depot, and each stop coordinate and wait within CROWD of its range of the other's.

    This is clearing (Petrowski 1996), not only duplicate removal: a polish leaves a trail of
    plans a few metres or a minute apart, each a little better than the last, and with a pool
    sorted best first that trail took the whole pool (measured on scenario 3: 26 of 31 members
    within 0.12 min, all one plateau), so the GA bred only from it and the run converged there.
    Clearing keeps the best of the trail and leaves the rest of the pool to other basins (the
    constructor refills it with fresh plans). A near duplicate always shares a niche, also
    where 10 m is more than 5% of a range (scenario 3's stop-2 x range is 50 m wide)."""
    if near_duplicate(a, b):
        return True
    pa, pb = np.asarray(a.params), np.asarray(b.params)
    if pa[DEPOT] != pb[DEPOT]:
        return False
    return bool(np.all(np.abs(pa[:DEPOT] - pb[:DEPOT]) <= CROWD * span[:DEPOT] + 1e-9))


class Crowding:
    """``same_niche`` of every pair of members, computed at once over arrays, and the members
    kept so far. Why: the destroyer clears the pool on every change, and a pair at a time took
    3.6 ms a call with 31 members (a recorded scenario 2 run replayed: 3.5 s of CPU in 984
    calls, against 0.24 s this way, the same drops), taken on two cores from the workers'
    solves. A test checks it against ``same_niche``."""

    def __init__(self, members: list[Member], span: np.ndarray) -> None:
        p = np.array([m.params for m in members], dtype=float).reshape(len(members), DEPOT + 1)
        obj = np.array([m.objective_min for m in members], dtype=float)
        tol = CROWD * np.asarray(span, dtype=float)[:DEPOT] + 1e-9
        d = p[:, None, :] - p[None, :, :]
        niche = (d[..., DEPOT] == 0) & np.all(np.abs(d[..., :DEPOT]) <= tol, axis=-1)
        duplicate = (
            (np.abs(obj[:, None] - obj[None, :]) <= OBJECTIVE_TOL_MIN)
            & (np.hypot(d[..., 0], d[..., 1]) <= STOP_TOL_KM)
            & (np.hypot(d[..., 2], d[..., 3]) <= STOP_TOL_KM)
            & np.all(d[..., 4:] == 0, axis=-1)
        )
        self.rows: list[list[bool]] = (niche | duplicate).tolist()
        self.kept: list[int] = []

    def keep(self, i: int) -> None:
        self.kept.append(i)

    def crowded(self, i: int) -> bool:
        """Whether member ``i`` shares a niche with a kept one (``same_niche``)."""
        row = self.rows[i]
        return any(row[j] for j in self.kept)


def niche_keys(members: list[Member], capacity: int) -> set[str]:
    """The best members of each depot, of a population sorted best first: feasible ones first,
    then the least infeasible (seeds from which the GA may repair a depot whose plans mostly
    exceed the UGV's energy); never a failed evaluation. min(NICHE, capacity // 6) a depot, so
    that the niches never take more than half of the pool."""
    size = min(NICHE, capacity // 6)
    seen: dict[float, int] = {}
    keys = set()
    for m in members:
        if m.dropped >= FAILED_DROPPED:
            continue
        if seen.get(m.params[DEPOT], 0) < size:
            seen[m.params[DEPOT]] = seen.get(m.params[DEPOT], 0) + 1
            keys.add(m.key)
    return keys


def to_remove(members: list[Member], capacity: int, span: np.ndarray) -> tuple[list[str], str]:
    """Keys to drop from a population sorted best first, and why (the paper's destroyer):
    infeasible members, all but the best of each niche (same_niche; ``span`` is each gene's
    range), and the worst beyond capacity.

    Infeasible members go only once the population holds two feasible ones (or its capacity,
    if smaller), so the GA always has parents early on. The niches (niche_keys) are spared from both that
    and trimming to capacity: the depot decides the basin (model note), and a pool that lost a
    depot early can never come back to it.
    """
    feasible = [m for m in members if m.feasible]
    drop: list[str] = []
    reasons = []
    spared = niche_keys(members, capacity)
    if len(feasible) >= min(capacity, 2):
        infeasible = [m.key for m in members if not m.feasible and m.key not in spared]
        drop += infeasible
        if infeasible:
            reasons.append(f"{len(infeasible)} infeasible")
    crowded = 0
    crowds = Crowding(members, span)
    dropping = set(drop)
    for i, m in enumerate(members):
        if m.key in dropping:
            continue
        if crowds.crowded(i):
            drop.append(m.key)
            crowded += 1
        else:
            crowds.keep(i)
    kept = [members[i] for i in crowds.kept]
    if crowded:
        reasons.append(f"{crowded} crowded")
    if len(kept) > capacity:
        spared = niche_keys(kept, capacity)  # again: a crowded member must not hold a niche's place
        room = capacity - len(spared)
        worst = []
        for m in kept:
            if m.key in spared:
                continue
            if room > 0:
                room -= 1
            else:
                worst.append(m.key)
        drop += worst
        reasons.append(f"{len(worst)} beyond capacity {capacity}")
    return drop, ", ".join(reasons)


class Destroyer:
    kind = "destroyer"

    def step(self, ctx: Context) -> None:
        keys, reason = to_remove(ctx.population(), ctx.capacity, ctx.space.span)
        if keys:
            ctx.remove(keys, reason)
        ctx.wait_for_change(1.0)
