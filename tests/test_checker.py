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
