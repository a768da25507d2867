"""The typed result of evaluating a plan: the paper's Table III metrics, both routes, and why.

This is also the JSON schema of ``ateams evaluate --json`` (see the README).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict


class _Model(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class RouteNode(_Model):
    """One node of the UAV's route. Times in minutes from the start."""

    kind: Literal["depot", "target", "stop1", "stop2"]
    id: str
    x_km: float
    y_km: float
    arrive_min: float
    depart_min: float
    """After the recharge, where it recharged."""
    rode: bool
    """True when the UAV reached this node riding the UGV."""
    energy_used_kj: float
    """Energy used since the last recharge, on arrival."""


class UGVStop(_Model):
    x_km: float
    y_km: float
    arrive_min: float
    leave_min: float


class UGVReport(_Model):
    travel_time_min: float
    energy_mj: float
    targets_visited: int
    targets: list[str]
    stops: list[UGVStop]


class UAVReport(_Model):
    travel_time_min: float
    """T_UAV: the time of its last landing."""
    energy_kj: float
    recharges_on_ugv: int
    recharges_at_depots: int
    targets_visited: int
    targets: list[str]
    route: list[RouteNode]


class SolverReport(_Model):
    mode: Literal["deterministic", "wall_time"]
    budget: int | None
    time_limit_s: float | None
    copies: int
    solve_time_s: float
    warm_start_dropped: int | None
    status: str
    hit_safety_limit: bool = False
    """The deterministic solve was cut by the wall-time guard, not its budget: this evaluation
    may not repeat (a budget too large for the machine)."""


class Evaluation(_Model):
    scenario: str
    params: list[float]
    """The canonical plan (s1x, s1y, s2x, s2y, w1, w2, depot), valid as input as it is."""
    key: str
    feasible: bool
    reasons: list[str]
    objective: Literal["gap", "mission_time"]
    objective_min: float
    total_time_min: float
    """T_UGV, the mission's end."""
    gap_min: float
    """T_UGV - T_UAV, the paper's objective, whichever objective is selected."""
    dropped: list[str]
    ugv_energy_over_mj: float
    ugv: UGVReport
    uav: UAVReport
    solver: SolverReport


def tie_break_min(objective: str, total_time_min: float, gap_min: float) -> float:
    """The ranking's second key: the shorter T_UGV under the gap objective; under
    ``mission_time`` (whose objective is T_UGV already) the smaller gap."""
    return gap_min if objective == "mission_time" else total_time_min


def rank_tuple(feasible: bool, objective_min: float, tie_min: float, dropped: int, over_mj: float) -> tuple:
    """The ranking rule: feasible plans first, by objective (0.01 min) then the tie-break
    (tie_break_min); then infeasible ones by dropped targets, UGV energy over capacity, objective."""
    if feasible:
        return (0, round(objective_min, 2), round(tie_min, 2), 0.0)
    return (1, dropped, round(over_mj, 6), round(objective_min, 2))


def rank_key(ev: Evaluation) -> tuple:
    """Sort key of an evaluation (see rank_tuple)."""
    tie = tie_break_min(ev.objective, ev.total_time_min, ev.gap_min)
    return rank_tuple(ev.feasible, ev.objective_min, tie, len(ev.dropped), ev.ugv_energy_over_mj)
