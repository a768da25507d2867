"""Inner solver: evaluate a UGV plan with the OR-Tools UAV route.

The solver (OR-Tools) is imported on first use of ``evaluate``, so that processes which
only need plans or evaluation types (the store, a sleeping worker) start fast.
"""

from typing import Any

from inner_solver.evaluation import Evaluation, RouteNode, rank_key, rank_tuple
from inner_solver.plan import PARAM_NAMES, ParamError, Plan, canonical_plan, params_of_key, parse_params


def __getattr__(name: str) -> Any:
    if name == "evaluate":
        from inner_solver.evaluator import evaluate

        return evaluate
    raise AttributeError(f"module 'inner_solver' has no attribute {name!r}")


__all__ = [
    "PARAM_NAMES",
    "Evaluation",
    "ParamError",
    "Plan",
    "RouteNode",
    "canonical_plan",
    "evaluate",
    "params_of_key",
    "parse_params",
    "rank_key",
    "rank_tuple",
]
