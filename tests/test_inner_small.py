"""Small hand-made scenarios whose answer is known."""

from __future__ import annotations

import pytest

from inner_solver import evaluate
from tests.conftest import FAST, small_scenario


def test_target_reachable_only_through_a_recharge_on_the_ugv() -> None:
    """An off-road target 6 km from stop 1 and beyond one charge's reach from every depot."""
    s = small_scenario(
        b1=[(10.0, 0.0), (10.0, -3.0)],  # stop 1 at (10, 0); Depot 2 at (10, -3)
        b2=[(1.0, -8.0)],  # stop 2 = Depot 3 at (1, -8)
        targets=[{"id": "T", "x_km": 10.0, "y_km": 6.0}],
    )
    ev = evaluate(s, [10.0, 0.0, 1.0, -8.0, 30, 2, 1], FAST)
    assert ev.feasible, ev.reasons
    route = ev.uav.route
    i = next(k for k, n in enumerate(route) if n.id == "T")
    assert ev.uav.recharges_on_ugv >= 1
    # T is flown from stop 1 (aboard or landed) and back to a landing on the UGV at stop 1.
    assert route[i - 1].kind == "stop1" and route[i + 1].kind == "stop1" and not route[i + 1].rode
    assert route[i + 1].energy_used_kj == pytest.approx(12.0 * s.uav.energy_kj_per_km, rel=1e-6)


def test_target_out_of_reach_is_dropped_and_plan_infeasible() -> None:
    s = small_scenario(
        b1=[(4.0, 0.0)],
        b2=[(1.0, -2.0)],
        targets=[{"id": "far", "x_km": 40.0, "y_km": 40.0}],
    )
    ev = evaluate(s, [4.0, 0.0, 1.0, -2.0, 10, 10, 1], FAST)
    assert ev.dropped == ["far"]
    assert not ev.feasible
    assert ev.reasons[0].startswith("dropped 1 target(s): far")
    assert ev.objective_min == pytest.approx(ev.total_time_min - ev.uav.travel_time_min)


def test_riding_chosen_when_flying_would_waste_the_battery() -> None:
    """Stop 1 is 16 km from Depot 1 (beyond one charge): the UAV rides there and rides home."""
    s = small_scenario(
        b1=[(8.0, 0.0), (16.0, 0.0)],
        b2=[(1.0, -2.0)],
        targets=[{"id": "T", "x_km": 16.0, "y_km": 2.0}],
        stop1=(1, 1),
    )
    ev = evaluate(s, [16.0, 0.0, 1.0, -2.0, 20, 2, 1], FAST)
    assert ev.feasible, ev.reasons
    route = ev.uav.route
    assert route[1].rode and route[1].kind == "stop1"
    assert route[1].arrive_min == pytest.approx(ev.ugv.stops[0].arrive_min)
    assert route[-1].rode and route[-1].arrive_min == pytest.approx(ev.total_time_min)
    assert ev.uav.energy_kj == pytest.approx(4.0 * s.uav.energy_kj_per_km, rel=1e-6)
    assert ev.uav.travel_time_min < ev.total_time_min  # T_UAV is the landing before the ride home
    assert ev.objective_min == pytest.approx(ev.total_time_min - ev.uav.travel_time_min)


def test_no_uav_targets_means_no_flight() -> None:
    """When the UGV covers every target, the UAV stays home: T_UAV = 0, gap = T_UGV."""
    s = small_scenario(b1=[(4.0, 0.0)], b2=[(1.0, -2.0)])
    ev = evaluate(s, [4.0, 0.0, 1.0, -2.0, 2, 2, 1], FAST)
    assert ev.feasible and ev.uav.targets_visited == 0
    assert ev.uav.travel_time_min == 0.0
    assert ev.objective_min == pytest.approx(ev.total_time_min)


def test_mission_time_objective() -> None:
    s = small_scenario(b1=[(4.0, 0.0)], b2=[(1.0, -2.0)], targets=[{"id": "T", "x_km": 4.0, "y_km": 1.0}])
    ev = evaluate(s, [4.0, 0.0, 1.0, -2.0, 5, 5, 1], FAST.model_copy(update={"objective": "mission_time"}))
    assert ev.objective == "mission_time"
    assert ev.objective_min == pytest.approx(ev.total_time_min)
    assert ev.gap_min == pytest.approx(ev.total_time_min - ev.uav.travel_time_min)


def test_a_deterministic_solve_cut_by_the_wall_time_guard_says_so(monkeypatch) -> None:
    """The guard only stops a runaway budget; when it does, the evaluation may not repeat, and
    its report says so (the worker logs it) instead of passing for a deterministic result."""
    from inner_solver import routing
    from scenarios import load_scenario
    from scenarios.model import SolverSettings
    from tests.conftest import FEASIBLE_PLANS

    s = load_scenario("scenario1")
    assert not evaluate(s, FEASIBLE_PLANS["scenario1"], SolverSettings(budget=10)).solver.hit_safety_limit
    monkeypatch.setattr(routing, "SAFETY_TIME_LIMIT_S", 0.05)
    ev = evaluate(s, FEASIBLE_PLANS["scenario1"], SolverSettings(budget=100000))
    assert ev.solver.hit_safety_limit and ev.solver.solve_time_s < 5
