"""How members are ranked: the model note's rules, on the store's Member records."""

from __future__ import annotations

from population_store.protocol import Member

IMPROVEMENT_MIN = 0.01


def member_rank(m: Member) -> tuple:
    """Feasible first by objective (0.01 min) then shorter T_UGV; infeasible by dropped targets,
    UGV energy over capacity, objective. The evaluation order breaks remaining ties."""
    if m.feasible:
        return (0, round(m.objective_min, 2), round(m.total_time_min, 2), 0.0, m.eval_index)
    return (1, m.dropped, round(m.ugv_over_mj, 6), round(m.objective_min, 2), m.eval_index)


def sort_members(members: list[Member]) -> list[Member]:
    return sorted(members, key=member_rank)


def improves(new: Member, best: Member | None) -> bool:
    """Whether ``new`` beats the best by more than the improvement threshold."""
    if not new.feasible:
        return False
    if best is None or not best.feasible:
        return True
    return new.objective_min < best.objective_min - IMPROVEMENT_MIN


def member_from_evaluation(ev: dict, agent: str, created_s: float, eval_index: int) -> Member:
    return Member(
        key=ev["key"],
        params=list(ev["params"]),
        feasible=bool(ev["feasible"]),
        objective_min=float(ev["objective_min"]),
        total_time_min=float(ev["total_time_min"]),
        dropped=len(ev["dropped"]),
        ugv_over_mj=float(ev.get("ugv_energy_over_mj", 0.0)),
        agent=agent,
        created_s=created_s,
        eval_index=eval_index,
    )
