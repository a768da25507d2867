"""Overhead of the bus and the store, measured with real processes on loopback.

1. Bus plus store cost per evaluation: one worker with a trivial evaluator (``sleep:0``)
   drains a full queue; the median interval between completions is the cost of a
   lease, a result and their commits. Then the same over the last 1000 of 10,000 jobs: a
   long run's store costs no more per evaluation.
2. Store submissions per second: one client submits one new candidate per request,
   back to back (and two clients at once).
3. Real evaluator in its deterministic mode: the throughput of 2 workers against 1,
   on the same random plans, in alternating pairs (the median ratio); and beside it, the
   same plans in a plain process pool (no bus, no store, no router): what two processes of
   the solver get on this machine at all. The per-evaluation cost is the median of as many
   runs: this machine's speed varies from minute to minute.

    python -m bench.overhead            # writes bench/results/overhead.md
"""

from __future__ import annotations

import argparse
import itertools
import sqlite3
import statistics
import tempfile
import threading
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import zenoh

from agents.run import Team, free_port
from bench.machine import add_out_argument, report_header, write_report
from bench.plans import random_plans
from population_store.bus import BusOptions, Keys, open_session, request, request_retry
from population_store.protocol import ConfigRequest, RunConfig, Stats, SubmitReply, SubmitRequest, decode
from population_store.sqlite_store import SqliteStore
from scenarios import load_scenario


