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
from population_store.bus import BusOptions, Keys, open_session, request_retry
from population_store.protocol import (
    CompleteReply,
    CompleteRequest,
    ConfigRequest,
    Control,
    LeaseReply,
    LeaseRequest,
    ProtocolError,
    RunConfig,
    decode,
)

log = logging.getLogger("ateams.worker")
Evaluator = Callable[[str, list[float]], dict]


def make_evaluator(spec: str, scenario_dict: dict) -> Evaluator:
    """``inner`` (the real solver) or ``sleep:SECONDS`` (a stand-in for transport tests:
    it sleeps, then returns a fixed function of the parameters)."""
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
    if spec != "inner":
        raise ValueError(f"unknown evaluator {spec!r}: use inner or sleep:SECONDS")
    from inner_solver import evaluate  # imported lazily: a sleeping worker stays small
    from scenarios.model import Scenario

    scenario = Scenario.model_validate(scenario_dict)

    def real(key: str, params: list[float]) -> dict:
        return evaluate(scenario, params).model_dump(mode="json")

    return real


FAILED_RANK = 10**6  # a failed evaluation ranks after every real one


def evaluate_safely(evaluate: Evaluator, key: str, params: list[float]) -> dict:
    """An evaluation that raises becomes an infeasible result with the reason, recorded once,
    instead of killing the worker (and, job after job, every worker)."""
    try:
        return evaluate(key, params)
    except Exception as exc:
        log.exception("evaluation of %s failed", key)
        return {
            "key": key,
            "params": params,
            "feasible": False,
            "objective_min": float(FAILED_RANK),
            "total_time_min": float(FAILED_RANK),
            "dropped": [],
            "ugv_energy_over_mj": float(FAILED_RANK),
            "reasons": [f"evaluation failed: {type(exc).__name__}: {exc}"],
            "failed": True,
        }


def run_worker(opts: BusOptions, run: str, evaluator: str = "inner", worker_id: str | None = None) -> int:
    exit_on_sigterm()
    worker_id = worker_id or f"w{os.getpid()}-{uuid.uuid4().hex[:4]}"
    keys = Keys(run)
    with open_session(opts) as session:
        _token = session.liveliness().declare_token(keys.alive("worker", worker_id))
        config = request_retry(session, keys.config, ConfigRequest(run=run), RunConfig)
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
                lease = request_retry(
                    session, keys.jobs, LeaseRequest(run=run, worker=worker_id), LeaseReply, 120
                )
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
            ack = request_retry(session, keys.complete, req, CompleteReply, 600)
            done += 1
            if ack.duplicate:
                log.info("job %d was already done elsewhere", job.job_id)
            job = ack.next_job
            if ack.stopped:
                break
        log.info("worker %s: %d jobs done", worker_id, done)
    return 0
