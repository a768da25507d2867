"""``ateams store``: the population store served on the zenoh bus.

Queryables (under ``ateams/<run>/``): config, submit, jobs, complete, results, remove,
population. Publications: population (updates), evaluated/<agent>, stats, control.
A malformed, foreign or oversized request gets a ``reply_err`` with the reason and is
logged; the store and its database carry on.
"""

from __future__ import annotations

import logging
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from pathlib import Path

import zenoh

from inner_solver.plan import ParamError, canonical_plan
from population_store.bus import BusOptions, Keys, open_session
from population_store.protocol import (
    CompleteReply,
    CompleteRequest,
    ConfigRequest,
    Control,
    Evaluated,
    LeaseReply,
    LeaseRequest,
    PopulationRequest,
    PopulationSnapshot,
    PopulationUpdate,
    ProtocolError,
    RemoveReply,
    RemoveRequest,
    RenewReply,
    RenewRequest,
    ResultsReply,
    ResultsRequest,
    RunConfig,
    Stats,
    StopReply,
    StopRequest,
    SubmitItem,
    SubmitReply,
    SubmitRequest,
    decode,
    encode,
)
from population_store.settings import changed_settings, kept_limits
from population_store.sqlite_store import SqliteStore
from population_store.store import MemoryStore
from scenarios.model import Scenario

log = logging.getLogger("ateams.store")
RATE_WINDOW_S = 5.0
TERM_GRACE_S = 10  # s a SIGTERM's shutdown may take, then SIGALRM ends the process
TERMINATED = 128 + signal.SIGTERM  # 143, a shell's code for it: as every ateams process a SIGTERM ends
LIVELINESS_TIMEOUT_S = 0.5  # a liveliness query on loopback answers in milliseconds


