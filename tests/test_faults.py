"""Faults with real processes on loopback: each test asserts that nothing acknowledged was lost
and nothing was recorded twice (a job may run again; only one result counts)."""

from __future__ import annotations

import json
import logging
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from agents.run import AGENT_KINDS
from population_store.bus import request_retry
from population_store.protocol import VERSION, LeaseReply, LeaseRequest, RunConfig
from population_store.sqlite_store import SqliteStore
from scenarios import load_scenario
from tests.cluster import Cluster
from tests.helpers import ATEAMS, free_port, online, start_sleep_run, wait_for

pytestmark = pytest.mark.faults


@pytest.fixture
def cluster(tmp_path: Path, request: pytest.FixtureRequest):
    c = Cluster(tmp_path, f"fault-{request.node.name[:20]}", lease_s=getattr(request, "param", 30.0))
    yield c
    c.close()


def test_killed_worker_job_is_leased_again(cluster: Cluster) -> None:
    keys = cluster.submit(6)
    a = cluster.start_worker("a", "sleep:2")
    held = wait_for(lambda: cluster.leased_by(a.pid), 30, "worker a to lease a job")
    cluster.kill("a")  # kill -9 in the middle of the job
    cluster.start_worker("b", "sleep:0.2")
    cluster.wait_all_done(keys, 60)
    cluster.check_consistent(keys)
    ((job_id, _),) = held
    assert cluster.db_rows(f"SELECT attempt FROM jobs WHERE job_id = {job_id}") == [(2,)]


def test_a_real_solve_longer_than_its_lease_keeps_the_job(tmp_path: Path) -> None:
    """A real OR-Tools solve of 4-8 s (budget 10000) under a 2.5 s lease: the worker renews the
    lease while its solver process solves, and the idle worker beside it, serving while the
    lease would have run out, never gets the job. With the solve in the worker's own process
    the renewal waited for the solve's end (OR-Tools holds the GIL) and the job was leased twice
    (d29a112, reverted)."""
    c = Cluster(tmp_path, "fault-long-solve", lease_s=2.5, solver={"budget": 10000})
    try:
        (key,) = c.submit(1)
        a = c.start_worker("a", "inner")
        ((job_id, _),) = wait_for(lambda: c.leased_by(a.pid), 60, "worker a to lease the job")
        b = c.start_worker("b", "inner")
        wait_for(lambda: "serving run" in (c.root / "b.log").read_text(), 60, "worker b to serve")
        assert c.leased_by(a.pid), "a's solve was over before b served: nothing was tested"
        c.wait_all_done([key], 60)
        c.check_consistent([key])
        assert c.db_rows(f"SELECT attempt FROM jobs WHERE job_id = {job_id}") == [(1,)]  # leased once
        (evaluation,) = c.db_rows("SELECT evaluation FROM archive")
        # It did outlast the lease (budget 6000 took 2.97-5.5 s on this machine: a 3 s lease was
        # too near).
        assert json.loads(evaluation[0])["solver"]["solve_time_s"] > 2.5
        assert b.poll() is None
        log = (c.root / "a.log").read_text()
        assert "already done elsewhere" not in log and "did not renew" not in log
    finally:
        c.close()


