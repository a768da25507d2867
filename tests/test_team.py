"""Integration: the real router, store, agents and workers as processes on loopback."""

from __future__ import annotations

import json
import os
import socket
import sqlite3
import subprocess
import time
from pathlib import Path

import pytest
import zenoh

from population_store.bus import BusConfigError, BusOptions, Keys, open_session, request, request_retry
from population_store.protocol import (
    VERSION,
    Member,
    PopulationRequest,
    PopulationSnapshot,
    PopulationUpdate,
    Stats,
    StopReply,
    StopRequest,
    decode,
)
from population_store.ranking import member_rank
from tests.helpers import ATEAMS, free_port, start_sleep_run, wait_for


def _leftovers(run: str) -> list[str]:
    ps = subprocess.run(["pgrep", "-af", f"--run {run}"], capture_output=True, text=True)
    return [line for line in ps.stdout.splitlines() if "pgrep" not in line]


@pytest.fixture(scope="session")
def solver_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, subprocess.CompletedProcess, str]:
    """One real run on scenario 3 with the real inner solver, a small budget and a short search."""
    out = tmp_path_factory.mktemp("run")
    run = "itest-solver"
    proc = subprocess.run(
        [
            *ATEAMS,
            "run",
            "--scenario",
            "scenario3",
            "--workers",
            "2",
            "--max-evals",
            "24",
            "--budget",
            "5",
            "--population-size",
            "8",
            "--seed",
            "3",
            "--run",
            run,
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    return out, proc, run


def test_run_finishes_with_a_feasible_sorted_result(solver_run) -> None:
    out, proc, run = solver_run
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert (
        f"--run {run}" in proc.stdout
        and "evaluations, " in proc.stdout
        and ": max_evals reached" in proc.stdout
    )
    result = json.loads((out / "result.json").read_text())
    assert result["stop_reason"].startswith("max_evals") and result["evaluations"] >= 24
    assert result["best"]["feasible"] and result["best"]["scenario"] == "scenario3"
    pop = [Member.model_validate(m) for m in result["population"]]
    assert pop and [member_rank(m) for m in pop] == sorted(member_rank(m) for m in pop)
    assert {a["kind"] for a in result["agents"].values()} >= {"constructor", "ga", "nm"}
    assert sum(a["evaluations_asked"] for a in result["agents"].values()) >= result["evaluations"]
    # The best follows the ranking (0.01 min buckets, then the tie-break): within 0.01 of its history.
    assert (
        result["history"]
        and abs(result["history"][-1]["objective_min"] - result["best"]["objective_min"]) <= 0.01
    )
    assert result["scenario"]["name"] == "scenario3"


def test_every_archived_plan_was_evaluated_exactly_once(solver_run) -> None:
    out, _, _ = solver_run
    db = sqlite3.connect(out / "store.sqlite")
    keys = [k for (k,) in db.execute("SELECT key FROM archive")]
    done = db.execute("SELECT key, attempt FROM jobs WHERE status = 'done'").fetchall()
    assert len(keys) == len(set(keys)) == len(done)
    assert sorted(k for k, _ in done) == sorted(keys)
    assert all(attempt == 1 for _, attempt in done)  # no fault here: each job ran once


def test_a_report_from_the_stores_database_matches_the_runs_result(solver_run, tmp_path: Path) -> None:
    """A run started with ``ateams store`` has only its database: ``ateams report`` on it writes
    the result.json ``ateams run`` would have (the same best and population) and the report."""
    out, _, _ = solver_run
    r = subprocess.run(
        [*ATEAMS, "report", str(out / "store.sqlite"), "--out", str(tmp_path)], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    ran, rebuilt = (json.loads(p.read_text()) for p in (out / "result.json", tmp_path / "result.json"))
    assert rebuilt["best"] == ran["best"] and rebuilt["population"] == ran["population"]
    assert rebuilt["wall_time_s"] == rebuilt["last_evaluation_s"] > 0
    assert all((tmp_path / f).exists() for f in ("report.md", "route.png", "phases.png", "convergence.png"))
    again = subprocess.run([*ATEAMS, "report", str(tmp_path / "x.sqlite")], capture_output=True, text=True)
    assert again.returncode == 2 and "does not exist" in again.stderr
    # Beside the run's own result.json, a rebuilt one is refused rather than written over it.
    own = subprocess.run([*ATEAMS, "report", str(out / "store.sqlite")], capture_output=True, text=True)
    assert own.returncode == 2 and "exists (the run's own result)" in own.stderr
    assert json.loads((out / "result.json").read_text()) == ran
    folder = subprocess.run(
        [*ATEAMS, "report", str(out), "--out", str(tmp_path / "f")], capture_output=True, text=True
    )
    assert folder.returncode == 0 and (tmp_path / "f" / "report.md").exists(), folder.stderr


def test_no_process_is_left_behind(solver_run) -> None:
    _, _, run = solver_run
    assert _leftovers(run) == []


def test_attach_an_improver_and_join_late(tmp_path: Path) -> None:
    """A late joiner gets the snapshot by query and then follows updates; an extra NM agent
    attached mid-run is seen online and is credited with evaluations."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    run = "itest-attach"
    keys = Keys(run)
    team = start_sleep_run(
        endpoint, run, tmp_path, 250, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    extra = None
    try:
        with open_session(BusOptions(connect=(endpoint,)), deadline_s=30) as s:
            stats: list[Stats] = []
            updates: list[PopulationUpdate] = []
            _a = s.declare_subscriber(
                keys.stats, lambda smp: stats.append(decode(smp.payload.to_bytes(), Stats))
            )
            _b = s.declare_subscriber(
                keys.population, lambda smp: updates.append(decode(smp.payload.to_bytes(), PopulationUpdate))
            )
            wait_for(lambda: stats and stats[-1].evaluations >= 10, 60, "10 evaluations")
            snap = request(s, keys.population, PopulationRequest(run=run), PopulationSnapshot)
            assert snap.members and snap.seq > 0
            wait_for(lambda: any(u.seq > snap.seq for u in updates), 30, "an update after the snapshot")
            extra = subprocess.Popen(
                [*ATEAMS, "agent", "nm", "--connect", endpoint, "--run", run],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )

            def nm_online() -> int:
                return len(list(s.liveliness().get(f"{keys.root}/alive/nm/*", timeout=2.0)))

            wait_for(lambda: nm_online() == 2, 30, "two NM agents online")
        team.wait(180)
        extra.wait(30)
    finally:
        for p in (team, extra):
            if p is not None and p.poll() is None:
                p.kill()
    assert team.returncode == 0, team.stdout.read()[-2000:]
    result = json.loads((tmp_path / "result.json").read_text())
    nm = [a for a in result["agents"].values() if a["kind"] == "nm"]
    assert len(nm) == 2 and all(a["evaluations_asked"] > 0 for a in nm)
    assert extra.returncode == 0 and _leftovers(run) == []


def test_store_rejects_bad_messages_and_keeps_serving(tmp_path: Path, capsys) -> None:
    """Garbage, another version, another run, oversize and out-of-range plans: each gets an
    error reply (or a per-candidate error), and the store goes on answering. A process of the
    release before is told why in one line."""
    import random

    import msgpack
    import typer
    from pydantic import BaseModel

    from agents.cli.errors import one_line_errors
    from agents.run import Team
    from population_store.protocol import RunConfig, SubmitReply, SubmitRequest, encode
    from population_store.sqlite_store import SqliteStore
    from scenarios import load_scenario

    run = "itest-bad"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = RunConfig(run=run, scenario=load_scenario("scenario1").model_dump(mode="json"))
    SqliteStore(tmp_path / "s.db", cfg).close()
    team = Team(log_dir=tmp_path)
    keys = Keys(run)
    try:
        team.start("router", ["router", "--listen", endpoint])
        team.start("store", ["store", "--db", str(tmp_path / "s.db"), "--connect", endpoint, "--run", run])
        with open_session(BusOptions(connect=(endpoint,)), deadline_s=30) as s:
            good = SubmitRequest(
                run=run, agent="t", kind="t", candidates=[[4.99, 11.65, 14.70, 4.02, 20, 20, 1]]
            )
            wait_for(lambda: _answers(s, keys.submit, encode(good)), 30, "the store to answer")
            bad = [
                b"\xc1garbage",
                msgpack.packb({"v": 9, "run": run}),
                encode(good.model_copy(update={"run": "someone-else"})),
                b"\x00" * ((1 << 20) + 10),
            ]
            rng = random.Random(7)
            fuzz = [rng.randbytes(rng.randrange(0, 300)) for _ in range(100)]
            fuzz += [
                msgpack.packb({"v": VERSION, "run": run, rng.choice("abcxyz"): rng.random()})
                for _ in range(100)
            ]
            for key in (
                keys.submit,
                keys.jobs,
                keys.complete,
                keys.renew,
                keys.remove,
                keys.population,
                keys.results,
            ):
                for payload in bad + fuzz:  # 204 per key
                    replies = list(s.get(key, payload=payload, timeout=5.0))
                    assert len(replies) == 1 and replies[0].err is not None, key
            nan = SubmitRequest(
                run=run,
                agent="t",
                kind="t",
                candidates=[[float("nan"), 1, 2, 3, 4, 5, 1], [4.99, 11.65, 14.70, 4.02, 99, 20, 1]],
            )
            # A worker of the release before (version 1) asking for a job is told why not.
            old = msgpack.packb({"v": 1, "run": run, "worker": "w-old"})
            (answer,) = s.get(keys.jobs, payload=old, timeout=5.0)
            assert answer.err is not None
            assert "version 1" in (why := answer.err.payload.to_string()) and "one ateams release" in why

            class OldConfigRequest(BaseModel):  # the release before's, as its worker sends it
                v: int = 1
                run: str

            @one_line_errors
            def old_join() -> RunConfig:
                return request(s, keys.config, OldConfigRequest(run=run), RunConfig)

            with pytest.raises(typer.Exit) as info:
                old_join()
            assert info.value.exit_code == 2  # a setup error: asking again will not help
            (line,) = capsys.readouterr().err.strip().splitlines()
            assert line.startswith("ateams: error: ateams/itest-bad/config: unsupported message version 1")
            reply = request(s, keys.submit, nan, SubmitReply)
            assert "not a finite number" in reply.items[0].error and "w1 = 99" in reply.items[1].error
            again = request(s, keys.submit, good, SubmitReply)
            assert again.items[0].key == "b1@1413,b2@11280,w20,w20,d1"
        db = sqlite3.connect(tmp_path / "s.db")
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        assert db.execute("SELECT count(*) FROM jobs").fetchone()[0] == 1
        assert team.procs[1][1].poll() is None  # the store is still running
    finally:
        team.stop()


def _answers(s: zenoh.Session, key: str, payload: bytes) -> bool:
    return any(r.ok is not None for r in s.get(key, payload=payload, timeout=2.0))


def test_the_store_lingers_at_the_end_until_the_runs_processes_have_gone(tmp_path: Path) -> None:
    """At a run's end the store stays while a process of the run is online, so it hears the
    stop, and leaves as soon as the last one has gone, not after its whole linger (a run paid
    3 s at its end for it)."""
    endpoint, run = f"tcp/127.0.0.1:{free_port()}", "itest-linger"
    keys = Keys(run)
    log = (tmp_path / "procs.log").open("wb")
    router = subprocess.Popen([*ATEAMS, "router", "--listen", endpoint], stdout=log, stderr=subprocess.STDOUT)
    store_args = ["store", "--db", str(tmp_path / "s.sqlite"), "--run", run, "--connect", endpoint]
    store = subprocess.Popen([*ATEAMS, *store_args, "--linger-s", "60"], stdout=log, stderr=subprocess.STDOUT)
    try:
        with open_session(BusOptions(connect=(endpoint,)), deadline_s=30) as s:
            token = s.liveliness().declare_token(keys.alive("ga", "itest"))  # an agent, online
            stats: list[Stats] = []
            _sub = s.declare_subscriber(
                keys.stats, lambda smp: stats.append(decode(smp.payload.to_bytes(), Stats))
            )
            wait_for(lambda: stats, 30, "the store's stats")
            request_retry(
                s, keys.stop, StopRequest(run=run, agent="itest", reason="test over"), StopReply, 30
            )
            wait_for(lambda: stats[-1].stopped, 10, "the stop in the stats")
            watched_until = time.monotonic() + 1.5  # an observation window, not a synchronisation
            while time.monotonic() < watched_until:
                assert store.poll() is None, "the store left while an agent of the run was online"
                time.sleep(0.1)
            token.undeclare()
            assert store.wait(20) == 0  # far inside the 60 s linger
    finally:
        for p in (store, router):
            if p.poll() is None:
                p.terminate()
                p.wait(10)
        log.close()


def test_a_session_gives_up_at_once_when_its_router_has_exited() -> None:
    """open_session stops retrying as soon as ``gone`` names a reason (``ateams run``: the router
    it started has exited), instead of waiting out its deadline, and that reason is the error: a
    router that died at start-up left the run waiting 20 s for 'cannot reach a zenoh router'."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    t0 = time.monotonic()
    with pytest.raises(ConnectionError, match=r"the router exited \(code 1\)"):
        open_session(
            BusOptions(connect=(endpoint,)), deadline_s=60, gone=lambda: "the router exited (code 1)"
        )
    assert time.monotonic() - t0 < 10, "it waited for the deadline"


def test_how_long_a_session_retries_its_router_is_set_by_the_environment(monkeypatch) -> None:
    """ATEAMS_CONNECT_S sets the retries' deadline (``ateams run`` gives its children, started
    beside the router, as long as it waits itself); a value that is not seconds is named."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    monkeypatch.setenv("ATEAMS_CONNECT_S", "0.5")
    t0 = time.monotonic()
    with pytest.raises(ConnectionError, match="cannot reach a zenoh router"):
        open_session(BusOptions(connect=(endpoint,)))
    assert 0.5 <= time.monotonic() - t0 < 5, "the deadline was not the environment's"
    monkeypatch.setenv("ATEAMS_CONNECT_S", "soon")
    with pytest.raises(BusConfigError, match="ATEAMS_CONNECT_S='soon': expected a number of seconds"):
        open_session(BusOptions(connect=(endpoint,)))


def test_ateams_run_refuses_a_bad_connect_deadline_before_it_creates_anything(tmp_path: Path) -> None:
    out = tmp_path / "out"
    env = {**os.environ, "ATEAMS_CONNECT_S": "-3"}
    r = subprocess.run(
        [*ATEAMS, "run", "--out", str(out)], capture_output=True, text=True, env=env, timeout=60
    )
    assert r.returncode == 2 and "ATEAMS_CONNECT_S='-3': expected a number of seconds above 0" in r.stderr
    assert not out.exists()


def test_a_store_that_dies_under_ateams_run_is_an_error_not_an_empty_result(tmp_path: Path) -> None:
    """The store killed mid-run: `ateams run` says which process died and where its log is, exits
    1, writes no result and leaves no process behind (it exited 0 with stop_reason None). Its
    children were started with the team's router deadline in their environment."""
    endpoint, run, out = f"tcp/127.0.0.1:{free_port()}", "dies", tmp_path / "out"
    p = start_sleep_run(endpoint, run, out, 100000, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:

        def store_pid() -> int | None:
            ps = subprocess.run(["pgrep", "-f", f"store --db {out}"], capture_output=True, text=True)
            pids = [int(x) for x in ps.stdout.split()]
            return pids[0] if pids else None

        def evaluated() -> int:
            try:
                return (
                    sqlite3.connect(out / "store.sqlite")
                    .execute("SELECT count(*) FROM archive")
                    .fetchone()[0]
                )
            except sqlite3.Error:
                return 0

        wait_for(lambda: store_pid() is not None and evaluated() >= 3, 60, "the store serving")
        pid = store_pid()
        environ = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
        assert b"ATEAMS_CONNECT_S=20.0" in environ
        subprocess.run(["kill", "-9", str(pid)], check=True)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 1, err[-1500:]
    assert f"the store exited (code -9) before the run stopped: see {out / 'store.log'}" in err
    assert not (out / "result.json").exists()
    ps = subprocess.run(["pgrep", "-af", f"--run {run}"], capture_output=True, text=True).stdout
    assert [line for line in ps.splitlines() if "pgrep" not in line] == []


def test_a_router_that_cannot_listen_says_so_and_exits(tmp_path: Path) -> None:
    """An endpoint another process holds fails the same way on every restart: exit 2, as bad
    input, which supervisors do not restart (it exited 1, a crash, restarted with back-off). An
    address not on this machine (192.0.2.10, a documentation address) may be one not assigned
    yet at boot: exit 1, restarted."""
    with socket.socket() as held:  # the endpoint is taken
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        cases = (
            (
                f"tcp/127.0.0.1:{port}",
                2,
                " (not retried: another process holds it): ",
                "Address already in use",
            ),
            (f"tcp/192.0.2.10:{port}", 1, ": ", "Cannot assign requested address"),
        )
        for ep, code, said, needle in cases:
            p = subprocess.run(
                [*ATEAMS, "router", "--listen", ep], capture_output=True, text=True, timeout=60
            )
            assert p.returncode == code, p.stderr
            assert f"router cannot listen on {ep}{said}" in p.stderr
            assert needle in p.stderr and "Traceback" not in p.stderr


def test_a_process_opening_a_session_to_a_foreign_listener_hears_sigterm_at_once() -> None:
    """A worker pointed at a port another (non-zenoh) program listens on blocks in zenoh's open
    for its handshake timeout, 10 s: SIGTERM ends it within a second or two, not after that."""
    import signal

    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        held.settimeout(20)
        ep = f"tcp/127.0.0.1:{held.getsockname()[1]}"
        worker = subprocess.Popen(
            [*ATEAMS, "worker", "--connect", ep, "--run", "itest-foreign"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            conn, _ = held.accept()  # the worker's open is under way, in its handshake
            with conn:
                t0 = time.monotonic()
                worker.send_signal(signal.SIGTERM)
                out = worker.communicate(timeout=30)  # its pipes closed too
                took = time.monotonic() - t0
        finally:
            if worker.poll() is None:
                worker.kill()
                worker.communicate()
    assert worker.returncode == 143, out  # TERMINATED: stopped from outside, not the run's end
    assert took < 3, f"SIGTERM took {took:.1f} s"


def test_a_run_whose_workers_have_all_died_stops_and_says_why(tmp_path: Path) -> None:
    """With its one worker killed and no other online, nobody is left to evaluate: `ateams run`
    says which child exited, with its log, stops the run with the reason and exits (it waited
    for ever, silent)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run = "itest-noworkers"
    args = ["run", "--evaluator", "sleep:0.1", "--workers", "1", "--max-evals", "100000", "--rounds", "1000"]
    args += ["--population-size", "10", "--listen", endpoint, "--run", run, "--out", str(tmp_path)]
    team = subprocess.Popen([*ATEAMS, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        pattern = f"worker --evaluator sleep:0.1 --connect {endpoint} --run {run}"

        def worker_pid() -> int | None:
            out = subprocess.run(["pgrep", "-f", pattern], capture_output=True, text=True).stdout.split()
            return int(out[0]) if out else None

        pid = wait_for(worker_pid, 30, "the worker")
        subprocess.run(["kill", "-9", str(pid)], check=True)
        _, err = team.communicate(timeout=60)
    finally:
        if team.poll() is None:
            team.kill()
    assert team.returncode == 0, err
    assert f"worker0 exited with code -9 before the run's end: see {tmp_path / 'worker0.log'}" in err
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["stop_reason"].startswith("every worker exited before the run's end"), result["stop_reason"]
    assert _leftovers(run) == []


def test_a_silent_store_is_retried_with_warnings_then_said_in_one_line(
    tmp_path: Path, monkeypatch, caplog, capsys
) -> None:
    """No store answers a run's requests (a mistyped run id, a store gone for good): the request
    is retried, with a warning now and then, up to its deadline; then the error names the key
    and the time, and a command says it in one line (it was a TimeoutError's traceback)."""
    import logging

    import typer

    from agents.cli.errors import one_line_errors
    from population_store import bus
    from population_store.protocol import ConfigRequest, RunConfig

    monkeypatch.setattr(bus, "OUTAGE_SAY_S", 0.3)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log = (tmp_path / "router.log").open("wb")
    router = subprocess.Popen([*ATEAMS, "router", "--listen", endpoint], stdout=log, stderr=subprocess.STDOUT)
    try:
        with open_session(BusOptions(connect=(endpoint,)), deadline_s=30) as s:

            @one_line_errors
            def join() -> RunConfig:
                return request_retry(s, Keys("nobody").config, ConfigRequest(run="nobody"), RunConfig, 1.5)

            with caplog.at_level(logging.WARNING, logger="ateams.bus"), pytest.raises(typer.Exit) as info:
                join()
        assert info.value.exit_code == 75  # no store on the run: a later try may find one
        (line,) = capsys.readouterr().err.strip().splitlines()
        assert line.startswith("ateams: error: ateams/nobody/config: ") and "gave up after 1.5 s" in line
        assert any(
            "no answer for" in r.getMessage() and "is the run id right?" in r.getMessage()
            for r in caplog.records
        )
    finally:
        router.terminate()
        router.wait(10)
        log.close()


@pytest.mark.parametrize("fork", [False, True], ids=["interpreters", "forks"])
def test_a_team_closes_the_log_files_it_opens_for_its_children(tmp_path: Path, fork: bool) -> None:
    """Each child writes to its own copy of its log; the parent's was left to the garbage
    collector (a ResourceWarning for each child started). Both ways of starting them."""
    import gc
    import warnings

    from agents.run import Team

    team = Team(log_dir=tmp_path, fork=fork)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ResourceWarning)
        for i in range(3):
            team.start(f"p{i}", ["--help"])
        gc.collect()
    try:
        assert all(p.wait(60) == 0 for _, p in team.procs)
    finally:
        team.stop()
    # Only warnings about this team's logs: the collection may also find an earlier test's
    # leftovers (seen once in a full run), which this test is not about.
    ours = [w for w in caught if issubclass(w.category, ResourceWarning) and str(tmp_path) in str(w.message)]
    assert ours == []
    assert all("Usage:" in (tmp_path / f"p{i}.log").read_text() for i in range(3))


def test_children_get_one_blas_thread_unless_the_environment_says_otherwise(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from agents.run import child_env

    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    assert child_env({"X": "1"})["OPENBLAS_NUM_THREADS"] == "1" and child_env({"X": "1"})["X"] == "1"
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "4")
    assert child_env()["OPENBLAS_NUM_THREADS"] == "4"
