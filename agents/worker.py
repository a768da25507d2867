"""``ateams worker``: lease jobs, evaluate them, return each result until acknowledged."""

from __future__ import annotations

import logging
import os
import threading
import time
import uuid
from collections.abc import Callable

import zenoh

from agents.process import exit_on_sigterm
from population_store.bus import JOIN_S, BusOptions, Keys, open_session, request_retry
from population_store.protocol import (
    CompleteReply,
    CompleteRequest,
    ConfigRequest,
    Control,
    EvaluationSummary,
    LeaseReply,
    LeaseRequest,
    ProtocolError,
    RunConfig,
    decode,
)

log = logging.getLogger("ateams.worker")
Evaluator = Callable[[str, list[float]], dict]


def check_evaluator(spec: str) -> str:
    """An evaluator spec, or a ValueError saying what one is: checked where it is given (the
    CLI, a team file), since a worker that fails on it at start leaves a run with nobody to
    evaluate."""
    if spec in ("inner", "raise"):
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
    from inner_solver import evaluate  # imported lazily: a sleeping worker stays small
    from scenarios.model import Scenario

    scenario = Scenario.model_validate(scenario_dict)

    def real(key: str, params: list[float]) -> dict:
        return evaluate(scenario, params).model_dump(mode="json")

    return real


FAILED_RANK = 10**6  # a failed evaluation ranks after every real one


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
    except Exception as exc:
        log.exception("evaluation of %s failed", key)
        return failed_result(key, params, f"evaluation failed: {type(exc).__name__}: {exc}")


def deliver(
    session: zenoh.Session, keys: Keys, req: CompleteRequest, params: list[float], stop: threading.Event
) -> CompleteReply | None:
    """Hand a result to the store until it is acknowledged; None when it cannot be. The store
    may be restarting, so a silence is retried for ten minutes, but not once the run has
    stopped: the store leaves a few seconds after the stop, and a worker that went on offering
    a result finished after that exited with an error ten minutes later and was restarted by
    ``ateams launch``, again and again. A result the store refuses (an error reply) is logged
    and replaced by a failed result with the store's reason, offered once: a refusal that
    repeats (a result over the size limit) would otherwise send the job round the queue for
    ever. If that is refused too, the job is left to its lease and the worker goes on."""
    while True:
        try:
            return request_retry(session, keys.complete, req, CompleteReply, stop=stop)
        except ProtocolError as exc:
            log.error("the store refused the result of job %d (%s): %s", req.job_id, req.key, exc)
            if req.evaluation.get("failed") or "internal error:" in str(exc):
                # An internal error (its database, say) may pass: the job goes back on its lease
                # and the plan is evaluated again, rather than recorded as failed for good.
                return CompleteReply(run=req.run, accepted=False)
            failed = failed_result(req.key, params, f"the store refused the result: {exc}"[:1000])
            req = CompleteRequest(**{**req.model_dump(), "evaluation": failed})
        except TimeoutError:
            if not stop.is_set():
                raise
            log.warning("run stopped: the result of job %d (%s) was not delivered", req.job_id, req.key)
            return None


def run_worker(opts: BusOptions, run: str, evaluator: str = "inner", worker_id: str | None = None) -> int:
    exit_on_sigterm()
    worker_id = worker_id or f"w{os.getpid()}-{uuid.uuid4().hex[:4]}"
    keys = Keys(run)
    with open_session(opts) as session:
        _token = session.liveliness().declare_token(keys.alive("worker", worker_id))
        config = request_retry(session, keys.config, ConfigRequest(run=run), RunConfig, JOIN_S)
        evaluate = make_evaluator(evaluator, config.scenario)
        stop = threading.Event()
        work = threading.Event()  # set when the store announces new jobs, or the run stops

        def on_control(sample: zenoh.Sample) -> None:
            try:
                decode(sample.payload.to_bytes(), Control, run=run)
                stop.set()
                work.set()
            except ProtocolError as exc:
                log.warning("dropped a control sample: %s", exc)

        _sub = session.declare_subscriber(keys.control, on_control)
        _queued = session.declare_subscriber(keys.queued, lambda _s: work.set())
        idle, done = 0.02, 0
        job = None
        log.info("worker %s serving run %s (%s)", worker_id, run, evaluator)
        while not stop.is_set():
            if job is None:
                try:
                    lease = request_retry(
                        session, keys.jobs, LeaseRequest(run=run, worker=worker_id), LeaseReply, stop=stop
                    )
                except TimeoutError:
                    if stop.is_set():  # the run stopped and its store left while we asked
                        break
                    raise
                if lease.stopped:
                    break
                job = lease.job
            if job is None:
                # Wait for the store's announcement; poll now and then in case one was lost.
                work.wait(idle)
                work.clear()
                idle = min(1.0, idle * 2)
                continue
            idle = 0.02
            result = evaluate_safely(evaluate, job.key, job.params)
            req = CompleteRequest(
                run=run, worker=worker_id, job_id=job.job_id, key=job.key, evaluation=result, lease_next=True
            )
            ack = deliver(session, keys, req, job.params, stop)
            if ack is None:
                break
            if ack.accepted:
                done += 1
            else:  # a stray (a job the store no longer knows), or a result it could not record
                log.warning("the store did not take the result of job %d (%s)", job.job_id, job.key)
            if ack.duplicate:
                log.info("job %d was already done elsewhere", job.job_id)
            job = ack.next_job
            if ack.stopped:
                break
        log.info("worker %s: %d jobs done", worker_id, done)
    return 0
