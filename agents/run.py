"""``ateams run``: the whole team on loopback as child processes, progress, result, clean-up."""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.lifetime import ateams_command, die_with_parent
from agents.zygote import Forked, Zygote, ZygoteError
from population_store.bus import (
    CONNECT_ENV,
    BusOptions,
    Keys,
    check_endpoints,
    connect_deadline_s,
    open_session,
    request,
)
from population_store.protocol import ProtocolError, RunConfig, Stats, StopReply, StopRequest, decode
from population_store.ranking import sort_members
from population_store.sqlite_store import SqliteStore

log = logging.getLogger("ateams.run")

AGENT_KINDS = ("constructor", "ga", "nm", "compass", "sweep", "destroyer")


def parse_patient_kinds(text: str) -> list[str]:
    """``"sweep,nm"`` as RunConfig.patient_kinds, ``"none"`` as [] (every evaluation counts).
    An empty value is refused, not read as none (an unset shell variable would switch the
    default off unnoticed), and so is a kind that is not an agent's."""
    kinds = [k.strip() for k in text.split(",")]
    if kinds == ["none"]:
        return []
    if "none" in kinds or "" in kinds:
        raise ValueError(
            f"patient kinds {text!r}: give agent kinds, comma-separated, or none alone (every "
            "evaluation counts)"
        )
    return check_patient_kinds(kinds)


def check_patient_kinds(kinds: list[str]) -> list[str]:
    """``kinds`` if each is an agent's kind (once each, in order), else a ValueError naming it."""
    if unknown := [k for k in kinds if k not in AGENT_KINDS]:
        raise ValueError(
            f"unknown agent kind {unknown[0]!r} in patient kinds: use some of {', '.join(AGENT_KINDS)}"
        )
    return list(dict.fromkeys(kinds))


ROUTER_WAIT_S = 20.0  # how long the team waits for its router to listen (or $ATEAMS_CONNECT_S if longer)


class TeamError(RuntimeError):
    """A process the run cannot go on without exited before the run stopped."""


def run_config(
    run: str, scenario: str, solver_update: dict[str, Any] | None = None, **settings: Any
) -> RunConfig:
    """The one builder of a run's settings, for the CLI and the benchmarks: the scenario loaded
    and embedded (every process evaluates the same one), its solver settings updated when
    given (validated: a bad value raises pydantic's ValidationError), the rest RunConfig's."""
    from scenarios import SolverSettings, load_scenario

    sc = load_scenario(scenario)
    if solver_update:
        solver = SolverSettings.model_validate({**sc.solver.model_dump(), **solver_update})
        sc = sc.model_copy(update={"solver": solver})
    return RunConfig(run=run, scenario=sc.model_dump(mode="json"), **settings)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# Each child's numpy (OpenBLAS) starts a thread per core at import and would run its linear
# algebra over all of them: with one process per core that only oversubscribes, and the pool's
# start-up cost 0.06-0.13 s of CPU in each of a run's ten processes (measured: 0.41 against
# 0.47-0.52 s for an agent's imports). OpenMP's the same, as the systemd worker unit sets them.
# A value in the environment wins.
CHILD_ENV_DEFAULTS = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}


