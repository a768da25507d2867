"""The warm start: recharge skeletons filled by cheapest insertion (inner_solver.construct)."""

from __future__ import annotations

from inner_solver import evaluate
from inner_solver.construct import route_feasible, warm_start
from inner_solver.evaluator import prepare
from inner_solver.plan import params_of_key
from inner_solver.uav_model import END, Kind, UAVModel
from scenarios import load_scenario

# A scenario-3 plan near the best ones the searches find: its UAV route must fly its last
# sortie home from stop 2 (riding home from there leaves targets behind).
LAST_SORTIE_PLAN = "b1@347,b2@360,w10,w36,d2"


def _model(name: str, key: str) -> UAVModel:
    scenario = load_scenario(name)
    return prepare(scenario, params_of_key(scenario, key), scenario.solver.copies).model


def test_the_warm_start_can_fly_the_last_sortie_home_from_a_stop() -> None:
    """The ride home from a stop is an arc like any other for the insertion: a target put
    into it turns the ride into a flown sortie. (Before, no target went there and this plan's
    warm start dropped 7 of 29 targets.)"""
    model = _model("scenario3", LAST_SORTIE_PLAN)
    warm = warm_start(model)
    assert warm is not None and warm.dropped == 0
    assert route_feasible(model, warm.route)
    route = warm.route
    last_landing = max(i for i, node in enumerate(route) if model.kind[node] == Kind.STOP)
    assert route[-1] == END and last_landing < len(route) - 2
    assert all(model.kind[node] == Kind.TARGET for node in route[last_landing + 1 : -1])


def test_a_complete_warm_start_makes_the_default_budget_agree_with_a_larger_one() -> None:
    """From an incomplete warm start the 30-solution budget went on inserting the dropped
    targets, and the route it stopped on landed 4.4 min late: a gap of 6.30 min where the
    plan's is 10.7 (an under-solved inner run rewarded by the outer objective)."""
    scenario = load_scenario("scenario3")
    params = params_of_key(scenario, LAST_SORTIE_PLAN)
    default = evaluate(scenario, params)
    larger = evaluate(scenario, params, scenario.solver.model_copy(update={"budget": 300}))
    assert default.feasible and larger.feasible
    assert default.solver.warm_start_dropped == 0
    assert abs(default.objective_min - larger.objective_min) < 0.01
    assert default.objective_min > 10.0