def test_a_renewal_is_asked_without_waiting_and_a_silent_store_holds_nothing_up(
    cluster: Cluster, caplog: pytest.LogCaptureFixture
) -> None:
    """The worker renews its lease between polls of its solve (``Renewer``): a renewal is asked
    and the call returns, the store's answer taken when it comes. A job the worker does not hold
    is refused and its renewals end; a stopped store (SIGSTOP: its link stays up) holds the
    call up for nothing, and its silence is logged. Waited for, as before, a renewal from a
    silent store took its whole timeout, and the worker noticed its solve's answer that late."""
    from agents.worker import Renewer

    cluster.submit(1)
    ask = LeaseRequest(run=cluster.run, worker="w1")
    job = request_retry(cluster.session, cluster.keys.jobs, ask, LeaseReply).job
    assert job is not None

    def lease_until() -> float:
        ((until,),) = cluster.db_rows(f"SELECT lease_until FROM jobs WHERE job_id = {job.job_id}")
        return until

    first = lease_until()
    renew = Renewer(cluster.session, cluster.keys, cluster.run, "w1", timeout_s=2.0)
    assert renew(job.job_id)
    wait_for(lambda: lease_until() > first, 10, "the store to renew the lease")
    other = job.job_id + 1  # a job nobody holds: refused, the answer coming after the call
    assert renew(other)
    wait_for(lambda: not renew(other), 10, "the store to refuse a job the worker does not hold")
    renew.forget(other)  # leased here (again) since: asked once more
    assert renew(other)
    second = lease_until()
    assert renew(job.job_id)
    wait_for(lambda: lease_until() > second, 10, "the store to renew the lease again")
    cluster.kill("store", signal.SIGSTOP)
    try:
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="ateams.worker"):
            t0 = time.monotonic()
            assert renew(job.job_id)
            took = time.monotonic() - t0

            def warned() -> list[str]:
                return [
                    r.getMessage() for r in caplog.records if f"lease of job {job.job_id}" in r.getMessage()
                ]

            wait_for(warned, 15, "the silence to be logged")
    finally:
        cluster.kill("store", signal.SIGCONT)
    assert took < 1.0, f"the renewal waited {took:.2f} s for a silent store (its timeout 2 s)"
    assert len(warned()) == 1 and "could not renew" in warned()[0]


def test_a_renewal_answered_is_not_logged_as_failed_when_the_querys_end_comes_late(
    cluster: Cluster, caplog: pytest.LogCaptureFixture
) -> None:
    """A queryable that answers and then holds on to the query (its final not sent, as a store
    stopped right after answering): at the query's timeout zenoh adds a Timeout error to the
    answer, before it or after it (both seen). The renewal was answered: nothing is logged, and
    the answer (a refusal) counts."""
    from agents.worker import Renewer
    from population_store.bus import BusOptions, open_session, request
    from population_store.protocol import RenewReply, RenewRequest, encode

    held: list[object] = []  # the queries, kept: their finals wait until the test lets go

    def store(query) -> None:
        query.reply(query.key_expr, encode(RenewReply(run=cluster.run, renewed=False)))
        held.append(query)

    with open_session(BusOptions(connect=(cluster.endpoint,)), deadline_s=30) as other:
        key = f"ateams/{cluster.run}-held/renew"
        _q = other.declare_queryable(key, store)
        wait_for(
            lambda: any(r.ok is not None for r in cluster.session.get(key, timeout=0.3)),
            10,
            "the queryable to be reachable",
        )
        probes = len(held)
        renew = Renewer(cluster.session, cluster.keys, cluster.run, "w1", timeout_s=0.5)
        renew.key = key
        heard: list[bool] = []  # whether each reply the renewer heard was an answer
        hear = renew.heard
        renew.heard = lambda job_id, reply: (heard.append(reply.ok is not None), hear(job_id, reply))  # type: ignore[method-assign]
        with caplog.at_level(logging.WARNING, logger="ateams.worker"):
            assert renew(7)
            wait_for(lambda: heard, 10, "the renewal's answer")
            # A witness query asked after the renewal with twice its timeout: when it ends, the
            # renewal's Timeout error (at 0.5 s) has come and gone.
            witness = threading.Event()
            cluster.session.get(
                key, handler=zenoh.handlers.Callback(lambda _r: None, witness.set), timeout=1.0
            )
            wait_for(witness.is_set, 10, "the witness query to end")
        assert len(held) == probes + 2, "the queryable did not hold both queries: nothing was tested"
        assert heard == [True], heard
        assert not renew(7), "the answer (a refusal) was not heard"
        assert not [r for r in caplog.records if "lease of job 7" in r.getMessage()]
        # A request, the same: its answer, not the Timeout zenoh adds to it.
        ask = RenewRequest(run=cluster.run, worker="w1", job_id=7)
        for _ in range(3):  # the Timeout came before the answer in some of the runs tried
            assert request(cluster.session, key, ask, RenewReply, timeout_s=0.3).renewed is False
        held.clear()


