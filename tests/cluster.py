"""A team of real processes on loopback for fault tests: router, store, workers, agents, and
a synthetic submitter (the test itself), with ways to kill, stop and restart any of them."""

from __future__ import annotations

import signal
import sqlite3
import subprocess
import time
from pathlib import Path

from agents.run import run_config
from bench.plans import random_plans
from population_store.bus import BusOptions, Keys, open_session, request_retry
from population_store.protocol import ResultsReply, ResultsRequest, SubmitReply, SubmitRequest
from population_store.sqlite_store import SqliteStore
from scenarios import load_scenario
from tests.helpers import ATEAMS, free_port, wait_for


class Cluster:
    def __init__(
        self, root: Path, run: str, lease_s: float = 30.0, solver: dict | None = None, **config
    ) -> None:
        """``solver``: settings of scenario 1's solver changed (a budget, say)."""
        self.root, self.run, self.keys = root, run, Keys(run)
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.db = root / "store.sqlite"
        cfg = run_config(run, "scenario1", solver, lease_s=lease_s, rounds=10**6, **config)
        SqliteStore(self.db, cfg).close()
        self.procs: dict[str, subprocess.Popen] = {}
        self.start("router", "router", "--listen", self.endpoint)
        self.start_store()
        self.session = open_session(BusOptions(connect=(self.endpoint,)), deadline_s=30)

    @property
    def bus(self) -> list[str]:
        return ["--connect", self.endpoint, "--run", self.run]

    def start(self, name: str, *args: str) -> subprocess.Popen:
        log = open(self.root / f"{name}.log", "ab")  # noqa: SIM115
        p = subprocess.Popen([*ATEAMS, *args], stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        self.procs[name] = p
        return p

    def start_store(self) -> subprocess.Popen:
        return self.start("store", "store", "--db", str(self.db), *self.bus)

    def start_worker(self, name: str, evaluator: str = "sleep:0.5") -> subprocess.Popen:
        return self.start(name, "worker", "--evaluator", evaluator, *self.bus)

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        p = self.procs[name]
        p.send_signal(sig)
        if sig in (signal.SIGKILL, signal.SIGTERM):
            p.wait(30)

    def submit(self, n: int, seed: int = 0) -> list[str]:
        plans = random_plans(load_scenario("scenario1"), n, seed)
        req = SubmitRequest(run=self.run, agent="tester", kind="test", candidates=plans)
        reply = request_retry(self.session, self.keys.submit, req, SubmitReply, 60)
        return [it.key for it in reply.items]

    def done_keys(self, keys: list[str]) -> set[str]:
        got = request_retry(
            self.session, self.keys.results, ResultsRequest(run=self.run, keys=keys), ResultsReply, 60
        )
        return {m.key for m in got.members}

    def wait_all_done(self, keys: list[str], timeout_s: float) -> None:
        wait_for(lambda: self.done_keys(keys) == set(keys), timeout_s, f"all {len(set(keys))} jobs done", 0.2)

    def db_rows(self, sql: str) -> list[tuple]:
        db = sqlite3.connect(self.db)
        try:
            return db.execute(sql).fetchall()
        finally:
            db.close()

    def leased_by(self, worker_pid: int) -> list[tuple]:
        return self.db_rows(
            f"SELECT job_id, key FROM jobs WHERE status = 'leased' AND worker LIKE 'w{worker_pid}-%'"
        )

    def check_consistent(self, keys: list[str]) -> None:
        """Nothing lost and nothing recorded twice: one archive row and one done job per key."""
        assert self.db_rows("PRAGMA integrity_check") == [("ok",)]
        db = sqlite3.connect(self.db, isolation_level=None)
        try:  # one read transaction: a consistent snapshot while the team may still be working
            db.execute("BEGIN")
            archived = [k for (k,) in db.execute("SELECT key FROM archive")]
            done = [k for (k,) in db.execute("SELECT key FROM jobs WHERE status = 'done'")]
            db.execute("COMMIT")
        finally:
            db.close()
        assert len(archived) == len(set(archived)), "a result recorded twice"
        assert sorted(archived) == sorted(done) == sorted(set(keys)), "a job or result lost"

    def close(self) -> None:
        self.session.close()
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGCONT)
                p.send_signal(signal.SIGTERM)
        end = time.monotonic() + 10
        for p in self.procs.values():
            try:
                p.wait(max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
