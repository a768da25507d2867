"""The UGV side of a plan against a hand computation."""

from __future__ import annotations

import itertools
import math

import pytest

from inner_solver import canonical_plan, evaluate
from inner_solver.ugv import ugv_energy_j, ugv_timeline
from scenarios import load_scenario, scenario_targets
from tests.conftest import FAST


def _polyline_km(points: list[tuple[float, float]]) -> float:
    return sum(math.dist(a, b) for a, b in itertools.pairwise(points))


def test_scenario1_timeline_energy_and_coverage_by_hand() -> None:
    """Depot 1 -> b1 order 1 -> b2 order 17 -> Depot 1, waits 20 and 20 min, computed by hand."""
    s = load_scenario("scenario1")
    home, b1, b2 = s.roads.home, s.roads.b1, s.roads.b2
    junction = home[-1]
    stop1, stop2 = b1[1], b2[17]
    plan = canonical_plan(s, [*stop1, *stop2, 20, 20, 1])
    u = ugv_timeline(s, plan, scenario_targets(s))

    l_home = _polyline_km(home)
    s1 = _polyline_km([junction, *b1[:2]])
    s2 = _polyline_km([junction, *b2[:18]])
    d1, d2, d3 = l_home + s1, s1 + s2, s2 + l_home
    v = 4.0  # m/s
    t_rech = 287.7e3 / 311.0  # s
    a1 = d1 * 1000 / v
    l1 = a1 + 20 * 60 + t_rech
    a2 = l1 + d2 * 1000 / v
    l2 = a2 + 20 * 60 + t_rech
    end = l2 + d3 * 1000 / v
    energy = (464.8 * v + 356.3) * (d1 + d2 + d3) * 1000 / v + 200.0 * (40 * 60 + 2 * t_rech)

    # Stop points are rounded to 1 m along the road, so allow a metre's worth of driving.
    assert u.arrive1_s == pytest.approx(a1, abs=0.5)
    assert u.window_end1_s == pytest.approx(a1 + 1200, abs=0.5)
    assert u.leave1_s == pytest.approx(l1, abs=0.5)
    assert u.arrive2_s == pytest.approx(a2, abs=0.5)
    assert u.leave2_s == pytest.approx(l2, abs=0.5)
    assert u.end_s == pytest.approx(end, abs=1.0)
    assert u.energy_j == pytest.approx(energy, abs=2500.0)
    assert u.end_s / 60 == pytest.approx(234.04, abs=0.01)  # the same figures, written out
    assert u.energy_j / 1e6 == pytest.approx(22.545, abs=0.001)
    expected = [f"home:{i}" for i in range(1, 7)] + ["b1:0", "b1:1"] + [f"b2:{i}" for i in range(18)]
    assert sorted(u.covered) == sorted(expected)


def test_evaluation_reports_the_ugv_side() -> None:
    """The evaluation carries the same timeline, energy and coverage, in minutes and MJ."""
    s = load_scenario("scenario1")
    params = [*s.roads.b1[1], *s.roads.b2[17], 20, 20, 1]
    ev = evaluate(s, params, FAST)
    u = ugv_timeline(s, canonical_plan(s, params), scenario_targets(s))
    assert ev.total_time_min == pytest.approx(u.end_s / 60)
    assert ev.ugv.energy_mj == pytest.approx(u.energy_j / 1e6)
    assert ev.ugv.targets_visited == 26
    assert ev.ugv.stops[0].arrive_min == pytest.approx(u.arrive1_s / 60)
    assert ev.ugv.stops[1].leave_min == pytest.approx(u.leave2_s / 60)
    assert set(ev.ugv.targets).isdisjoint(ev.uav.targets)
    assert len(ev.ugv.targets) + len(ev.uav.targets) + len(ev.dropped) == 44


def test_ugv_over_capacity_is_infeasible() -> None:
    """A long tour with long waits exceeds the UGV's 25.01 MJ: infeasible, with the figures."""
    s = load_scenario("scenario1")
    ev = evaluate(s, [*s.roads.b1[9], *s.roads.b2[25], 50, 50, 2], FAST)
    assert ev.ugv.energy_mj > 25.01
    assert not ev.feasible
    assert any("exceeds its capacity 25.010 MJ" in r for r in ev.reasons)
    assert ev.ugv_energy_over_mj == pytest.approx(ev.ugv.energy_mj - 25.01)


def test_the_screens_energy_is_the_timelines_and_the_spaces_excess() -> None:
    """The outer search's energy screen agrees with the evaluation's UGV energy (the same
    plans, within and over the capacity), and the space reports the excess in MJ."""
    from agents.search.space import ParamSpace

    s = load_scenario("scenario1")
    space = ParamSpace.of(s)
    targets = scenario_targets(s)
    over = within = 0
    for params in (
        [*s.roads.b1[9], *s.roads.b2[25], 50, 50, 2],
        [*s.roads.b1[1], *s.roads.b2[17], 20, 20, 1],
        [*s.roads.b1[3], *s.roads.b2[20], 2, 2, 3],
        [*s.roads.b1[9], *s.roads.b2[25], 30, 40, 1],
    ):
        plan = canonical_plan(s, params)
        energy = ugv_timeline(s, plan, targets).energy_j
        assert ugv_energy_j(s, plan) == pytest.approx(energy)
        assert space.over_energy_mj(params) == pytest.approx(max(0.0, energy / 1e6 - 25.01))
        over += energy > 25.01e6
        within += energy <= 25.01e6
    assert over and within