class StoreService:
    """Binds a store to the bus. All store calls go through one lock."""

    def __init__(self, session: zenoh.Session, store: MemoryStore, run: str) -> None:
        self.session = session
        self.store = store
        self.keys = Keys(run)
        self.run = run
        self.lock = threading.Lock()
        self.scenario = Scenario.model_validate(store.config.scenario)
        self.rejected = 0
        self._rate_window: deque[tuple[float, int]] = deque()  # (time, evaluations), last 5 s
        self.done = threading.Event()
        self.closing = False  # set by ``quiesce``: every request is refused from then on

    def quiesce(self) -> None:
        """Refuse every request from now on, once the one being answered is done: then no
        handler puts on the session while it closes. Why: zenoh's Python Session refuses to
        close while another thread uses it (``RuntimeError: Already borrowed``, seen when a
        SIGTERM stopped a store mid-run, whose process then hung)."""
        with self.lock:
            self.closing = True

    def serve(self) -> None:
        k = self.keys
        handlers: dict[str, Callable[[zenoh.Query], None]] = {
            k.config: self._wrap(ConfigRequest, self._config),
            k.submit: self._wrap(SubmitRequest, self._submit),
            k.jobs: self._wrap(LeaseRequest, self._lease),
            k.complete: self._wrap(CompleteRequest, self._complete),
            k.renew: self._wrap(RenewRequest, self._renew),
            k.results: self._wrap(ResultsRequest, self._results),
            k.remove: self._wrap(RemoveRequest, self._remove),
            k.population: self._wrap(PopulationRequest, self._population),
            k.stop: self._wrap(StopRequest, self._stop),
        }
        self._queryables = [self.session.declare_queryable(key, h) for key, h in handlers.items()]
        self._workers = self.session.liveliness().declare_subscriber(
            f"{k.root}/alive/worker/*", self._on_worker, history=True
        )
        self._token = self.session.liveliness().declare_token(k.alive("store", "0"))
        self._release_absent_workers()

    def _release_absent_workers(self) -> None:
        """On (re)start: a job leased to a worker that is not online goes back to the queue, one
        leased to a worker online has a lease from now (``MemoryStore.relet``)."""
        replies = self.session.liveliness().get(f"{self.keys.root}/alive/worker/*", timeout=2.0)
        online = {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in replies if r.ok is not None}
        with self.lock:
            holders = {j.worker for j in self.store.queue.leased_jobs()} - online
            for worker in holders:
                n = self.store.release_worker(worker)
                log.warning("worker %s is not online: %d job(s) back in the queue", worker, n)
            self.store.relet(online, time.time())

    # -- request plumbing ----------------------------------------------------------------
    def _publish(self, key: str, payload: bytes) -> None:
        """Put a sample; a failure is logged, never raised: the state it announces is committed
        already, and an error reply to the request that changed it would tell a worker that its
        acknowledged result was not taken."""
        try:
            self.session.put(key, payload)
        except Exception:
            log.exception("could not publish on %s", key)

    def _wrap(self, model: type, fn: Callable) -> Callable[[zenoh.Query], None]:
        def handler(query: zenoh.Query) -> None:
            try:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                msg = decode(payload, model, run=self.run)
                with self.lock:
                    reply = None if self.closing else fn(msg)
                if reply is None:  # stopping: no answer, so the asker takes it for a store away
                    return  # and retries (an error reply is a refusal, not retried)
                query.reply(query.key_expr, encode(reply))
            except ProtocolError as exc:
                self.rejected += 1
                log.warning("rejected %s: %s", query.key_expr, exc)
                query.reply_err(str(exc).encode())
            except Exception as exc:  # never let one request kill the store
                self.rejected += 1
                log.exception("error answering %s", query.key_expr)
                query.reply_err(f"internal error: {type(exc).__name__}: {exc}".encode())

        return handler

    def _config(self, _msg: ConfigRequest) -> RunConfig:
        return self.store.config

    def _submit(self, msg: SubmitRequest) -> SubmitReply:
        plans, items = [], []
        for raw in msg.candidates:
            try:
                plan = canonical_plan(self.scenario, raw)
                plans.append((plan.key, [float(v) for v in plan.params]))
                items.append(None)
            except ParamError as exc:
                items.append(SubmitItem(error=str(exc)))
        before = self.store.next_job_id
        # submit registers the agent too
        accepted = iter(self.store.submit(msg.agent, msg.kind, plans, msg.priority))
        out = [it if it is not None else next(accepted) for it in items]
        if self.store.next_job_id != before:  # new work: wake idle workers
            self._publish(self.keys.queued, b"")
        return SubmitReply(run=self.run, items=out, stopped=self.store.stopped)

    def _lease(self, msg: LeaseRequest) -> LeaseReply:
        job = self.store.lease(msg.worker, time.time())
        return LeaseReply(run=self.run, job=job, stopped=self.store.stopped)

    def _renew(self, msg: RenewRequest) -> RenewReply:
        renewed = self.store.renew(msg.job_id, msg.worker, time.time())
        return RenewReply(run=self.run, renewed=renewed, stopped=self.store.stopped)

    def _complete(self, msg: CompleteRequest) -> CompleteReply:
        c = self.store.complete(msg.job_id, msg.key, msg.evaluation, time.time())
        if c.refused:
            log.warning("ignored a result from worker %s: %s", msg.worker, c.refused)
        if c.member is not None:
            update = PopulationUpdate(
                run=self.run, seq=self.store.seq, added=[c.member], best=self.store.best()
            )
            self._publish(self.keys.population, encode(update))
            note = encode(Evaluated(run=self.run, member=c.member))
            for agent in c.waiters:
                self._publish(self.keys.evaluated(agent), note)
            self._check_stop()
        nxt = self.store.lease(msg.worker, time.time()) if msg.lease_next else None
        return CompleteReply(
            run=self.run, accepted=c.accepted, duplicate=c.duplicate, next_job=nxt, stopped=self.store.stopped
        )

    def _results(self, msg: ResultsRequest) -> ResultsReply:
        return ResultsReply(
            run=self.run, members=[self.store.archive[k] for k in msg.keys if k in self.store.archive]
        )

    def _remove(self, msg: RemoveRequest) -> RemoveReply:
        gone = self.store.remove(msg.keys, agent=msg.agent, kind="destroyer")
        if gone:
            log.info("%s removed %d member(s): %s", msg.agent, len(gone), msg.reason)
            update = PopulationUpdate(run=self.run, seq=self.store.seq, removed=gone, best=self.store.best())
            self._publish(self.keys.population, encode(update))
        return RemoveReply(run=self.run, removed=len(gone))

    def _stop(self, msg: StopRequest) -> StopReply:
        if not self.store.stopped:
            log.info("%s asks to stop: %s", msg.agent, msg.reason)
            self.store.stop(msg.reason)
            self._publish(self.keys.control, encode(Control(run=self.run, action="stop", reason=msg.reason)))
        return StopReply(run=self.run, stopped=True, reason=self.store.stop_reason or msg.reason)

    def _population(self, _msg: PopulationRequest) -> PopulationSnapshot:
        return PopulationSnapshot(
            run=self.run,
            seq=self.store.seq,
            members=self.store.members(),
            stopped=self.store.stopped,
            stop_reason=self.store.stop_reason,
            history=self.store.history,
        )

    def _on_worker(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            worker = str(sample.key_expr).rsplit("/", 1)[-1]
            with self.lock:
                n = self.store.release_worker(worker)
            if n:
                log.warning("worker %s is gone: %d job(s) back in the queue", worker, n)

    # -- housekeeping ----------------------------------------------------------------
    def _check_stop(self) -> None:
        was = self.store.stopped
        reason = self.store.check_stop(time.time())
        if reason and not was:
            log.info("stopping: %s", reason)
            self._publish(self.keys.control, encode(Control(run=self.run, action="stop", reason=reason)))

    def tick(self) -> Stats:
        with self.lock:
            self.store.expire_leases(time.time())
            self._check_stop()
            queued, leased = self.store.counts()
            now = time.monotonic()
            window = self._rate_window
            window.append((now, self.store.evaluated))
            while now - window[0][0] > RATE_WINDOW_S:
                window.popleft()
            t0, n0 = window[0]
            rate = (self.store.evaluated - n0) / (now - t0) if now > t0 else 0.0
            stats = Stats(
                run=self.run,
                elapsed_s=self.store.elapsed(),
                evaluations=self.store.evaluated,
                queued=queued,
                in_flight=leased,
                evals_per_s=rate,
                # Counted as it changes, not sorted here: a tick holds the lock every 0.25 s, and
                # sorting a population of 4,000 held the requests behind it 12 ms each time.
                population=len(self.store.population),
                feasible=self.store.feasible_members,
                best=self.store.best(),
                stopped=self.store.stopped,
                stop_reason=self.store.stop_reason,
            )
            if self.store.stopped:
                self._publish(
                    self.keys.control,
                    encode(Control(run=self.run, action="stop", reason=self.store.stop_reason)),
                )
        self._publish(self.keys.stats, encode(stats))
        return stats

    def others_alive(self) -> bool:
        """Whether a process of the run other than the store (an agent, a worker, a watcher)
        still holds its liveliness token: each drops it when it has heard the stop and exited."""
        mine = f"{self.keys.root}/alive/store/"
        replies = self.session.liveliness().get(self.keys.alive_all, timeout=LIVELINESS_TIMEOUT_S)
        return any(r.ok is not None and not str(r.ok.key_expr).startswith(mine) for r in replies)


OTHER_STORE_GRACE_S = 3.0  # s: a store killed a moment ago may still be online this long


def another_store(session: zenoh.Session, keys: Keys) -> bool:
    """Whether another store of the run is online (its liveliness token), asked until none is or
    OTHER_STORE_GRACE_S has passed: a restarted store's predecessor, killed, drops off at once."""
    end = time.monotonic() + OTHER_STORE_GRACE_S
    while True:
        replies = session.liveliness().get(keys.alive("store", "*"), timeout=1.0)
        if not any(r.ok is not None for r in replies):
            return False
        if time.monotonic() >= end:
            return True
        time.sleep(0.25)


def run_store(
    opts: BusOptions,
    run: str,
    db: Path,
    config: RunConfig | None,
    linger_s: float = 3.0,
    given: Mapping[str, str] | None = None,
) -> int:
    """Serve until the run stops, then linger so every process hears it: until no agent,
    worker or watcher is left on the run, linger_s at most. The whole linger cost every run 3 s at its end
    (a 4-evaluation run took 5.1 s, 3 of them after its last process had gone). ``given``: the
    settings of ``config`` a command line gave (option name: its text), named if a resumed run's
    recorded ones differ (``changed_settings``)."""
    terminated = threading.Event()
    serving = False

    def on_sigterm(*_: object) -> None:
        """Before serving, leave at once (nothing held); once serving, let the loop finish its
        tick and close the database, then leave with TERMINATED. The alarm (its default action
        ends the process) bounds a close that hangs, as ``agents.process.exit_on_sigterm``
        does: a dead parent's SIGTERM has no SIGKILL behind it."""
        signal.alarm(TERM_GRACE_S)
        terminated.set()
        if not serving:
            sys.exit(TERMINATED)

    signal.signal(signal.SIGTERM, on_sigterm)
    created = not Path(db).exists()
    store = SqliteStore.create_or_open(db, config)
    if store.config.run != run:
        log.error("%s holds run %r, not %r", db, store.config.run, run)
        return 2
    if config is not None and given and (changed := changed_settings(config, store.config, given)):
        log.warning(
            "%s holds run %s: resumed with its recorded settings; ignored: %s", db, run, "; ".join(changed)
        )
    if not created and (kept := kept_limits(store.config, given or {})):
        log.info("%s holds run %s: resumed with its recorded limits: %s", db, run, "; ".join(kept))
    with open_session(opts) as session:
        if another_store(session, Keys(run)):
            log.error(
                "another store serves run %s on this bus already: refusing (two stores of one run "
                "cross their results); stop it, or give this one another run id",
                run,
            )
            store.close()
            if created:  # not left behind as a run nobody serves
                for f in (Path(db), Path(f"{db}-wal"), Path(f"{db}-shm")):
                    f.unlink(missing_ok=True)
            return 2
        svc = StoreService(session, store, run)
        serving = True
        try:
            svc.serve()
            log.info("store serving run %s from %s (%d evaluated)", run, db, store.evaluated)
            if store.stopped:
                log.warning(
                    "run %s stopped already (%s): nothing to do; a new run needs another database or run id",
                    run,
                    store.stop_reason,
                )
            stopped_at = None
            while not terminated.is_set():
                stats = svc.tick()
                if stats.stopped:
                    stopped_at = stopped_at or time.monotonic()
                    waited = time.monotonic() - stopped_at
                    if waited >= linger_s or (waited > 0 and not svc.others_alive()):
                        break
                terminated.wait(0.25)
        finally:  # Ctrl-C too
            svc.quiesce()
    with svc.lock:  # the session is closed: a request begun before it finishes first
        store.close()
    if terminated.is_set():
        log.info("store stopped by a SIGTERM: run %s kept in %s (`ateams store` again resumes it)", run, db)
        return TERMINATED
    return 0
