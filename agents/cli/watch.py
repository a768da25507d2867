"""``ateams watch``: a live terminal view of a running search, from any machine.

It joins at any time: the population and the history of improvements by query, then
population updates, stats and liveliness as they come.
"""

from __future__ import annotations

import contextlib
import math
import sys
import threading
import time
import uuid

import zenoh
from rich.console import Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from agents.run import AGENT_KINDS
from population_store.bus import Keys, request_retry
from population_store.protocol import (
    Member,
    PopulationRequest,
    PopulationSnapshot,
    PopulationUpdate,
    ProtocolError,
    Stats,
    decode,
)
from population_store.ranking import IMPROVEMENT_MIN, sort_members

ROLES = ("store", "worker", *AGENT_KINDS)
FINAL_SNAPSHOT_S = 2.0  # s: the last snapshot's deadline once the run has stopped
SNAPSHOT_WAIT_S = 30.0  # s: how long the first snapshot waits for the run's store


class Watcher:
    """The watched state of one run, kept current by the bus callbacks."""

    def __init__(self, session: zenoh.Session, run: str) -> None:
        self.session, self.run, self.keys = session, run, Keys(run)
        self.lock = threading.Lock()
        self.stats: Stats | None = None
        self.stats_at = 0.0
        self.members: dict[str, Member] = {}
        self.history: list[dict] = []
        self.seq = -1
        self.stale = False  # an update brought a better plan than the history's last: re-query
        self.stopped_reason: str | None = None
        self.rejected = 0  # garbled or foreign samples: counted and the last one shown
        self.last_rejection = ""
        self._subs = [
            session.declare_subscriber(self.keys.stats, self._on_stats),
            session.declare_subscriber(self.keys.population, self._on_update),
        ]
        # Online as a watcher: at the run's end the store lingers until every process of the
        # run, this one included, has gone, so the last snapshot below finds it still serving.
        self._token = session.liveliness().declare_token(self.keys.alive("watch", uuid.uuid4().hex[:8]))
        try:
            self.snapshot(deadline_s=2.0)
        except TimeoutError:
            print(
                f"no store of run {run!r} answers yet: waiting up to {SNAPSHOT_WAIT_S:.0f} s "
                "(is the run id right? ateams run prints it at start)",
                file=sys.stderr,
                flush=True,
            )
            self.snapshot(deadline_s=SNAPSHOT_WAIT_S)

    def snapshot(self, deadline_s: float = SNAPSHOT_WAIT_S) -> None:
        snap = request_retry(
            self.session,
            self.keys.population,
            PopulationRequest(run=self.run),
            PopulationSnapshot,
            deadline_s,
        )
        with self.lock:
            self.members = {m.key: m for m in snap.members}
            self.seq, self.history, self.stale = snap.seq, snap.history, False
            if snap.stopped:
                self.stopped_reason = snap.stop_reason

    def final_snapshot(self) -> None:
        """The run's last population once it has stopped (or as of the stats, for --once); the
        view so far if the store has gone (it lingers at most 3 s for the run's processes to
        hear the stop)."""
        with contextlib.suppress(TimeoutError):
            self.snapshot(deadline_s=FINAL_SNAPSHOT_S)

    def _on_stats(self, sample: zenoh.Sample) -> None:
        try:
            st = decode(sample.payload.to_bytes(), Stats, run=self.run)
        except ProtocolError as exc:
            self._reject(sample, exc)
            return
        with self.lock:
            self.stats, self.stats_at = st, time.monotonic()
            if st.stopped:
                self.stopped_reason = st.stop_reason

    def _reject(self, sample: zenoh.Sample, exc: ProtocolError) -> None:
        with self.lock:
            self.rejected += 1
            self.last_rejection = f"{sample.key_expr}: {exc}"

    def _on_update(self, sample: zenoh.Sample) -> None:
        try:
            up = decode(sample.payload.to_bytes(), PopulationUpdate, run=self.run)
        except ProtocolError as exc:
            self._reject(sample, exc)
            return
        with self.lock:
            if up.seq != self.seq + 1:
                self.seq = -2  # a gap: the next refresh queries the snapshot
                return
            for m in up.added:
                self.members[m.key] = m
            for k in up.removed:
                self.members.pop(k, None)
            self.seq = up.seq
            # The history comes by query only: a new best in an update would show in the
            # population above an improvements list that does not have it yet.
            # (By the store's own rule, ``improves``: a near tie is not an improvement it records.)
            last = self.history[-1]["objective_min"] if self.history else math.inf
            self.stale |= any(m.feasible and m.objective_min < last - IMPROVEMENT_MIN for m in up.added)

    def online(self) -> dict[str, list[str]]:
        """Processes online, by role, from their liveliness tokens."""
        out: dict[str, list[str]] = {r: [] for r in ROLES}
        for reply in self.session.liveliness().get(self.keys.alive_all, timeout=2.0):
            if reply.ok is not None:
                role, ident = str(reply.ok.key_expr).split("/")[-2:]
                if ident not in out.setdefault(role, []):  # this session's own token came twice
                    out[role].append(ident)
        return out

    def progress(self, st: Stats | None, members: list[Member]) -> str:
        """The head line after the run's id: time, evaluations, rate, population, best."""
        if st is None:
            return ""
        best = f"{st.best.objective_min:.2f} min" if st.best and st.best.feasible else "none feasible yet"
        return (
            f"   {st.elapsed_s:.0f} s   evaluations {st.evaluations} done, {st.in_flight} in flight, "
            f"{st.queued} queued, {st.evals_per_s:.1f}/s   population {len(members)} "
            f"({sum(m.feasible for m in members)} feasible)   best {best}"
        )

    def wait_for_stats(self, timeout_s: float = 3.0) -> None:
        """Until the first stats publication (every 0.25 s) has come, the run has stopped, or
        ``timeout_s`` has passed: a view drawn once has its head line."""
        end = time.monotonic() + timeout_s
        while self.stats is None and time.monotonic() < end and not self.stopped_reason:
            time.sleep(0.05)

    def log_line(self) -> str:
        """One line of progress, for a watch whose output is not a terminal (a log file)."""
        with self.lock:
            st, members = self.stats, list(self.members.values())
        return f"run {self.run}{self.progress(st, members)}"

    def render(self, online: dict[str, list[str]], rows: int = 15) -> Group:
        with self.lock:
            st, members, history = self.stats, sort_members(list(self.members.values())), list(self.history)
        head = Text(f"run {self.run}", style="bold")
        head.append(self.progress(st, members))
        if self.stopped_reason:
            head.append(f"\nstopped: {self.stopped_reason}", style="bold red")
        if self.rejected:
            head.append(
                f"\nrejected {self.rejected} garbled or foreign message(s), the last: ", style="yellow"
            )
            head.append(self.last_rejection[:200])
        agents = Table(title="online", title_justify="left", show_edge=False)
        agents.add_column("role")
        agents.add_column("count", justify="right")
        agents.add_column("ids")
        for role, ids in online.items():
            agents.add_row(role, str(len(ids)), " ".join(sorted(ids))[:80])
        pop = Table(
            title=f"population (best {min(rows, len(members))} of {len(members)})", title_justify="left"
        )
        for col in (
            "#",
            "s1x",
            "s1y",
            "s2x",
            "s2y",
            "w1",
            "w2",
            "depot",
            "objective",
            "feasible",
            "agent",
            "age s",
        ):
            pop.add_column(col, justify="right" if col not in ("agent", "feasible") else "left")
        now = st.elapsed_s if st else 0.0
        for i, m in enumerate(members[:rows], 1):
            p = m.params
            pop.add_row(
                str(i),
                *(f"{v:.3f}" for v in p[:4]),
                f"{p[4]:g}",
                f"{p[5]:g}",
                f"{p[6]:g}",
                f"{m.objective_min:.2f}",
                "yes" if m.feasible else f"no ({m.dropped} dropped)",
                m.agent,
                f"{max(0.0, now - m.created_s):.0f}",
            )
        imp = Table(title="improvements of the best", title_justify="left", show_edge=False)
        for col in ("t s", "evaluations", "objective", "agent"):
            imp.add_column(col, justify="right" if col != "agent" else "left")
        for h in history[-8:]:
            imp.add_row(f"{h['t_s']:.0f}", str(h["evaluations"]), f"{h['objective_min']:.2f}", h["agent"])
        return Group(head, agents, pop, imp)


