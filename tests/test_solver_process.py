"""The worker's solver process: real child processes, the real OR-Tools solve."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from agents.evaluators import NotEvaluated, evaluate_safely, make_evaluator
from agents.run import run_config
from agents.search.space import ParamSpace
from agents.solver_process import (
    SolveCancelled,
    SolverDied,
    SolverError,
    SolverProcess,
    SolverRefused,
    SolveTooLong,
)
from scenarios import Scenario
from tests.helpers import wait_for


def _plan(scenario1: Scenario) -> list[float]:
    return ParamSpace.of(scenario1).from_unit(np.full(7, 0.5))


@pytest.fixture
def closing():
    made: list[SolverProcess] = []
    yield made
    for s in made:
        s.close()


@pytest.fixture
def started(closing):
    """A solver process of ``spec`` loaded with ``scenario``, closed after the test."""

    def start(spec: str, scenario: Scenario | dict, **kw) -> SolverProcess:
        solver = SolverProcess(spec, **kw)
        closing.append(solver)
        solver.load(scenario if isinstance(scenario, dict) else scenario.model_dump(mode="json"))
        return solver

    return start


def test_a_real_solve_leaves_the_worker_free_and_repeats_the_in_process_answer(scenario1, started) -> None:
    """The reason for the child: OR-Tools holds the GIL through a solve, so a renewal asked from
    a thread of the worker waited for the solve's end (d29a112). Here the worker's wait is a
    poll of the pipe: ticks every 50 ms all through a solve of about a second."""
    scenario = run_config("t", "scenario1", {"budget": 800}).scenario
    solver = started("inner", scenario)
    ticks: list[float] = []
    start = time.monotonic()
    got = solver("k", _plan(scenario1), lambda: ticks.append(time.monotonic()) or True, 0.05)
    took = time.monotonic() - start
    assert took > 0.3, f"the solve took {took:.2f} s: too short to tell"
    gaps = np.diff([start, *ticks, start + took])
    assert len(ticks) >= 3 and gaps.max() < 0.3 * took, (len(ticks), gaps.max(), took)
    here = make_evaluator("inner", scenario)("k", _plan(scenario1))  # deterministic mode: the same
    assert got["solver"].pop("solve_time_s") > 0.3 and here["solver"].pop("solve_time_s") > 0
    assert got == here


def test_a_solver_killed_mid_solve_is_reported_and_started_again(scenario1, started) -> None:
    solver = started("sleep:1", scenario1)
    first = solver.process.pid
    with pytest.raises(SolverDied, match=r"died \(signal SIGKILL\) while solving k"):
        solver("k", [1.0] * 7, lambda: os.kill(first, signal.SIGKILL) or True, 0.05)
    assert solver("k2", [1.0] * 7)["key"] == "k2"  # in a new process
    assert solver.starts == 2 and solver.process.pid != first


def test_a_solve_past_the_limit_is_killed_between_ticks(scenario1, started) -> None:
    """Killed at the limit, not at the next tick after it (ticks every 10 s here)."""
    solver = started("sleep:30", scenario1, limit_s=0.5)
    start = time.monotonic()
    with pytest.raises(SolveTooLong, match=r"ran past (0|1) s: its process was killed"):
        solver("k", [1.0] * 7, every_s=10.0)
    assert time.monotonic() - start < 5 and solver.process.poll() is not None


def test_a_solve_given_up_by_its_tick_ends_its_process(scenario1, started) -> None:
    solver = started("sleep:30", scenario1)
    with pytest.raises(SolveCancelled):
        solver("k", [1.0] * 7, lambda: False, 0.05)
    assert solver.process.poll() is not None
    assert issubclass(SolveCancelled, NotEvaluated)  # evaluate_safely records nothing for it


def test_a_tick_that_raises_leaves_no_answer_for_the_next_solve(scenario1, started) -> None:
    """The solve left in flight would have answered the next call with its result (the next
    job's result the previous plan's): the process is ended, the next call gets a new one."""
    solver = started("sleep:0.3", scenario1)

    def broken() -> bool:
        raise RuntimeError("the bus broke")

    with pytest.raises(RuntimeError, match="the bus broke"):
        solver("k1", [1.0] * 7, broken, 0.05)
    assert solver("k2", [2.0] * 7)["key"] == "k2" and solver.starts == 2


def test_an_evaluator_that_raises_is_an_error_and_the_process_serves_on(scenario1, started) -> None:
    solver = started("raise", scenario1)
    for key in ("a", "b"):
        with pytest.raises(SolverError, match="RuntimeError: this evaluator always fails"):
            solver(key, [1.0] * 7)
    assert solver.starts == 1 and solver.process.poll() is None


def test_a_solver_refusing_its_scenario_says_why_and_is_no_plans_fault(scenario1, started) -> None:
    broken = {**scenario1.model_dump(mode="json"), "targets": "none"}
    with pytest.raises(SolverRefused, match="could not start: ValidationError"):
        started("inner", broken)

    def refused(key: str, params: list[float]) -> dict:
        raise SolverRefused("the solver process could not start")

    with pytest.raises(SolverRefused):  # not made a failed result of the plan
        evaluate_safely(refused, "k", [1.0] * 7)


def test_the_solver_process_dies_with_its_worker(tmp_path) -> None:
    """A worker killed by kill -9 leaves no solver behind (it would solve on, unseen)."""
    script = (
        "import sys\n"
        "from agents.solver_process import SolverProcess\n"
        "from scenarios import load_scenario\n"
        "s = SolverProcess('sleep:0')\n"
        "s.load(load_scenario('scenario1').model_dump(mode='json'))\n"
        "print(s.process.pid, flush=True)\n"
        "sys.stdin.read()\n"
    )
    worker = subprocess.Popen(
        [sys.executable, "-c", script], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        child = int(worker.stdout.readline())
        os.kill(child, 0)  # it runs
        worker.kill()
        worker.wait(10)

        def gone() -> bool:
            try:
                os.kill(child, 0)
            except ProcessLookupError:
                return True
            with open(f"/proc/{child}/stat") as f:  # a zombie waiting for init to reap it is gone too
                return f.read().split(") ")[1].startswith("Z")

        wait_for(gone, 10, "the solver process to end with its worker")
    finally:
        worker.kill()


def test_a_solve_is_killed_only_well_past_what_its_settings_allow() -> None:
    from agents.worker import SOLVE_LIMIT_S, solve_limit_s

    assert solve_limit_s({"solver": {"mode": "deterministic", "budget": 30}}) == SOLVE_LIMIT_S
    assert solve_limit_s({"solver": {"mode": "wall_time", "time_limit_s": 0.5}}) == SOLVE_LIMIT_S
    assert solve_limit_s({"solver": {"mode": "wall_time", "time_limit_s": 3600}}) == 7260


def test_a_job_solver_renews_until_refused_and_gives_up_when_the_run_stops(scenario1, started) -> None:
    """The worker's side of the lease (the store's rule is test_store's, the whole path a fault
    test's): a renewal each tick while the store grants it, none once refused, one that fails
    (the store away) asked again; a run stopped mid-solve gives the solve up, undelivered."""
    import threading

    from agents.worker import JobSolver
    from population_store.protocol import Job

    solver = started("sleep:0.5", scenario1)
    asked: list[int] = []

    def renew(job_id: int) -> bool:
        asked.append(job_id)
        if len(asked) == 1:
            raise TimeoutError("no answer")
        return len(asked) < 3

    stop = threading.Event()
    jobs = JobSolver(solver, renew, 0.05, stop)
    got = jobs(Job(job_id=7, key="k", params=[1.0] * 7, attempt=1))
    assert got is not None and got["key"] == "k" and asked == [7, 7, 7]
    stop.set()
    assert jobs(Job(job_id=8, key="k8", params=[2.0] * 7, attempt=1)) is None
    assert solver.process.poll() is not None and asked == [7, 7, 7]
