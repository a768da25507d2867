"""The thin process wrapper shared by every agent: session, liveliness, config, population
mirror (snapshot by query, then updates), submit-and-wait, and a clean stop."""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
import time
import uuid

import numpy as np
import zenoh

from agents.cli.errors import TERMINATED
from agents.search import ParamSpace, make_agent
from population_store.bus import JOIN_S, BusOptions, Keys, open_session, request_retry
from population_store.protocol import (
    ConfigRequest,
    Control,
    Evaluated,
    Member,
    PopulationRequest,
    PopulationSnapshot,
    PopulationUpdate,
    ProtocolError,
    RemoveReply,
    RemoveRequest,
    ResultsReply,
    ResultsRequest,
    RunConfig,
    StopReply,
    StopRequest,
    SubmitReply,
    SubmitRequest,
    decode,
)
from population_store.ranking import sort_members
from scenarios.model import Scenario

log = logging.getLogger("ateams.agent")
RESULT_POLL_S = 2.0


class Stopped(Exception):
    """The run has stopped."""


TERM_GRACE_S = 10  # s: the unwinding a SIGTERM starts may take this long, then SIGALRM ends it


def exit_on_sigterm(grace_s: int = TERM_GRACE_S) -> None:
    """SIGTERM unwinds like Ctrl-C, so ``with`` blocks close their zenoh sessions; and arms an
    alarm, whose default action ends the process, in case the unwinding hangs (a session that
    does not close): a child's SIGTERM from a dead parent (``die_with_parent``) has no SIGKILL
    behind it, so a hung child would be left running. It exits TERMINATED (143), not 0: on a
    machine without the store, ``ateams launch`` takes a process's 0 for the run's end."""

    def on_sigterm(*_: object) -> None:
        signal.alarm(grace_s)
        sys.exit(TERMINATED)

    signal.signal(signal.SIGTERM, on_sigterm)


