"""``evaluate(scenario, params, settings) -> Evaluation``: one plan, both levels, checked."""

from __future__ import annotations

import itertools
import time
from collections.abc import Sequence
from dataclasses import dataclass

from inner_solver.checker import check_route
from inner_solver.evaluation import (
    Evaluation,
    RouteNode,
    SolverReport,
    UAVReport,
    UGVReport,
    UGVStop,
)
from inner_solver.plan import Plan, canonical_plan
from inner_solver.replay import replay
from inner_solver.routing import solve
from inner_solver.uav_model import UAVModel, build_model
from inner_solver.ugv import UGVTimeline, ugv_timeline
from scenarios.model import Scenario, SolverSettings
from scenarios.targets import TargetSpec, scenario_targets


def evaluate(
    scenario: Scenario, params: Sequence[float], settings: SolverSettings | None = None
) -> Evaluation:
    """Evaluate a UGV plan: its timeline and energy, the UAV's route, the objective.

    Pure: no I/O. Raises ParamError for a malformed or out-of-range plan. In the
    deterministic mode (the default) the same input gives the same evaluation.
    """
    settings = settings or scenario.solver
    t0 = time.perf_counter()
    prep = prepare(scenario, params, settings.copies)
    plan, targets, ugv, model = prep.plan, prep.targets, prep.ugv, prep.model
    result = solve(model, settings)
    route = replay(scenario, plan, ugv, model, result.route)
    visited = [n.id for n in route if n.kind == "target"]
    dropped = sorted(set(model.target_ids) - set(visited))
    t_uav = _last_landing(route)
    reasons = []
    if dropped:
        reasons.append(f"dropped {len(dropped)} target(s): {', '.join(dropped)}")
    if ugv.over_capacity_j > 0:
        reasons.append(
            f"UGV energy {ugv.energy_j / 1e6:.3f} MJ exceeds its capacity {ugv.capacity_j / 1e6:.3f} MJ"
        )
    problems = check_route(scenario, plan, ugv, targets, route, t_uav, dropped)
    reasons += [f"route check: {p}" for p in problems]
    t_ugv = ugv.end_s / 60
    gap = t_ugv - t_uav
    objective = gap if settings.objective == "gap" else t_ugv
    uav_energy = _flight_energy(route, scenario.uav.energy_kj_per_km)
    return Evaluation(
        scenario=scenario.name,
        params=[float(v) for v in plan.params],
        key=plan.key,
        feasible=not reasons,
        reasons=reasons,
        objective=settings.objective,
        objective_min=objective,
        total_time_min=t_ugv,
        gap_min=gap,
        dropped=dropped,
        ugv_energy_over_mj=ugv.over_capacity_j / 1e6,
        ugv=UGVReport(
            travel_time_min=t_ugv,
            energy_mj=ugv.energy_j / 1e6,
            targets_visited=len(ugv.covered),
            targets=list(ugv.covered),
            stops=[
                UGVStop(
                    x_km=plan.stop1_xy[0],
                    y_km=plan.stop1_xy[1],
                    arrive_min=ugv.arrive1_s / 60,
                    leave_min=ugv.leave1_s / 60,
                ),
                UGVStop(
                    x_km=plan.stop2_xy[0],
                    y_km=plan.stop2_xy[1],
                    arrive_min=ugv.arrive2_s / 60,
                    leave_min=ugv.leave2_s / 60,
                ),
            ],
        ),
        uav=UAVReport(
            travel_time_min=t_uav,
            energy_kj=uav_energy,
            recharges_on_ugv=sum(1 for n in route if n.kind.startswith("stop") and not n.rode),
            recharges_at_depots=sum(1 for n in route[1:-1] if n.kind == "depot" and not n.rode),
            targets_visited=len(visited),
            targets=visited,
            route=route,
        ),
        solver=SolverReport(
            mode=settings.mode,
            budget=settings.budget if settings.mode == "deterministic" else None,
            time_limit_s=settings.time_limit_s if settings.mode == "wall_time" else None,
            copies=settings.copies,
            solve_time_s=time.perf_counter() - t0,
            warm_start_dropped=result.warm_dropped,
            status=result.status,
            hit_safety_limit=result.hit_safety_limit,
        ),
    )


@dataclass(frozen=True)
class Prepared:
    """A plan's inputs to the UAV's solve: the canonical plan, the targets, the UGV's
    timeline and the routing model built on them."""

    plan: Plan
    targets: list[TargetSpec]
    ugv: UGVTimeline
    model: UAVModel


def prepare(scenario: Scenario, params: Sequence[float], copies: int) -> Prepared:
    """Everything of an evaluation up to the solve, for ``evaluate`` and for the tests that
    exercise the warm start or the solver on a plan's real model. Raises ParamError."""
    plan = canonical_plan(scenario, params)
    targets = scenario_targets(scenario)
    ugv = ugv_timeline(scenario, plan, targets)
    return Prepared(plan, targets, ugv, build_model(scenario, plan, ugv, targets, copies))


def _last_landing(route: list[RouteNode]) -> float:
    """T_UAV: the last landing (a depot, or the UGV at a stop); a ride is not a landing."""
    return max((n.arrive_min for n in route[1:] if n.kind != "target" and not n.rode), default=0.0)


def _flight_energy(route: list[RouteNode], kj_per_km: float) -> float:
    total = 0.0
    for a, b in itertools.pairwise(route):
        if not b.rode:
            total += ((b.x_km - a.x_km) ** 2 + (b.y_km - a.y_km) ** 2) ** 0.5 * kj_per_km
    return total