def test_a_plan_that_kills_its_solver_is_recorded_failed_and_the_worker_lives(cluster: Cluster) -> None:
    """A solve that kills its process (a crash in the solver, an OOM kill) takes the worker's
    solver process, not the worker: tried once more in a new one, then recorded as failed with
    why. Before, the worker died with it, and the job, leased again, killed the next worker."""
    keys = cluster.submit(2)
    w = cluster.start_worker("a", "die")
    cluster.wait_all_done(keys, 60)
    cluster.check_consistent(keys)
    rows = cluster.db_rows("SELECT evaluation FROM archive")
    reasons = [json.loads(e)["reasons"][0] for (e,) in rows]
    assert all(
        r.startswith("evaluation failed: the solver process died (signal SIGKILL)") for r in reasons
    ), reasons
    assert cluster.db_rows("SELECT attempt FROM jobs") == [(1,), (1,)] and w.poll() is None
    assert (cluster.root / "a.log").read_text().count("solving it once more in a new solver process") == 2


@pytest.mark.parametrize("cluster", [2.0], indirect=True)
def test_hung_worker_lease_runs_out_and_its_late_result_is_a_duplicate(cluster: Cluster) -> None:
    keys = cluster.submit(4)
    a = cluster.start_worker("a", "sleep:1.5")
    ((job_id, key),) = wait_for(lambda: cluster.leased_by(a.pid), 30, "worker a to lease a job")
    cluster.kill("a", signal.SIGSTOP)  # hung: its TCP link and liveliness stay up
    cluster.start_worker("b", "sleep:0.2")
    cluster.wait_all_done(keys, 60)
    before = cluster.db_rows(f"SELECT evaluation FROM archive WHERE key = '{key}'")
    cluster.kill("a", signal.SIGCONT)  # wakes, finishes the stale job, hands it in
    log = cluster.root / "a.log"
    wait_for(lambda: f"job {job_id} was already done elsewhere" in log.read_text(), 30, "a's stale result")
    cluster.check_consistent(keys)
    assert cluster.db_rows(f"SELECT evaluation FROM archive WHERE key = '{key}'") == before
    assert cluster.procs["a"].poll() is None  # nothing broke for the late worker either


def test_store_killed_and_restarted_resumes_everything(cluster: Cluster) -> None:
    keys = cluster.submit(16)
    cluster.start_worker("a", "sleep:0.3")
    cluster.start_worker("b", "sleep:0.3")
    wait_for(lambda: len(cluster.db_rows("SELECT key FROM archive")) >= 4, 60, "4 results")
    cluster.kill("store")  # kill -9
    archived = dict(cluster.db_rows("SELECT key, evaluation FROM archive"))
    (state,) = cluster.db_rows("SELECT v FROM meta WHERE k = 'state'")
    seq_before = json.loads(state[0])["seq"]
    cluster.start_store()
    cluster.wait_all_done(keys, 90)
    cluster.check_consistent(keys)
    after = dict(cluster.db_rows("SELECT key, evaluation FROM archive"))
    assert all(after[k] == v for k, v in archived.items())  # no acknowledged result lost or changed
    (state,) = cluster.db_rows("SELECT v FROM meta WHERE k = 'state'")
    assert json.loads(state[0])["seq"] >= seq_before + (len(keys) - len(archived))


def test_a_store_a_sigterm_stops_leaves_with_143_and_a_restarted_one_resumes(cluster: Cluster) -> None:
    """``kill`` or ``systemctl stop`` of the store: it ends its tick, closes its database and
    leaves with 143, as the router, workers and agents do (it used to die of the signal, -15,
    which ``ateams launch`` restarted like a crash); nothing acknowledged is lost, and a store
    started again serves the run on."""
    from agents.cli.errors import TERMINATED
    from population_store.service import TERMINATED as STORE_TERMINATED

    assert STORE_TERMINATED == TERMINATED  # the store's own copy (it does not import the CLI)
    keys = cluster.submit(8)
    cluster.start_worker("a", "sleep:0.3")
    wait_for(lambda: len(cluster.db_rows("SELECT key FROM archive")) >= 2, 60, "2 results")
    store = cluster.procs["store"]
    sent = time.monotonic()
    store.send_signal(signal.SIGTERM)
    assert store.wait(10) == TERMINATED
    assert time.monotonic() - sent < 3  # a tick, not a linger or a timeout
    assert "store stopped by a SIGTERM: run" in (cluster.root / "store.log").read_text()
    archived = dict(cluster.db_rows("SELECT key, evaluation FROM archive"))
    assert len(archived) >= 2
    cluster.start_store()
    cluster.wait_all_done(keys, 90)
    cluster.check_consistent(keys)
    after = dict(cluster.db_rows("SELECT key, evaluation FROM archive"))
    assert all(after[k] == v for k, v in archived.items())


