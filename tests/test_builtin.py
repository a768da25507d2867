"""Each built-in scenario has a feasible plan; evaluations repeat themselves; JSON round-trips."""

from __future__ import annotations

import pytest

from inner_solver import Evaluation, evaluate, rank_key
from scenarios import load_scenario
from tests.conftest import FEASIBLE_PLANS


@pytest.fixture(scope="module")
def evaluations() -> dict[str, Evaluation]:
    """One default-settings evaluation per built-in scenario (shared: each costs a solve)."""
    return {name: evaluate(load_scenario(name), params) for name, params in FEASIBLE_PLANS.items()}


@pytest.mark.parametrize("name", list(FEASIBLE_PLANS))
def test_builtin_has_a_feasible_plan(evaluations, name: str) -> None:
    ev = evaluations[name]
    assert ev.feasible, ev.reasons
    assert ev.dropped == [] and ev.reasons == []
    assert 0 <= ev.objective_min <= ev.total_time_min
    assert (
        ev.ugv.targets_visited + ev.uav.targets_visited
        == len(load_scenario(name).roads.b1)
        + len(load_scenario(name).roads.b2)
        + len(load_scenario(name).roads.home)
        - 2
    )
    route = ev.uav.route
    assert route[0].kind == "depot" and route[0].arrive_min == 0.0
    assert route[-1].id == route[0].id == f"depot{int(ev.params[6])}"
    assert all(n.energy_used_kj <= 287.7 + 1e-6 for n in route)


@pytest.mark.parametrize("name", list(FEASIBLE_PLANS))
def test_deterministic_mode_repeats_itself(evaluations, name: str) -> None:
    """The default (deterministic) mode gives the same evaluation for the same input."""
    again = evaluate(load_scenario(name), FEASIBLE_PLANS[name])
    assert again.model_dump(exclude={"solver"}) == evaluations[name].model_dump(exclude={"solver"})


def test_canonical_params_are_valid_input_and_json_round_trips(evaluations) -> None:
    ev = evaluations["scenario3"]
    again = evaluate(load_scenario("scenario3"), ev.params)
    assert again.key == ev.key and again.params == ev.params
    assert Evaluation.model_validate_json(ev.model_dump_json()) == ev


def test_rank_key_orders_feasible_before_infeasible(evaluations) -> None:
    s = load_scenario("scenario1")
    bad = evaluate(s, [*s.roads.b1[9], *s.roads.b2[25], 50, 50, 2])
    good = evaluations["scenario1"]
    assert not bad.feasible
    assert sorted([bad, good], key=rank_key) == [good, bad]
