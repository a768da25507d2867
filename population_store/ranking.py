"""How members are ranked: the model note's rules, on the store's Member records."""

from __future__ import annotations

from inner_solver.evaluation import rank_tuple, tie_break_min
from population_store.protocol import Member

IMPROVEMENT_MIN = 0.01
FAILED_DROPPED = 10**6  # an evaluation that failed ranks after every infeasible plan


def member_rank(m: Member) -> tuple:
    """The model's ranking rule (inner_solver.rank_tuple); the evaluation order breaks ties."""
    return (
        *rank_tuple(
            m.feasible,
            m.objective_min,
            m.total_time_min if m.tie_min is None else m.tie_min,
            m.dropped,
            m.ugv_over_mj,
        ),
        m.eval_index,
    )


def sort_members(members: list[Member]) -> list[Member]:
    return sorted(members, key=member_rank)


def improves(new: Member, best: Member | None) -> bool:
    """Whether ``new`` beats the best by more than the improvement threshold."""
    if not new.feasible:
        return False
    if best is None or not best.feasible:
        return True
    return new.objective_min < best.objective_min - IMPROVEMENT_MIN


def tie_of(ev: dict) -> float:
    """An evaluation's tie-break (inner_solver.tie_break_min); T_UGV when it has no gap."""
    total, gap = float(ev["total_time_min"]), ev.get("gap_min")
    return total if gap is None else tie_break_min(ev.get("objective", "gap"), total, float(gap))


def member_from_evaluation(ev: dict, agent: str, created_s: float, eval_index: int) -> Member:
    return Member(
        key=ev["key"],
        params=list(ev["params"]),
        feasible=bool(ev["feasible"]),
        objective_min=float(ev["objective_min"]),
        total_time_min=float(ev["total_time_min"]),
        dropped=FAILED_DROPPED if ev.get("failed") else len(ev["dropped"]),
        ugv_over_mj=float(ev.get("ugv_energy_over_mj", 0.0)),
        agent=agent,
        created_s=created_s,
        eval_index=eval_index,
        tie_min=tie_of(ev),
    )