class Harness:
    """A router and a store on a free loopback port, for one measurement."""

    def __init__(self, name: str, root: Path) -> None:
        self.dir = root / name
        self.dir.mkdir(parents=True)
        self.run = f"bench-{name}"
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        sc = load_scenario("scenario1")
        cfg = RunConfig(run=self.run, scenario=sc.model_dump(mode="json"), rounds=10**6)
        SqliteStore(self.dir / "store.sqlite", cfg).close()
        self.team = Team(log_dir=self.dir)
        self.team.start("router", ["router", "--listen", self.endpoint])
        self.team.start("store", ["store", "--db", str(self.dir / "store.sqlite"), *self.bus])
        self.session = open_session(BusOptions(connect=(self.endpoint,)), deadline_s=30)
        self.keys = Keys(self.run)
        request_retry(self.session, self.keys.config, ConfigRequest(run=self.run), RunConfig)  # store is up
        self.stats: Stats | None = None
        self.session.declare_subscriber(self.keys.stats, self._on_stats)

    @property
    def bus(self) -> list[str]:
        return ["--connect", self.endpoint, "--run", self.run]

    def _on_stats(self, sample: zenoh.Sample) -> None:
        self.stats = decode(sample.payload.to_bytes(), Stats)

    def submit(self, candidates: list[list[float]], agent: str = "bench") -> SubmitReply:
        req = SubmitRequest(run=self.run, agent=agent, kind="bench", candidates=candidates)
        return request(self.session, self.keys.submit, req, SubmitReply, timeout_s=30)

    def queue(self, plans: list[list[float]]) -> int:
        """Submit ``plans`` 100 a request: the distinct jobs they make (two random plans may
        round to one key), the count to wait for."""
        keys: set[str] = set()
        for i in range(0, len(plans), 100):
            keys.update(item.key for item in self.submit(plans[i : i + 100]).items if item.key)
        return len(keys)

    def wait_evaluations(self, n: int, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        while not (self.stats and self.stats.evaluations >= n):
            if time.monotonic() > end:
                raise TimeoutError(f"{n} evaluations not reached in {timeout_s} s")
            time.sleep(0.05)

    def db_rows(self, sql: str) -> list[tuple]:
        db = sqlite3.connect(self.dir / "store.sqlite")
        try:
            return db.execute(sql).fetchall()
        finally:
            db.close()

    def completion_keys(self) -> list[str]:
        store = SqliteStore.create_or_open(self.dir / "store.sqlite", None)
        try:
            return list(store.archive)
        finally:
            store.close()

    def completion_times(self) -> list[float]:
        store = SqliteStore.create_or_open(self.dir / "store.sqlite", None)
        try:
            return sorted(m.created_s for m in store.archive.values())
        finally:
            store.close()

    def close(self) -> None:
        self.session.close()
        self.team.stop()


def per_evaluation_cost(root: Path, n: int, name: str = "trivial") -> dict:
    h = Harness(name, root)
    try:
        n = h.queue(random_plans(load_scenario("scenario1"), n, seed=11))
        h.team.start("worker", ["worker", "--evaluator", "sleep:0", *h.bus])
        h.wait_evaluations(n, 600)
        t = h.completion_times()
    finally:
        h.close()
    gaps = [b - a for a, b in itertools.pairwise(t)][10:]  # skip the worker's first jobs
    last = gaps[-1000:]  # of a long run: the cost once the run has many jobs behind it
    return {
        "n": n,
        "median_ms": 1000 * statistics.median(gaps),
        "mean_ms": 1000 * statistics.mean(gaps),
        "p90_ms": 1000 * sorted(gaps)[int(0.9 * len(gaps))],
        "last_median_ms": 1000 * statistics.median(last),
    }


def submissions_per_second(root: Path, seconds: float, clients: int) -> dict:
    h = Harness(f"submit{clients}", root)
    plans = random_plans(load_scenario("scenario1"), 200_000, seed=12)
    counts = [0] * clients
    lat: list[float] = []

    def client(i: int) -> None:
        end = time.monotonic() + seconds
        k = i
        while time.monotonic() < end:
            t0 = time.perf_counter()
            h.submit([plans[k]], agent=f"bench{i}")
            lat.append(time.perf_counter() - t0)
            counts[i] += 1
            k += clients

    try:
        h.submit([plans[-1]])  # warm up
        threads = [threading.Thread(target=client, args=(i,)) for i in range(clients)]
        t0 = time.monotonic()
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        elapsed = time.monotonic() - t0
    finally:
        h.close()
    return {"clients": clients, "per_s": sum(counts) / elapsed, "median_ms": 1000 * statistics.median(lat)}


def _middle_rate(times: list[float]) -> float:
    """Completions per second over the middle 80% of sorted completion times."""
    a, b = int(0.1 * len(times)), int(0.9 * len(times))
    return (b - a) / (times[b] - times[a])


def _pairs(rate: Callable[[int], float], pairs: int) -> dict:
    """``rate(1)`` then ``rate(2)``, ``pairs`` times over: the median of each and of their
    ratios, and every ratio. Why pairs: this machine's speed varies from minute to minute (one
    worker's rate 10.5-16 a second in three runs within ten minutes), and a single pair's ratio
    with it (1.56-2.28)."""
    one, two = [], []
    for _ in range(pairs):
        one.append(rate(1))
        two.append(rate(2))
    ratios = [b / a for a, b in zip(one, two, strict=True)]
    return {
        "one": statistics.median(one),
        "two": statistics.median(two),
        "ratio": statistics.median(ratios),
        "ratios": ratios,
    }


def worker_scaling(root: Path, n: int, pairs: int = 3) -> dict:
    """Throughput over the middle 80% of completions, so start-up and the tail do not count."""
    plans = random_plans(load_scenario("scenario1"), n, seed=13)
    runs = itertools.count()

    def rate(workers: int) -> float:
        h = Harness(f"real{next(runs)}", root)
        try:
            n_jobs = h.queue(plans)
            for i in range(workers):
                h.team.start(f"worker{i}", ["worker", *h.bus])
            h.wait_evaluations(n_jobs, 900)
            return _middle_rate(h.completion_times())
        finally:
            h.close()

    return {"n": n, **_pairs(rate, pairs)}


def _timed_evaluation(params: list[float]) -> float:
    from inner_solver import evaluate

    evaluate(load_scenario("scenario1"), params)
    return time.monotonic()


def pool_scaling(n: int, pairs: int = 3) -> dict:
    """The worker scaling's plans in a process pool of 1 and of 2, the middle 80% of
    completions: the machine's own ceiling for the ratio of 2 workers to 1."""
    plans = random_plans(load_scenario("scenario1"), n, seed=13)

    def rate(procs: int) -> float:
        with ProcessPoolExecutor(procs) as pool:
            list(pool.map(_timed_evaluation, plans[:procs]))  # the processes started and warm
            return _middle_rate(sorted(pool.map(_timed_evaluation, plans)))

    return {"n": n, **_pairs(rate, pairs)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trivial", type=int, default=1000, help="jobs for the per-evaluation cost")
    ap.add_argument(
        "--trivial-long", type=int, default=10_000, help="jobs for the same cost deep into a long run"
    )
    ap.add_argument("--submit-s", type=float, default=5.0)
    ap.add_argument("--real", type=int, default=200, help="plans for the worker scaling")
    ap.add_argument(
        "--pairs", type=int, default=3, help="runs of the per-evaluation cost, and of 1 and of 2 workers"
    )
    add_out_argument(ap, "overhead.md")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        costs = [per_evaluation_cost(root, args.trivial, name=f"trivial{i}") for i in range(args.pairs)]
        cost = sorted(costs, key=lambda c: c["median_ms"])[len(costs) // 2]  # the median run
        print(f"per evaluation: median {cost['median_ms']:.2f} ms", flush=True)
        long = per_evaluation_cost(root, args.trivial_long, name="trivial-long")
        print(f"per evaluation, last 1000 of {long['n']}: median {long['last_median_ms']:.2f} ms", flush=True)
        subs = [submissions_per_second(root, args.submit_s, c) for c in (1, 2)]
        for s in subs:
            print(f"submissions: {s['per_s']:.0f}/s with {s['clients']} client(s)", flush=True)
        scale = worker_scaling(root, args.real, args.pairs)
        print(f"real evaluator: 1 worker {scale['one']:.2f}/s, 2 workers {scale['two']:.2f}/s", flush=True)
        pool = pool_scaling(args.real, args.pairs)
        print(f"process pool: 1 process {pool['one']:.2f}/s, 2 processes {pool['two']:.2f}/s", flush=True)
    each_cost = ", ".join(f"{c['median_ms']:.2f}" for c in costs)
    lines = [
        *report_header("Bus and store overhead", "bench.overhead", argv),
        "- every process real, on loopback: a Python zenoh router, the SQLite store (WAL, a commit "
        "per command), workers",
        "",
        "| measure | figure | bar |",
        "|---|---|---|",
        f"| bus + store cost per evaluation (trivial evaluator, {cost['n']} jobs, 1 worker): median "
        f"interval between completions, the median of {len(costs)} runs "
        f"({each_cost}) | {cost['median_ms']:.2f} ms (mean "
        f"{cost['mean_ms']:.2f}, p90 {cost['p90_ms']:.2f}) | <= 2 ms |",
        f"| the same, over the last 1000 completions of {long['n']} jobs (a long run's store: the "
        f"cost should not grow with the jobs behind it) | {long['last_median_ms']:.2f} ms, "
        f"{long['last_median_ms'] / cost['median_ms']:.2f}x the line above | - |",
    ]
    for s in subs:
        lines.append(
            f"| store submissions per second, {s['clients']} client(s), one new candidate per request "
            f"| {s['per_s']:.0f}/s (median round trip {s['median_ms']:.2f} ms) | >= 500/s |"
        )
    each = ", ".join(f"{r:.2f}" for r in scale["ratios"])
    lines.append(
        f"| real evaluator (deterministic mode), {scale['n']} scenario-1 plans: 2 workers against 1, "
        f"the median of {args.pairs} pairs run in turn ({each}) "
        f"| {scale['ratio']:.2f}x ({scale['two']:.2f}/s against {scale['one']:.2f}/s) | >= 1.8x |"
    )
    each = ", ".join(f"{r:.2f}" for r in pool["ratios"])
    lines.append(
        f"| the same {pool['n']} plans in a plain process pool (no bus, store or router): 2 processes "
        f"against 1, this machine's ceiling for the line above ({each}) "
        f"| {pool['ratio']:.2f}x ({pool['two']:.2f}/s against {pool['one']:.2f}/s) | - |"
    )
    write_report(args.out, lines)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
