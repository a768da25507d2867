"""Inner solver: evaluate a UGV plan with the OR-Tools UAV route."""

from inner_solver.evaluation import Evaluation, RouteNode, rank_key
from inner_solver.evaluator import evaluate
from inner_solver.plan import PARAM_NAMES, ParamError, Plan, canonical_plan, parse_params

__all__ = [
    "PARAM_NAMES",
    "Evaluation",
    "ParamError",
    "Plan",
    "RouteNode",
    "canonical_plan",
    "evaluate",
    "parse_params",
    "rank_key",
]