def child_env(extra: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of a process this package starts: ours, CHILD_ENV_DEFAULTS under it."""
    return {**CHILD_ENV_DEFAULTS, **os.environ, **(extra or {})}


def start_child(
    command: list[str], log: Path | None, extra_env: dict[str, str] | None = None
) -> subprocess.Popen:
    """Start a child of ``ateams run`` or ``ateams launch``: its output into ``log`` (appended;
    nowhere without one), in a session of its own, ended with its parent (``die_with_parent``),
    in ``child_env``. The parent's copy of the log is closed at once: the child has its own (a
    benchmark's runs in one process kept each; a launcher's restarts ran out of files)."""
    out = open(log, "ab") if log else subprocess.DEVNULL  # noqa: SIM115
    try:
        return subprocess.Popen(
            command,
            preexec_fn=die_with_parent,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            env=child_env(extra_env),
        )
    finally:
        if out is not subprocess.DEVNULL:
            out.close()


FORK_ENV = "ATEAMS_FORK"  # 0: a team's processes are new interpreters, not forks of its zygote


@dataclass
class Team:
    """The child processes of one run, stopped together. Forked from a zygote of the team's
    (``agents/zygote.py``: the package imported once, not once a process) unless ``fork`` is
    off ($ATEAMS_FORK=0 too) or the zygote cannot fork, when each is a new interpreter
    (``start_child``)."""

    procs: list[tuple[str, subprocess.Popen | Forked]] = field(default_factory=list)
    log_dir: Path | None = None
    env: dict[str, str] = field(default_factory=dict)  # added to the children's environment
    fork: bool = True
    zygote: Zygote | None = None

    def prepare(self) -> None:
        """Start the zygote now, so that its imports overlap what the caller does before the
        first ``start``."""
        if os.environ.get(FORK_ENV, "1") == "0" or not sys.platform.startswith("linux"):
            self.fork = False
        if self.fork and self.zygote is None:
            try:
                # The children's environment is the zygote's, so what they import reads theirs
                # and each one's /proc/PID/environ shows it.
                self.zygote = Zygote(child_env(self.env))
            except ZygoteError as exc:
                self._no_fork(exc)

    def start(self, name: str, args: list[str]) -> subprocess.Popen | Forked:
        log = self.log_dir / f"{name}.log" if self.log_dir else None
        self.prepare()
        env = child_env(self.env)
        p: subprocess.Popen | Forked | None = None
        if self.zygote is not None and env == self.zygote.env:  # else a new interpreter reads it
            try:
                p = self.zygote.start(args, log, env)
            except ZygoteError as exc:
                if self.zygote.children:  # they died with it: the team cannot go on as it is
                    raise TeamError(f"the fork server of the team's processes {exc}") from None
                self._no_fork(exc)
        if p is None:
            p = start_child(ateams_command(args), log, self.env)
        self.procs.append((name, p))
        return p

    def _no_fork(self, exc: ZygoteError) -> None:
        log.warning("the team's processes start as new interpreters: the fork server %s", exc)
        if self.zygote is not None:
            self.zygote.close()  # ended already, or refused: reaped here
        self.fork, self.zygote = False, None

    def stop(self, grace_s: float = 5.0) -> None:
        for _, p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        end = time.monotonic() + grace_s
        for _, p in self.procs:
            try:
                p.wait(max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        if self.zygote is not None:
            self.zygote.close()
            self.zygote = None


def run_team(
    config: RunConfig,
    out: Path,
    workers: int,
    listen: str | None,
    evaluator: str = "inner",
    progress: bool = True,
    resume: bool = False,
    agent_kinds: tuple[str, ...] = AGENT_KINDS,
    fork: bool = True,
) -> dict:
    """Run a search to its end and write ``out/result.json``; return that result. ``fork``
    off starts each process as a new interpreter (``Team``), for ``bench/startup.py``."""
    wait_s = max(connect_deadline_s(), ROUTER_WAIT_S)  # a bad $ATEAMS_CONNECT_S: before anything is made
    if listen:
        check_endpoints([listen])  # a bad --listen too: a run made first blocked the next
    out.mkdir(parents=True, exist_ok=True)
    db = out / "store.sqlite"
    if not resume:
        SqliteStore(db, config).close()  # the run is created here, so children only join
    else:
        config = SqliteStore.read_config(db) or config
    run = config.run
    signal.signal(signal.SIGTERM, _interrupt)  # `kill` stops the team as Ctrl-C does
    # And SIGINT, set here: a process started in the background of a script inherits SIGINT
    # ignored, and Python then leaves it ignored (`kill -INT` did nothing to such a run).
    signal.signal(signal.SIGINT, _interrupt)
    endpoint = listen or f"tcp/127.0.0.1:{free_port()}"
    bus = ["--connect", endpoint, "--run", run]
    # The children start beside the router (below): they retry reaching it for as long as this
    # process waits for it, so a router slow to start fails here, with its log named.
    team = Team(log_dir=out, env={CONNECT_ENV: str(wait_s)}, fork=fork)
    started = time.monotonic()
    print(f"run {run}: endpoint {endpoint}  (join with: --connect {endpoint} --run {run})", flush=True)
    interrupted = False
    try:
        team.prepare()
        router = team.start("router", ["router", "--listen", endpoint])
        # The rest start beside the router, not once it listens: a process started as a new
        # interpreter spends about half a second of CPU importing before it connects (retrying
        # until the router answers), and the router's start-up overlaps theirs (forked, each
        # connects at once). Workers first: they are the scarce resource, and the first batch
        # should find them ready rather than still starting their solvers behind the agents.
        store = team.start("store", ["store", "--db", str(db), *bus])
        for i in range(workers):
            team.start(f"worker{i}", ["worker", "--evaluator", evaluator, *bus])
        for kind in agent_kinds:
            team.start(kind, ["agent", kind, "--instance", "0", *bus])

        def router_gone() -> str | None:
            code = router.poll()
            if code is None:
                return None
            return (
                f"the router exited (code {code}) before it listened on {endpoint}: see {out / 'router.log'}"
            )

        opts = BusOptions(connect=(endpoint,))
        with open_session(opts, deadline_s=wait_s, gone=router_gone) as session:
            stats_box: dict[str, Stats] = {}
            done = threading.Event()

            def on_stats(sample) -> None:
                try:
                    st = decode(sample.payload.to_bytes(), Stats, run=run)
                except ProtocolError as exc:
                    log.warning("dropped a stats sample on %s: %s", sample.key_expr, exc)
                    return
                stats_box["last"] = st
                if st.stopped:
                    done.set()

            _sub = session.declare_subscriber(Keys(run).stats, on_stats)
            said: dict[str, float] = {}  # a child that exited -> when it was said
            with Progress(enabled=progress) as show:
                while not done.wait(0.5):
                    if store.poll() is not None:
                        break
                    if "last" in stats_box:
                        show.update(stats_box["last"])
                    _say_exits(team, said, out, session, run)
                if "last" in stats_box:
                    show.update(stats_box["last"], final=True)
            code = store.wait(30)
            if code != 0 and not done.is_set():
                raise TeamError(
                    f"the store exited (code {code}) before the run stopped: see {out / 'store.log'}"
                )
    except KeyboardInterrupt:
        interrupted = True
        print("interrupted: stopping every process", file=sys.stderr)
    finally:
        team.stop()
    earlier = _earlier_wall_time(out) if resume else 0.0
    result = build_result(db, earlier + time.monotonic() - started, interrupted)
    (out / "result.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


def _earlier_wall_time(out: Path) -> float:
    """The wall time of the earlier sessions of a resumed run (from its last result.json), so
    that the result's is the run's, not the last session's alone."""
    try:
        return float(json.loads((out / "result.json").read_text()).get("wall_time_s", 0.0))
    except (OSError, ValueError, TypeError, AttributeError):
        return 0.0


