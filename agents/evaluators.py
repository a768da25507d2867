"""The evaluators a worker or a lockstep run solves with, and the guard that turns a failed
evaluation into a result: no bus here, so a solver process (``agents/solver_process.py``) and a
lockstep team (``agents/lockstep.py``) use them as the worker does."""

from __future__ import annotations

import logging
import os
import signal
import time
from collections.abc import Callable

from population_store.protocol import EvaluationSummary

log = logging.getLogger("ateams.worker")
Evaluator = Callable[[str, list[float]], dict]


TEST_ONLY = ("raise", "die")  # an evaluator that always raises; one that kills its process


def check_evaluator(spec: str) -> str:
    """An evaluator spec, or a ValueError saying what one is: checked where it is given (the
    CLI, a team file), since a worker that fails on it at start leaves a run with nobody to
    evaluate. The fault tests' evaluators (TEST_ONLY) only with $ATEAMS_TEST_EVALUATORS=1: a
    user's typo should not be a worker killing its solver on every plan."""
    if spec == "inner" or (spec in TEST_ONLY and os.environ.get("ATEAMS_TEST_EVALUATORS") == "1"):
        return spec
    if spec.startswith("sleep:"):
        try:
            seconds = float(spec.split(":", 1)[1])
        except ValueError:
            seconds = -1.0
        if 0 <= seconds <= 3600:
            return spec
    raise ValueError(f"unknown evaluator {spec!r}: use inner or sleep:SECONDS (0-3600)")


def make_evaluator(spec: str, scenario_dict: dict) -> Evaluator:
    """``inner`` (the real solver) or ``sleep:SECONDS`` (a stand-in for transport tests:
    it sleeps, then returns a fixed function of the parameters)."""
    check_evaluator(spec)
    if spec.startswith("sleep:"):
        seconds = float(spec.split(":", 1)[1])

        def fake(key: str, params: list[float]) -> dict:
            time.sleep(seconds)
            return {
                "key": key,
                "params": params,
                "feasible": True,
                "objective_min": round(sum(params) % 97, 3),
                "total_time_min": 100.0,
                "dropped": [],
                "ugv_energy_over_mj": 0.0,
                "stand_in": True,
            }

        return fake
    if spec == "raise":  # for tests: an evaluator that always fails

        def broken(key: str, params: list[float]) -> dict:
            raise RuntimeError("this evaluator always fails")

        return broken
    if spec == "die":  # for tests: a solve that kills its process (a crash in the solver, an OOM kill)

        def dying(key: str, params: list[float]) -> dict:
            os.kill(os.getpid(), signal.SIGKILL)
            raise AssertionError("unreachable")

        return dying
    from inner_solver import evaluate  # imported lazily: a sleeping worker stays small
    from scenarios.model import Scenario

    scenario = Scenario.model_validate(scenario_dict)

    def real(key: str, params: list[float]) -> dict:
        return evaluate(scenario, params).model_dump(mode="json")

    return real


FAILED_RANK = 10**6  # a failed evaluation ranks after every real one


class NotEvaluated(Exception):
    """No result, and not the plan's fault (the worker's solver will not start, the run stopped
    mid-solve): ``evaluate_safely`` lets it through, so nothing is recorded for the plan, and
    its job goes back to the queue (the worker's lease runs out, or it is gone)."""


class EvaluationError(RuntimeError):
    """An evaluation that failed out of this process (in a solver process): its message says
    how, its traceback, if any, was logged where it happened."""


def failed_result(key: str, params: list[float], reason: str) -> dict:
    """The result of an evaluation that did not give one: infeasible, ranked last, with why."""
    return {
        "key": key,
        "params": params,
        "feasible": False,
        "objective_min": float(FAILED_RANK),
        "total_time_min": float(FAILED_RANK),
        "dropped": [],
        "ugv_energy_over_mj": float(FAILED_RANK),
        "reasons": [reason],
        "failed": True,
    }


def evaluate_safely(evaluate: Evaluator, key: str, params: list[float]) -> dict:
    """An evaluation that raises, or returns what the store would refuse (a NaN objective, a
    missing field), becomes an infeasible result with the reason, recorded once, instead of
    killing the worker (and, job after job, every worker)."""
    try:
        result = evaluate(key, params)
        EvaluationSummary.model_validate(result)
        if (result.get("solver") or {}).get("hit_safety_limit"):
            log.warning("the solve of %s hit the wall-time guard before its budget: it may not repeat", key)
        return result
    except NotEvaluated:
        raise
    except EvaluationError as exc:
        log.error("evaluation of %s failed: %s", key, exc)
        return failed_result(key, params, f"evaluation failed: {exc}")
    except Exception as exc:
        log.exception("evaluation of %s failed", key)
        return failed_result(key, params, f"evaluation failed: {type(exc).__name__}: {exc}")