class BusContext:
    """The Context an agent's search logic runs against, backed by the store over zenoh."""

    def __init__(self, session: zenoh.Session, run: str, kind: str, agent_id: str, seed: int) -> None:
        self.session, self.run, self.kind, self.agent_id = session, run, kind, agent_id
        self.keys = Keys(run)
        self.config = request_retry(session, self.keys.config, ConfigRequest(run=run), RunConfig, JOIN_S)
        self.scenario = Scenario.model_validate(self.config.scenario)
        self.space = ParamSpace.of(self.scenario)
        self.capacity = self.config.population_size
        self.rng = np.random.default_rng(seed)
        self.priority = 0  # the agent's own (Agent.priority), set by run_agent
        self.stop_event = threading.Event()
        self.changed = threading.Condition()
        self.members: dict[str, Member] = {}
        self.seq = -1
        self.results: dict[str, Member] = {}
        self.results_cv = threading.Condition()
        self.asked = 0
        self._subs = [
            session.declare_subscriber(self.keys.control, self._on_control),
            session.declare_subscriber(self.keys.population, self._on_update),
            session.declare_subscriber(self.keys.evaluated(agent_id), self._on_evaluated),
        ]
        self.token = session.liveliness().declare_token(self.keys.alive(kind, agent_id))
        self.evaluate([])  # say hello: the store lists every agent that joined, even one that never asks
        self.resync()

    # -- bus callbacks -------------------------------------------------------------------
    def _decode(self, sample: zenoh.Sample, model: type) -> object:
        if sample.kind == zenoh.SampleKind.DELETE:
            return None
        try:
            return decode(sample.payload.to_bytes(), model, run=self.run)
        except ProtocolError as exc:
            log.warning("dropped a sample on %s: %s", sample.key_expr, exc)
            return None

    def _on_control(self, sample: zenoh.Sample) -> None:
        msg = self._decode(sample, Control)
        if msg is not None and msg.action == "stop":
            self.stop_event.set()
            with self.changed:
                self.changed.notify_all()
            with self.results_cv:
                self.results_cv.notify_all()

    def _on_update(self, sample: zenoh.Sample) -> None:
        msg: PopulationUpdate | None = self._decode(sample, PopulationUpdate)
        if msg is None:
            return
        with self.changed:
            if msg.seq != self.seq + 1:
                self.seq = -2  # a gap: the next population() re-syncs by query
            else:
                for m in msg.added:
                    self.members[m.key] = m
                for k in msg.removed:
                    self.members.pop(k, None)
                self.seq = msg.seq
            self.changed.notify_all()
        with self.results_cv:
            for m in msg.added:
                self.results[m.key] = m
            self.results_cv.notify_all()

    def _on_evaluated(self, sample: zenoh.Sample) -> None:
        msg = self._decode(sample, Evaluated)
        if msg is not None:
            with self.results_cv:
                self.results[msg.member.key] = msg.member
                self.results_cv.notify_all()

    # -- Context -------------------------------------------------------------------------
    def resync(self) -> None:
        snap = request_retry(
            self.session, self.keys.population, PopulationRequest(run=self.run), PopulationSnapshot
        )
        with self.changed:
            self.members = {m.key: m for m in snap.members}
            self.seq = snap.seq
        if snap.stopped:
            self.stop_event.set()

    def population(self) -> list[Member]:
        self._check()
        if self.seq < 0:
            self.resync()
        with self.changed:
            return sort_members(list(self.members.values()))

    def evaluate(self, candidates: list[list[float]]) -> list[Member | None]:
        self._check()
        req = SubmitRequest(
            run=self.run, agent=self.agent_id, kind=self.kind, candidates=candidates, priority=self.priority
        )
        reply = request_retry(self.session, self.keys.submit, req, SubmitReply)
        self.asked += len(candidates)
        if reply.stopped:
            self.stop_event.set()
        out: dict[int, Member | None] = {}
        waiting: dict[int, str] = {}
        for i, item in enumerate(reply.items):
            if item.member is not None or item.key is None:
                out[i] = item.member
                if item.error:
                    log.warning("candidate rejected: %s", item.error)
            else:
                waiting[i] = item.key
        last_poll = time.monotonic()
        while waiting:
            self._check()
            with self.results_cv:
                for i, key in list(waiting.items()):
                    if key in self.results:
                        out[i] = self.results[key]
                        del waiting[i]
                if waiting:
                    self.results_cv.wait(0.5)
            if waiting and time.monotonic() - last_poll > RESULT_POLL_S:  # a put may have been lost
                last_poll = time.monotonic()
                got = request_retry(
                    self.session,
                    self.keys.results,
                    ResultsRequest(run=self.run, keys=list(waiting.values())),
                    ResultsReply,
                )
                with self.results_cv:
                    for m in got.members:
                        self.results[m.key] = m
        return [out[i] for i in range(len(candidates))]

    def remove(self, keys: list[str], reason: str) -> int:
        self._check()
        req = RemoveRequest(run=self.run, agent=self.agent_id, keys=keys, reason=reason)
        return request_retry(self.session, self.keys.remove, req, RemoveReply).removed

    def stop(self, reason: str) -> None:
        """Ask the store to stop the run (every process then leaves)."""
        request_retry(
            self.session,
            self.keys.stop,
            StopRequest(run=self.run, agent=self.agent_id, reason=reason),
            StopReply,
        )
        self.stop_event.set()

    def wait_for_change(self, timeout_s: float) -> None:
        self._check()
        with self.changed:
            self.changed.wait(timeout_s)
        self._check()

    def _check(self) -> None:
        if self.stop_event.is_set():
            raise Stopped


def run_agent(
    opts: BusOptions,
    run: str,
    kind: str,
    agent_id: str | None = None,
    seed: int | None = None,
    instance: int | None = None,
) -> int:
    """Start one agent of ``kind``; it joins a running search and leaves when it stops.
    ``instance`` (``make_agent``): ``ateams run`` and ``ateams launch`` number the agents of a
    kind; one attached by hand without it draws numbers of its own, unless a ``seed`` is given
    (then instance 0: what that seed repeats)."""
    exit_on_sigterm()
    uid = uuid.uuid4().hex
    agent_id = agent_id or f"{kind}-{os.getpid()}-{uid[:4]}"
    if instance is None:
        instance = 0 if seed is not None else 1 + int(uid[4:12], 16)
    with open_session(opts) as session:
        ctx = BusContext(session, run, kind, agent_id, seed if seed is not None else 0)
        base_seed = ctx.config.seed if seed is None else seed
        agent, ctx.rng = make_agent(kind, base_seed, ctx.config, instance)
        ctx.priority = getattr(agent, "priority", 0)
        log.info("%s joined run %s (seed %d, instance %d)", agent_id, run, base_seed, instance)
        try:
            while True:
                try:
                    agent.step(ctx)
                except (ProtocolError, TimeoutError) as exc:  # the store refused or is away: carry on
                    log.warning("%s: %s; retrying", agent_id, exc)
                    ctx.stop_event.wait(1.0)
        except Stopped:
            log.info("%s: run stopped after %d evaluations asked", agent_id, ctx.asked)
    return 0