def _say_exits(team: Team, said: dict[str, float], out: Path, session: Any, run: str) -> None:
    """Say once which child exited before the run's end, with its log. When every worker of
    ours has and no other worker is online (workers may join from other machines), nobody is
    left to evaluate: stop the run with the reason (it used to wait for ever, silent)."""
    for name, p in team.procs:
        code = p.poll()
        # Exit 0 is a normal end, after the stop (a worker leaves on the reply that says so,
        # maybe before the stats sample that ends this loop).
        if code not in (None, 0) and name not in said and name != "router":
            said[name] = time.monotonic()
            log_file = out / f"{name}.log"
            print(f"{name} exited with code {code} before the run's end: see {log_file}", file=sys.stderr)
    ours = [name for name, _ in team.procs if name.startswith("worker")]
    gone = [name for name, p in team.procs if name.startswith("worker") and p.poll() is not None]
    if not ours or len(gone) < len(ours) or time.monotonic() < said.get("checked", 0.0) + 5:
        return
    said["checked"] = time.monotonic()
    keys = Keys(run)
    if any(r.ok is not None for r in session.liveliness().get(keys.alive("worker", "*"), timeout=2.0)):
        return
    reason = f"every worker exited before the run's end (see {out / 'worker0.log'})"
    try:
        request(session, keys.stop, StopRequest(run=run, agent="ateams-run", reason=reason), StopReply)
    except (TimeoutError, ProtocolError) as exc:
        log.warning("could not stop the run: %s", exc)


def progress_line(st: Stats) -> str:
    best = f"{st.best.objective_min:.2f} min" if st.best and st.best.feasible else "none feasible yet"
    return (
        f"[{st.elapsed_s:6.0f} s] evaluations {st.evaluations} ({st.evals_per_s:.1f}/s), "
        f"in flight {st.in_flight}, queued {st.queued}, population {st.population} "
        f"({st.feasible} feasible), best {best}"
    )


class Progress:
    """A live line on a terminal; a plain log line every few seconds otherwise."""

    def __init__(self, enabled: bool = True, every_s: float = 5.0) -> None:
        self.enabled, self.every_s = enabled, every_s
        self.tty = sys.stdout.isatty()
        self.live = None
        self.last = 0.0

    def __enter__(self) -> Progress:
        if self.enabled and self.tty:
            from rich.live import Live

            self.live = Live("starting ...", refresh_per_second=4, transient=False)
            self.live.__enter__()
        return self

    def update(self, st: Stats, final: bool = False) -> None:
        if not self.enabled:
            return
        if self.live is not None:
            self.live.update(progress_line(st))
        elif final or time.monotonic() - self.last >= self.every_s:
            self.last = time.monotonic()
            print(progress_line(st), flush=True)

    def __exit__(self, *exc: object) -> None:
        if self.live is not None:
            self.live.__exit__(None, None, None)


def _interrupt(*_: object) -> None:
    raise KeyboardInterrupt


def recorded_result(db: Path) -> dict:
    """The result file from a store's database alone (``ateams report`` of a database, a
    stopped run's resume): its wall time the last evaluation's, the store not knowing the end."""
    result = build_result(db, wall_time_s=0.0)
    result["wall_time_s"] = result["last_evaluation_s"]
    return result


def build_result(db: Path, wall_time_s: float, interrupted: bool = False) -> dict:
    """The result file, from the store's database."""
    config = SqliteStore.read_config(db)
    store = SqliteStore.create_or_open(db, config)
    try:
        best = store.best()
        members = sort_members([store.archive[k] for k in store.population])
        return {
            "run": config.run,
            "best": store.evaluations.get(best.key) if best else None,
            "population": [m.model_dump() for m in members],
            "agents": {
                a: {"kind": s.kind, "evaluations_asked": s.asked, "improvements": s.improvements}
                for a, s in sorted(store.agents.items())
            },
            "evaluations": store.evaluated,
            "wall_time_s": wall_time_s,
            "last_evaluation_s": max((m.created_s for m in store.archive.values()), default=0.0),
            "stop_reason": "interrupted" if interrupted and not store.stopped else store.stop_reason,
            "scenario": config.scenario,
            "history": store.history,
            "settings": config.model_dump(exclude={"scenario"}),
        }
    finally:
        store.close()
