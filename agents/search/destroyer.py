"""Destroyer: drops infeasible and duplicate members and trims the population to capacity."""

from __future__ import annotations

from agents.search.base import Context
from population_store.protocol import Member

STOP_TOL_KM = 0.010
OBJECTIVE_TOL_MIN = 0.01


def near_duplicate(a: Member, b: Member) -> bool:
    """Same objective within 0.01 min, stops within 10 m, waits and depot equal."""
    pa, pb = a.params, b.params
    return (
        abs(a.objective_min - b.objective_min) <= OBJECTIVE_TOL_MIN
        and ((pa[0] - pb[0]) ** 2 + (pa[1] - pb[1]) ** 2) ** 0.5 <= STOP_TOL_KM
        and ((pa[2] - pb[2]) ** 2 + (pa[3] - pb[3]) ** 2) ** 0.5 <= STOP_TOL_KM
        and pa[4:] == pb[4:]
    )


def to_remove(members: list[Member], capacity: int) -> tuple[list[str], str]:
    """Keys to drop from a population sorted best first, and why (the paper's destroyer).

    Infeasible members go only once the population holds enough feasible ones to refill it,
    so the GA always has parents early on.
    """
    feasible = [m for m in members if m.feasible]
    drop: list[str] = []
    reasons = []
    if len(feasible) >= min(capacity, 2):
        infeasible = [m.key for m in members if not m.feasible]
        drop += infeasible
        if infeasible:
            reasons.append(f"{len(infeasible)} infeasible")
    kept: list[Member] = []
    dups = 0
    for m in members:
        if m.key in drop:
            continue
        if any(near_duplicate(m, k) for k in kept):
            drop.append(m.key)
            dups += 1
        else:
            kept.append(m)
    if dups:
        reasons.append(f"{dups} duplicate")
    if len(kept) > capacity:
        worst = [m.key for m in kept[capacity:]]
        drop += worst
        reasons.append(f"{len(worst)} beyond capacity {capacity}")
    return drop, ", ".join(reasons)


class Destroyer:
    kind = "destroyer"

    def step(self, ctx: Context) -> None:
        keys, reason = to_remove(ctx.population(), ctx.capacity)
        if keys:
            ctx.remove(keys, reason)
        ctx.wait_for_change(1.0)