WIDTH = 140  # columns of a view that is not drawn on a terminal (--once, a log)
LOG_EVERY_S = 5.0  # s: a progress line this often when the output is not a terminal
SNAPSHOT_EVERY_S = 5.0  # s: a live view queries the store this often besides gaps and new bests


def _requery_due(w: Watcher, last_snapshot: float, every_s: float) -> bool:
    """Whether a view queries the store again: after a gap in the updates, a new best the
    history lacks (``stale``), or ``every_s`` since the last query (a store gone for good then
    ends the view with its TimeoutError)."""
    return w.seq < 0 or w.stale or time.monotonic() - last_snapshot >= every_s


def watch(session: zenoh.Session, run: str, once: bool, refresh_s: float = 1.0) -> int:
    from rich.console import Console

    w = Watcher(session, run)
    if once:
        w.wait_for_stats()
        w.final_snapshot()  # the history as of the stats, not 3 s before
        Console(width=WIDTH).print(w.render(w.online()))
        return 0
    if not sys.stdout.isatty():
        return _log(w, refresh_s)
    with Live(w.render(w.online()), refresh_per_second=4, screen=False, vertical_overflow="visible") as live:
        last_snapshot = time.monotonic()
        while True:
            time.sleep(refresh_s)
            if _requery_due(w, last_snapshot, SNAPSHOT_EVERY_S):
                w.snapshot()
                last_snapshot = time.monotonic()
            live.update(w.render(w.online()))
            if w.stopped_reason:
                w.final_snapshot()
                live.update(w.render(w.online()))
                return 0


def _log(w: Watcher, refresh_s: float) -> int:
    """The watch into a file or a pipe: a live view redraws nothing there (rich printed only the
    last frame, 80 columns wide, its numbers cut), so a progress line every LOG_EVERY_S and the
    full view, WIDTH columns, once the run stops."""
    from rich.console import Console

    console = Console(width=WIDTH)
    w.wait_for_stats()
    last_line = last_snapshot = time.monotonic() - LOG_EVERY_S
    while True:
        if time.monotonic() - last_line >= LOG_EVERY_S:
            console.print(w.log_line(), highlight=False, soft_wrap=True)
            sys.stdout.flush()
            last_line = time.monotonic()
        if w.stopped_reason:
            w.final_snapshot()
            console.print(w.render(w.online()))
            return 0
        time.sleep(refresh_s)
        # Queried every LOG_EVERY_S too, as the live view does: without it a store gone for
        # good (killed) left the log repeating its last line.
        if _requery_due(w, last_snapshot, LOG_EVERY_S):
            w.snapshot()
            last_snapshot = time.monotonic()
