"""``ateams worker``: lease jobs, evaluate them, return each result until acknowledged.

The solves run in a child process (``agents/solver_process.py``); the worker waits on it, and
every third of the lease meanwhile renews the job's lease (``Renewer``, without waiting for the
store's answer), so a solve longer than the lease is not handed to a second worker. A hung
worker still loses its job: a stopped process renews nothing, and a solve is killed past
``solve_limit_s``."""

from __future__ import annotations

import logging
import os
import threading
import uuid
from collections.abc import Callable

import zenoh

from agents.evaluators import evaluate_safely, failed_result
from agents.process import exit_on_sigterm
from agents.solver_process import SOLVE_LIMIT_S, SolveCancelled, SolverDied, SolverProcess
from population_store.bus import (
    JOIN_S,
    BusOptions,
    Keys,
    decoded_reply,
    first_answer,
    open_session,
    request_retry,
)
from population_store.protocol import (
    CompleteReply,
    CompleteRequest,
    ConfigRequest,
    Control,
    Job,
    LeaseReply,
    LeaseRequest,
    ProtocolError,
    RenewReply,
    RenewRequest,
    RunConfig,
    decode,
    encode,
)

log = logging.getLogger("ateams.worker")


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


class Renewer:
    """A job's lease renewed without waiting for the store's answer: each call asks once and
    says whether the job is still held as far as the answers so far tell (True until one says
    it is not: done elsewhere, or leased again). Why: the renewal is asked on the worker's one
    thread, between its polls of the solver process, and a request that waited for its reply
    (up to 5 s from a slow store) held up the worker's noticing the solve's answer that long
    (a review's finding). An answer that does not come is logged; the lease may run out then,
    which the store's rules allow for."""

    def __init__(
        self, session: zenoh.Session, keys: Keys, run: str, worker_id: str, timeout_s: float
    ) -> None:
        self.session, self.key, self.run, self.worker = session, keys.renew, run, worker_id
        self.timeout_s = timeout_s
        self.released: set[int] = set()  # jobs the store said this worker no longer holds
        self.lock = threading.Lock()

    def forget(self, job_id: int) -> None:
        """A job leased (again) to this worker: an earlier refusal of it no longer holds (its
        lease ran out, its result was not taken, and the store leased it here once more)."""
        with self.lock:
            self.released.discard(job_id)

    def __call__(self, job_id: int) -> bool:
        with self.lock:
            if job_id in self.released:
                return False
        msg = RenewRequest(run=self.run, worker=self.worker, job_id=job_id)
        replies: list[zenoh.Reply] = []

        def reply(r: zenoh.Reply) -> None:
            """An answer is heard at once; an error (a refusal, zenoh's ``Timeout``) at the
            query's end, where no answer came (``first_answer`` says why)."""
            replies.append(r)
            if r.ok is not None and first_answer(replies) is r:
                self.heard(job_id, r)

        def done() -> None:  # the query is over (answered, timed out, or nobody to answer)
            answer = first_answer(replies)
            if answer is None:
                log.warning("could not renew the lease of job %d: no answer", job_id)
            elif answer.ok is None:
                self.heard(job_id, answer)

        self.session.get(
            self.key,
            handler=zenoh.handlers.Callback(reply, done),
            payload=encode(msg),
            timeout=self.timeout_s,
        )
        return True

    def heard(self, job_id: int, reply: zenoh.Reply) -> None:
        """A reply to a renewal (on zenoh's thread)."""
        try:
            renewed = decoded_reply(reply, self.key, RenewReply, self.timeout_s, run=self.run).renewed
        except (ProtocolError, TimeoutError) as exc:
            log.warning("could not renew the lease of job %d: %s", job_id, exc)
            return
        if not renewed:
            with self.lock:
                self.released.add(job_id)