def test_router_restart_everyone_reconnects(cluster: Cluster) -> None:
    keys = cluster.submit(12)
    cluster.start_worker("a", "sleep:0.3")
    wait_for(lambda: len(cluster.db_rows("SELECT key FROM archive")) >= 2, 60, "2 results")
    cluster.kill("router")
    # Work outstanding across the restart (one worker at 0.3 s a job): what follows is done
    # over the new router, not left over from the old one.
    assert len(cluster.db_rows("SELECT key FROM archive")) < len(keys) - 2
    cluster.start("router", "router", "--listen", cluster.endpoint)
    cluster.wait_all_done(keys, 90)
    cluster.check_consistent(keys)


def test_ctrl_c_then_resume_continues_the_same_run(tmp_path: Path) -> None:
    out = tmp_path / "out"
    args = [
        "run",
        "--evaluator",
        "sleep:0.2",
        "--workers",
        "2",
        "--max-evals",
        "40",
        "--rounds",
        "1000",
        "--population-size",
        "10",
        "--out",
        str(out),
    ]
    # Started with SIGINT ignored, as a script's background job is: the run still takes it.
    p = subprocess.Popen(
        [*ATEAMS, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )
    db = out / "store.sqlite"

    def archived() -> int:
        import sqlite3

        try:
            return sqlite3.connect(db).execute("SELECT count(*) FROM archive").fetchone()[0]
        except sqlite3.Error:
            return 0

    wait_for(lambda: archived() >= 6, 60, "6 results")
    p.send_signal(signal.SIGINT)
    out_text, _ = p.communicate(timeout=60)
    assert p.returncode == 0, out_text[-1500:]
    first = json.loads((out / "result.json").read_text())
    assert first["stop_reason"] == "interrupted"
    ps = subprocess.run(["pgrep", "-af", f"--run {first['run']}"], capture_output=True, text=True).stdout
    assert [line for line in ps.splitlines() if "pgrep" not in line] == []
    import sqlite3

    assert sqlite3.connect(db).execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    resumed_at = time.monotonic()
    again = subprocess.run(
        [*ATEAMS, "run", "--resume", "--evaluator", "sleep:0.2", "--workers", "2", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert again.returncode == 0, again.stdout[-1500:] + again.stderr[-1500:]
    result = json.loads((out / "result.json").read_text())
    assert result["run"] == first["run"] and result["stop_reason"].startswith("max_evals")
    assert result["evaluations"] >= 40 and result["evaluations"] >= first["evaluations"]
    # Both sessions' time: more than the resuming process lived (its session alone is less).
    assert result["wall_time_s"] > time.monotonic() - resumed_at > 0
    keys = [k for (k,) in sqlite3.connect(db).execute("SELECT key FROM archive")]
    assert len(keys) == len(set(keys)) == result["evaluations"]
    # A run that has stopped has nothing to resume: said, its result shown, no team started
    # (it started one that found the run over and rewrote result.json with a longer wall time).
    before = (out / "result.json").read_bytes()

    def stamped() -> list[int]:  # not SQLite's -wal and -shm: this test's own reads come and go
        return [f.stat().st_mtime_ns for f in sorted(out.iterdir()) if not f.name.endswith(("-wal", "-shm"))]

    stamps = stamped()
    third = subprocess.run(
        [*ATEAMS, "run", "--resume", "--evaluator", "sleep:0.2", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert third.returncode == 0 and f"run {first['run']} stopped already (max_evals" in third.stderr
    assert "nothing to resume" in third.stderr and f"in {out / 'result.json'}" in third.stdout
    assert (out / "result.json").read_bytes() == before
    assert stamped() == stamps, "a process of a team ran"
    # One of an earlier session (interrupted, then stopped in a session killed before it wrote
    # its own), or one damaged: rebuilt from the store, not shown as it is.
    for stale in (json.dumps({**first, "run": result["run"]}), "{not json"):
        (out / "result.json").write_text(stale)
        fourth = subprocess.run(
            [*ATEAMS, "run", "--resume", "--out", str(out)], capture_output=True, text=True, timeout=60
        )
        assert fourth.returncode == 0 and f"wrote {out / 'result.json'}" in fourth.stdout, fourth.stderr
        rebuilt = json.loads((out / "result.json").read_text())
        assert rebuilt["stop_reason"] == result["stop_reason"] and rebuilt["evaluations"] == len(keys)
        assert f": {result['stop_reason']}" in fourth.stdout


def test_each_agent_killed_the_search_goes_on_and_a_restart_rejoins(tmp_path: Path) -> None:
    """kill -9 every agent kind in turn during a real run; start each again; it is seen online,
    asks for evaluations, and the run finishes with nothing recorded twice."""
    import sqlite3

    from population_store.bus import BusOptions, Keys, open_session

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run = "fault-agents"
    out = tmp_path / "out"
    team = start_sleep_run(endpoint, run, out, 700, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    keys = Keys(run)
    restarted: list[subprocess.Popen] = []
    try:
        with open_session(BusOptions(connect=(endpoint,)), deadline_s=30) as s:

            def evaluations() -> int:
                return (
                    sqlite3.connect(out / "store.sqlite")
                    .execute("SELECT count(*) FROM archive")
                    .fetchone()[0]
                )

            wait_for(lambda: evaluations() >= 20, 60, "a first population")  # then the GA can go on alone
            for kind in AGENT_KINDS:
                (ident,) = wait_for(lambda k=kind: online(s, keys, k), 30, f"{kind} online")
                pid = int(ident.split("-")[1])
                subprocess.run(["kill", "-9", str(pid)], check=True)
                wait_for(lambda k=kind: online(s, keys, k) == [], 10, f"{kind} gone")
                n = evaluations()
                wait_for(lambda n=n: evaluations() > n + 5, 30, f"the search to go on without {kind}")
                restarted.append(
                    subprocess.Popen(
                        [*ATEAMS, "agent", kind, "--connect", endpoint, "--run", run],
                        stdout=subprocess.DEVNULL,
                        stderr=subprocess.DEVNULL,
                    )
                )
                wait_for(lambda k=kind: len(online(s, keys, k)) == 1, 30, f"{kind} back online")
        team.wait(180)
        for p in restarted:
            p.wait(30)
    finally:
        for p in [team, *restarted]:
            if p.poll() is None:
                p.kill()
    assert team.returncode == 0
    result = json.loads((out / "result.json").read_text())
    assert result["stop_reason"].startswith("max_evals")
    kinds = [a["kind"] for a in result["agents"].values()]
    assert sorted(kinds) == sorted(list(AGENT_KINDS) * 2)
    asked = [a for a in result["agents"].values() if a["kind"] in ("ga", "nm", "compass", "sweep")]
    assert all(a["evaluations_asked"] > 0 for a in asked)
    db = sqlite3.connect(out / "store.sqlite")
    keys_ = [k for (k,) in db.execute("SELECT key FROM archive")]
    assert len(keys_) == len(set(keys_)) == result["evaluations"]


def test_garbage_on_every_key_agents_and_workers_listen_on(cluster: Cluster) -> None:
    """Garbage, other versions and other runs' messages on population, control, queued,
    evaluated/*: every process logs and drops them, and the work is done."""
    import msgpack

    keys = cluster.submit(6)
    cluster.start_worker("a", "sleep:0.2")
    agent = cluster.start("ga", "agent", "ga", *cluster.bus)
    k = cluster.keys
    wait_for(lambda: "joined run" in (cluster.root / "ga.log").read_text(), 30, "the GA agent to join")
    wait_for(lambda: cluster.leased_by(cluster.procs["a"].pid) or cluster.done_keys(keys), 30, "the worker")
    junk = [
        b"\xc1\xc1",
        msgpack.packb({"v": 7, "run": cluster.run}),
        msgpack.packb({"v": VERSION, "run": "other"}),
        msgpack.packb({"v": VERSION, "run": cluster.run, "action": "explode", "reason": 1}),
    ]
    for _ in range(25):
        for key in (k.population, k.control, k.queued, k.evaluated("*"), k.stats):
            for payload in junk:
                cluster.session.put(key, payload)
    cluster.wait_all_done(keys, 60)
    assert (
        cluster.procs["a"].poll() is None and agent.poll() is None and cluster.procs["store"].poll() is None
    )
    cluster.kill("ga", signal.SIGTERM)  # quiesce the GA's own proposals before the final check
    extra = [x for (x,) in cluster.db_rows("SELECT key FROM jobs") if x not in keys]
    cluster.wait_all_done([*keys, *extra], 60)
    cluster.check_consistent([*keys, *extra])
    assert "dropped" in (cluster.root / "ga.log").read_text()


def test_an_evaluation_that_raises_is_recorded_infeasible_and_the_worker_lives(cluster: Cluster) -> None:
    """A solver crash must not kill workers one job after another: the plan is recorded once,
    infeasible with the reason, and the worker goes on."""
    keys = cluster.submit(3)
    cluster.start_worker("a", "raise")
    cluster.wait_all_done(keys, 60)
    cluster.check_consistent(keys)
    rows = cluster.db_rows("SELECT evaluation FROM archive")
    assert all(json.loads(e)["reasons"][0].startswith("evaluation failed: RuntimeError") for (e,) in rows)
    assert all(json.loads(m)["dropped"] == 10**6 for (m,) in cluster.db_rows("SELECT member FROM archive"))
    assert cluster.procs["a"].poll() is None


def test_a_process_whose_unwinding_hangs_after_sigterm_is_ended_by_its_alarm() -> None:
    """``exit_on_sigterm`` bounds the unwinding a SIGTERM starts: a process stuck in it (here a
    ``finally`` that never returns, as a zenoh close could) ends by SIGALRM after its grace. A
    dead parent's SIGTERM (PR_SET_PDEATHSIG) has no SIGKILL behind it."""
    code = (
        "import threading, time\n"
        "from agents.process import exit_on_sigterm\n"
        "exit_on_sigterm(grace_s=1)\n"
        "try:\n"  # 'ready' inside the try: a SIGTERM just after it must start the unwinding
        "    print('ready', flush=True)\n"
        "    threading.Event().wait()\n"
        "finally:\n"
        "    while True:\n"
        "        time.sleep(0.05)\n"
    )
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout is not None and p.stdout.readline().strip() == "ready"
        p.send_signal(signal.SIGTERM)
        assert p.wait(20) == -signal.SIGALRM
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()


@pytest.mark.parametrize("cluster", [2.0], indirect=True)
def test_forged_results_and_names_are_refused_and_the_run_survives(cluster: Cluster) -> None:
    """A result whose ranked fields are wrong (a string for a bool, a NaN objective) and requests
    whose names are not key chunks are refused with the reason; nothing is recorded, the store
    and a real worker go on, the job's lease runs out and the worker's result is taken, and the
    database still opens (a stored NaN used to make it fail to load)."""
    import math

    import msgpack

    from population_store.bus import request
    from population_store.protocol import LeaseReply, LeaseRequest, ProtocolError
    from population_store.sqlite_store import SqliteStore

    def refusal(key: str, raw: dict) -> str:
        """The store's error reply to a raw message (the first reply: the query's end comes later)."""
        reply = next(iter(cluster.session.get(key, payload=msgpack.packb(raw), timeout=10)))
        assert reply.err is not None, "the store took a forged message"
        return reply.err.payload.to_bytes().decode()

    (key,) = cluster.submit(1)
    lease = request(
        cluster.session, cluster.keys.jobs, LeaseRequest(run=cluster.run, worker="forger"), LeaseReply
    )
    assert lease.job is not None and lease.job.key == key
    good = {"key": key, "params": lease.job.params, "feasible": True, "objective_min": 1.0}
    good |= {"total_time_min": 50.0, "dropped": []}
    forged = [
        ({**good, "feasible": "false"}, "feasible: Input should be a valid boolean"),
        ({**good, "objective_min": math.nan}, "objective_min: Input should be a finite number"),
        ({k: v for k, v in good.items() if k != "total_time_min"}, "total_time_min: Field required"),
        # Past the summary's fields: what the store could not write as JSON once it had taken it.
        ({**good, "route": b"\x00"}, "not JSON data: Object of type bytes is not JSON serializable"),
        # (an extension type arrives as a (code, bytes) pair: its bytes are what JSON refuses)
        ({**good, "dropped": [msgpack.ExtType(5, b"x")]}, "not JSON data: Object of type bytes"),
    ]
    for evaluation, reason in forged:
        raw = {"v": VERSION, "run": cluster.run, "worker": "forger", "job_id": lease.job.job_id, "key": key}
        assert reason in refusal(cluster.keys.complete, {**raw, "evaluation": evaluation})
    for name in ("", "bad#agent", "a/b", "**"):
        raw = {
            "v": VERSION,
            "run": cluster.run,
            "agent": name,
            "kind": "ga",
            "candidates": [lease.job.params],
        }
        (reply,) = list(cluster.session.get(cluster.keys.submit, payload=msgpack.packb(raw), timeout=10))
        assert (
            reply.err is not None
            and "agent: String should match pattern" in reply.err.payload.to_bytes().decode()
        )
    assert cluster.done_keys([key]) == set()
    worker = cluster.start_worker("a", "sleep:0.2")  # leases the job once the forger's lease runs out
    cluster.wait_all_done([key], 60)
    cluster.check_consistent([key])
    with pytest.raises(ProtocolError, match="worker: String should match pattern"):
        bad = LeaseRequest.model_construct(run=cluster.run, worker="x*")
        request(cluster.session, cluster.keys.jobs, bad, LeaseReply)
    assert worker.poll() is None and cluster.procs["store"].poll() is None
    cluster.kill("a", signal.SIGTERM)
    cluster.kill("store", signal.SIGTERM)
    reopened = SqliteStore.create_or_open(cluster.db, None)
    try:
        member = reopened.archive[key]
        assert member.feasible and math.isfinite(member.objective_min)
    finally:
        reopened.close()


def test_a_result_finished_after_the_store_left_does_not_keep_its_worker(cluster: Cluster) -> None:
    """The run stops while a worker is evaluating; the store leaves after its linger (3 s) and
    the worker's result finds nobody. The worker exits with 0 at once instead of offering the
    result for ten minutes and exiting with an error (which ``ateams launch`` restarted)."""
    from population_store.bus import request
    from population_store.protocol import StopReply, StopRequest

    cluster.submit(1)
    a = cluster.start_worker("a", "sleep:8")
    wait_for(lambda: cluster.leased_by(a.pid), 30, "worker a to lease the job")
    stop = StopRequest(run=cluster.run, agent="tester", reason="the test ends the run")
    assert request(cluster.session, cluster.keys.stop, stop, StopReply).stopped
    assert cluster.procs["store"].wait(30) == 0
    assert a.wait(30) == 0
    assert "was not delivered" in (cluster.root / "a.log").read_text()


def test_a_result_the_store_refuses_is_replaced_by_a_failed_one_not_offered_for_ever(
    cluster: Cluster,
) -> None:
    """A stand-in store on the real router refuses every result that has not failed (as the
    real one refuses a result over its size limit, each time it comes): the worker's delivery
    offers, once, a failed result carrying the store's reason, which is taken; the job does
    not go round the queue again."""
    import threading

    from agents.worker import deliver
    from population_store.bus import BusOptions, Keys, open_session
    from population_store.protocol import CompleteReply, CompleteRequest, decode, encode

    keys, seen = Keys("refuser"), []

    def answer(query) -> None:
        req = decode(query.payload.to_bytes(), CompleteRequest, run="refuser")
        seen.append(req.evaluation)
        if req.evaluation.get("failed"):
            query.reply(query.key_expr, encode(CompleteReply(run="refuser", accepted=True)))
        else:
            query.reply_err(b"message of 2000000 bytes exceeds 1048576")

    params = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 1.0]
    good = {"key": "k", "params": params, "feasible": True, "objective_min": 2.0}
    good |= {"total_time_min": 90.0, "dropped": []}
    req = CompleteRequest(run="refuser", worker="w1", job_id=7, key="k", evaluation=good)
    with open_session(BusOptions(connect=(cluster.endpoint,)), deadline_s=30) as other:
        _q = other.declare_queryable(keys.complete, answer)
        ack = deliver(cluster.session, keys, req, params, threading.Event())  # retries until heard
    assert ack.accepted and len(seen) == 2 and seen[0]["feasible"] is True
    assert seen[1]["failed"] is True and seen[1]["params"] == params
    assert (
        "the store refused the result" in seen[1]["reasons"][0] and "exceeds 1048576" in seen[1]["reasons"][0]
    )
    # An internal error of the store (its database, say) may pass: the result is not turned into
    # a failed one for good; the job is left to its lease, to be evaluated again.
    internal: list[bytes] = []

    def fail_inside(query) -> None:
        internal.append(query.payload.to_bytes())
        query.reply_err(b"internal error: OperationalError: disk I/O error")

    with open_session(BusOptions(connect=(cluster.endpoint,)), deadline_s=30) as other:
        _q = other.declare_queryable(keys.complete, fail_inside)
        ack = deliver(cluster.session, keys, req, params, threading.Event())
    assert not ack.accepted and len(internal) == 1


def test_a_second_store_of_a_run_on_the_bus_refuses_to_serve(tmp_path: Path) -> None:
    """Two stores of one run (a second hub launched by mistake) both served it: the workers'
    results crossed ("ignored a result ... job 64 is of ...") and the watch saw one store. The
    second now sees the first online, refuses with exit 2 (bad input: a launcher leaves it),
    and the first serves on."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    procs: list[subprocess.Popen] = []

    def start(*args: str, log: str) -> subprocess.Popen:
        p = subprocess.Popen([*ATEAMS, *args], stdout=(tmp_path / log).open("wb"), stderr=subprocess.STDOUT)
        procs.append(p)
        return p

    try:
        start("router", "--listen", endpoint, log="router.log")
        store = ["store", "--run", "twice", "--connect", endpoint]
        first = start(*store[:1], "--db", str(tmp_path / "a.sqlite"), *store[1:], log="first.log")
        wait_for(lambda: "store serving run twice" in (tmp_path / "first.log").read_text(), 60, "the store")
        second = start(*store[:1], "--db", str(tmp_path / "b.sqlite"), *store[1:], log="second.log")
        assert second.wait(60) == 2
        assert not (tmp_path / "b.sqlite").exists()  # the database it created is not left behind
        assert (
            "another store serves run twice on this bus already: refusing"
            in (tmp_path / "second.log").read_text()
        )
        watched = subprocess.run(
            [*ATEAMS, "watch", "--connect", endpoint, "--run", "twice", "--once"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert watched.returncode == 0 and first.poll() is None, watched.stderr
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(10)


def test_a_store_started_on_a_stopped_run_says_so_and_ends(tmp_path: Path) -> None:
    """A store given the database of a run that has stopped (a hub started again on it by
    mistake) says the run is over and what a new one needs, and ends without changing it."""
    db = tmp_path / "done.sqlite"
    store = SqliteStore(
        db, RunConfig(run="done", scenario=load_scenario("scenario1").model_dump(), max_evals=1)
    )
    store.stop("max_evals reached")
    store.close()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen(
        [*ATEAMS, "router", "--listen", endpoint], stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT
    )
    try:
        served = subprocess.run(
            [*ATEAMS, "store", "--db", str(db), "--run", "done", "--connect", endpoint],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert served.returncode == 0, served.stderr
        assert (
            "run done stopped already (max_evals reached): nothing to do; a new run needs another "
            "database or run id" in served.stderr
        )
        assert SqliteStore.read_stop_reason(db) == "max_evals reached"
    finally:
        router.terminate()
        router.wait(10)
