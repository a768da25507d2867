"""The independent checker rejects hand-broken routes, and a failing route is never trusted."""

from __future__ import annotations

import pytest

from inner_solver import canonical_plan, evaluate
from inner_solver import evaluator as evaluate_module
from inner_solver.checker import check_route
from inner_solver.evaluation import Evaluation, RouteNode
from inner_solver.ugv import ugv_timeline
from scenarios import Scenario, load_scenario, scenario_targets
from tests.conftest import FAST, FEASIBLE_PLANS


@pytest.fixture(scope="module")
def good() -> tuple[Scenario, Evaluation]:
    s = load_scenario("scenario1")
    ev = evaluate(s, FEASIBLE_PLANS["scenario1"], FAST)
    assert ev.feasible, ev.reasons
    return s, ev


def _check(s: Scenario, ev: Evaluation, route: list[RouteNode], t_uav: float | None = None) -> list[str]:
    plan = canonical_plan(s, ev.params)
    targets = scenario_targets(s)
    ugv = ugv_timeline(s, plan, targets)
    return check_route(
        s, plan, ugv, targets, route, ev.uav.travel_time_min if t_uav is None else t_uav, ev.dropped
    )


def _edit(route: list[RouteNode], i: int, **changes) -> list[RouteNode]:
    out = list(route)
    out[i] = out[i].model_copy(update=changes)
    return out


def test_good_route_passes(good) -> None:
    s, ev = good
    assert _check(s, ev, ev.uav.route) == []


def test_energy_over_capacity_is_caught(good) -> None:
    """Skipping a recharge (a depot landing turned into a touch-and-go) overdraws the battery."""
    s, ev = good
    route = ev.uav.route
    i = next(k for k, n in enumerate(route[1:-1], 1) if n.kind in ("depot", "stop1", "stop2") and not n.rode)
    broken = _edit(route, i, depart_min=route[i].arrive_min)
    errs = _check(s, ev, broken)
    assert any("exceeds 287.7 kJ" in e or "kJ used" in e for e in errs), errs


def test_landing_outside_window_is_caught(good) -> None:
    s, ev = good
    route = ev.uav.route
    i = next(k for k, n in enumerate(route) if n.kind == "stop2" and not n.rode)
    broken = _edit(route, i, arrive_min=ev.ugv.stops[1].leave_min + 1)
    errs = _check(s, ev, broken)
    assert any("outside stop2's window" in e for e in errs), errs


def test_missing_target_is_caught(good) -> None:
    s, ev = good
    route = ev.uav.route
    i = next(k for k, n in enumerate(route) if n.kind == "target")
    broken = route[:i] + route[i + 1 :]
    errs = _check(s, ev, broken)
    assert any("covered by nobody" in e for e in errs), errs


def test_too_fast_arrival_and_bad_ride_are_caught(good) -> None:
    s, ev = good
    route = ev.uav.route
    i = next(k for k, n in enumerate(route) if n.kind == "target" and route[k - 1].kind == "target")
    fast = _edit(route, i, arrive_min=route[i - 1].depart_min)
    assert any("before it could" in e for e in _check(s, ev, fast))
    ride = _edit(route, i, rode=True)
    assert any("ride must begin" in e for e in _check(s, ev, ride))


def test_wrong_t_uav_is_caught(good) -> None:
    s, ev = good
    assert any("T_UAV reported" in e for e in _check(s, ev, ev.uav.route, t_uav=1.0))


def test_a_route_failing_the_check_makes_the_plan_infeasible(monkeypatch) -> None:
    """If the solver returned a bad route, the evaluation says so instead of trusting it."""
    s = load_scenario("scenario1")
    real_solve = evaluate_module.solve

    def skip_recharges(model, settings):
        res = real_solve(model, settings)
        route = [n for n in res.route if not model.recharge[n]]  # fly on without recharging
        return res.__class__(**{**res.__dict__, "route": route})

    monkeypatch.setattr(evaluate_module, "solve", skip_recharges)
    ev = evaluate_module.evaluate(s, FEASIBLE_PLANS["scenario1"], FAST)
    assert not ev.feasible
    assert any(r.startswith("route check:") for r in ev.reasons), ev.reasons


def test_reported_coordinates_are_exact_so_fine_scenarios_check() -> None:
    """The checker recomputes every leg from the reported coordinates to 1e-6 min; rounding them
    to the millimetre (as the replay once did) moves a leg by up to 1.4 m, 2.4e-6 min at 10 m/s,
    and failed good routes of a scenario whose points have more than six decimals."""
    import numpy as np

    s = load_scenario("scenario1")
    d = s.model_dump()
    rng = np.random.default_rng(0)
    for b in ("home", "b1", "b2"):
        d["roads"][b] = [
            [x + rng.uniform(-5e-7, 5e-7), y + rng.uniform(-5e-7, 5e-7)] for x, y in d["roads"][b]
        ]
    fine = Scenario.model_validate(d)
    ev = evaluate(fine, FEASIBLE_PLANS["scenario1"], FAST)
    assert ev.feasible, ev.reasons
    exact = {t.id: (t.x_km, t.y_km) for t in scenario_targets(fine)}
    visited = [n for n in ev.uav.route if n.kind == "target"]
    assert visited and all((n.x_km, n.y_km) == exact[n.id] for n in visited)


def test_time_running_backwards_at_a_node_is_caught(good) -> None:
    """A node left before it is reached would let the next legs start early."""
    s, ev = good
    route = ev.uav.route
    i = next(k for k, n in enumerate(route) if n.kind == "target")
    broken = _edit(route, i, depart_min=route[i].arrive_min - 5)
    assert any("before it arrives" in e for e in _check(s, ev, broken))


def test_a_take_off_after_the_ugv_left_its_stop_is_caught(good) -> None:
    """Landing in the window and recharging is not enough: the UAV must be off the stop before
    the UGV drives on (else it rode, and a ride is another arc). The later legs move with it,
    so only the take-off is wrong."""
    s, ev = good
    route = ev.uav.route
    i = next(k for k, n in enumerate(route[:-1]) if n.kind in ("stop1", "stop2") and not route[k + 1].rode)
    stop = ev.ugv.stops[int(route[i].kind[-1]) - 1]
    late = stop.leave_min + 3 - route[i].depart_min
    broken = list(route[:i]) + [
        n.model_copy(
            update={"depart_min": n.depart_min + late, "arrive_min": n.arrive_min + (late if k > i else 0)}
        )
        for k, n in enumerate(route[i:], i)
    ]
    errs = _check(s, ev, broken, t_uav=ev.uav.travel_time_min + late)
    assert any(f"takes off from {route[i].kind}" in e for e in errs), errs
    assert not any("before it could" in e for e in errs), errs


def test_a_take_off_before_the_start_is_caught(good) -> None:
    """The first leg is measured from the start's departure: one before t = 0 gains time."""
    s, ev = good
    broken = _edit(ev.uav.route, 0, depart_min=-1.0)
    assert any("before t = 0" in e for e in _check(s, ev, broken))