def solve_limit_s(scenario: dict) -> float:
    """How long a solve may run before it is killed: SOLVE_LIMIT_S (a deterministic solve stops
    at its budget, or at the solver's own 60 s guard a call), or twice a wall-time limit and a
    minute where that is longer (a wall-time solve may make several calls of its limit)."""
    solver = scenario.get("solver") or {}
    if solver.get("mode") == "wall_time":
        return max(SOLVE_LIMIT_S, 2 * float(solver.get("time_limit_s") or 0.0) + 60.0)
    return SOLVE_LIMIT_S


class JobSolver:
    """One job at a time solved in the worker's solver process, its lease renewed meanwhile.

    A job the solver process died on is solved once more in a new one, then recorded as failed
    with why: a plan that kills its solver each time (a crash) would otherwise be leased again
    and again, and take down one worker after another. A solver that will not start is the
    worker's fault, not the plan's: SolverStartError goes through, the worker exits and its job
    is leased again."""

    def __init__(
        self,
        solver: SolverProcess,
        renew: Callable[[int], bool],
        every_s: float,
        stop: threading.Event,
        forget: Callable[[int], None] | None = None,
    ) -> None:
        """``renew(job_id)``: whether the job is still held (False ends its renewals);
        ``forget(job_id)``, called as a job begins: what ``renew`` knew of that job before."""
        self.solver, self.renew, self.every_s, self.stop = solver, renew, every_s, stop
        self.forget = forget

    def __call__(self, job: Job) -> dict | None:
        """The job's result, or None when the run stopped while it was solved (given up)."""
        holding = True
        if self.forget is not None:
            self.forget(job.job_id)

        def tick() -> bool:
            nonlocal holding
            if self.stop.is_set():
                return False
            if holding:
                try:
                    holding = self.renew(job.job_id)
                except Exception as exc:  # the store away, say: the lease may run out, no harm
                    log.warning("could not renew the lease of job %d: %s", job.job_id, exc)
                    return True
                if not holding:
                    log.warning("the store did not renew job %d: it is done or leased again", job.job_id)
            return True

        def solve(key: str, params: list[float]) -> dict:
            try:
                return self.solver(key, params, tick, self.every_s)
            except SolverDied as exc:
                log.warning("%s: solving it once more in a new solver process", exc)
                return self.solver(key, params, tick, self.every_s)

        try:
            return evaluate_safely(solve, job.key, job.params)
        except SolveCancelled:
            log.info("the run stopped: the solve of job %d (%s) given up", job.job_id, job.key)
            return None


def run_worker(opts: BusOptions, run: str, evaluator: str = "inner", worker_id: str | None = None) -> int:
    exit_on_sigterm()
    worker_id = worker_id or f"w{os.getpid()}-{uuid.uuid4().hex[:4]}"
    keys = Keys(run)
    solver = SolverProcess(evaluator, ("--run", run))  # first: its imports overlap our joining the run
    try:
        with open_session(opts) as session:
            try:
                _token = session.liveliness().declare_token(keys.alive("worker", worker_id))
                config = request_retry(session, keys.config, ConfigRequest(run=run), RunConfig, JOIN_S)
                solver.load(config.scenario, solve_limit_s(config.scenario))
                every_s = config.lease_s / 3

                renew = Renewer(session, keys, run, worker_id, timeout_s=min(5.0, every_s))
                log.info("worker %s serving run %s (%s)", worker_id, run, evaluator)
                stop = threading.Event()
                done = serve_jobs(
                    session, keys, run, worker_id, JobSolver(solver, renew, every_s, stop, renew.forget), stop
                )
                log.info("worker %s: %d jobs done", worker_id, done)
            finally:
                solver.close()  # before the session's close, which may take a while
    finally:
        solver.close()
    return 0


def serve_jobs(
    session: zenoh.Session,
    keys: Keys,
    run: str,
    worker_id: str,
    solve: Callable[[Job], dict | None],
    stop: threading.Event,
) -> int:
    """Lease, solve and deliver jobs until the run stops (``stop`` is set when it is heard): the
    number done. A solve given up (None) is not delivered."""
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
        result = solve(job)
        if result is None:
            break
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
    return done
