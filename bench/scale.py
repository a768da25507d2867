"""Load and scale of the bus and the store, with real processes on loopback.

1. Load: 8 synthetic agents (closed loops in this process: submit a new plan, wait for its
   result, repeat) and 4 workers with a trivial evaluator, for a bounded time: the sustained
   submissions per second, the submit-to-result latency percentiles, and a check that no
   acknowledged result and no job was lost.
2. Scale: N workers with the sleep evaluator (2 s a job, so two cores stand in for many
   machines) and a submitter that keeps them all busy, against one store: the parallel
   efficiency (completions per second over N / 2 s) for N = 8, 16, 32, 64.

    python -m bench.scale            # writes bench/results/scale.md
"""

from __future__ import annotations

import argparse
import itertools
import tempfile
import threading
import time
from pathlib import Path

from agents.process import BusContext, Stopped
from bench.machine import add_out_argument, report_header, write_report
from bench.overhead import Harness
from bench.plans import random_plans
from scenarios import load_scenario


def load_test(root: Path, agents: int, workers: int, seconds: float) -> dict:
    h = Harness("load", root)
    plans = iter(random_plans(load_scenario("scenario1"), 1_000_000, seed=21))
    lock = threading.Lock()
    latencies: list[float] = []
    submitted: list[str] = []
    stop = threading.Event()
    try:
        for i in range(workers):
            h.team.start(f"worker{i}", ["worker", "--evaluator", "sleep:0", *h.bus])
        contexts = [BusContext(h.session, h.run, "synthetic", f"syn{i}", seed=i) for i in range(agents)]

        def agent(ctx: BusContext) -> None:
            while not stop.is_set():
                with lock:
                    plan = next(plans)
                t0 = time.perf_counter()
                try:
                    (m,) = ctx.evaluate([plan])
                except Stopped:
                    return
                with lock:
                    latencies.append(time.perf_counter() - t0)
                    if m is not None:
                        submitted.append(m.key)

        threads = [threading.Thread(target=agent, args=(c,), daemon=True) for c in contexts]
        t0 = time.monotonic()
        for t in threads:
            t.start()
        time.sleep(seconds)  # the measured window itself, not a synchronisation
        stop.set()
        for t in threads:
            t.join(30)
        elapsed = time.monotonic() - t0
        archived = set(h.completion_keys())
        twice = h.db_rows("SELECT key FROM jobs WHERE status = 'done' GROUP BY key HAVING count(*) > 1")
    finally:
        h.close()
    lat = sorted(latencies)
    lost = [k for k in submitted if k not in archived]
    return {
        "agents": agents,
        "workers": workers,
        "seconds": elapsed,
        "results": len(submitted),
        "per_s": len(submitted) / elapsed,
        "p50_ms": 1000 * lat[len(lat) // 2],
        "p90_ms": 1000 * lat[int(0.9 * len(lat))],
        "p99_ms": 1000 * lat[int(0.99 * len(lat))],
        "lost": len(lost),
        "duplicates": len(twice),
        "same_plan": len(submitted) - len(set(submitted)),
    }


def scale_test(root: Path, workers: int, sleep_s: float, window_s: float) -> dict:
    h = Harness(f"scale{workers}", root)
    plans = iter(random_plans(load_scenario("scenario1"), 200_000, seed=22 + workers))
    try:
        h.submit(list(itertools.islice(plans, 3 * workers)))
        for i in range(workers):
            h.team.start(f"worker{i}", ["worker", "--evaluator", f"sleep:{sleep_s}", *h.bus])
        end = time.monotonic() + 300
        while not (h.stats and h.stats.in_flight >= workers):  # every worker has a job
            if time.monotonic() > end:
                raise TimeoutError(f"only {h.stats.in_flight if h.stats else 0} of {workers} workers busy")
            if h.stats and h.stats.queued < 2 * workers:
                h.submit(list(itertools.islice(plans, 2 * workers)))
            time.sleep(0.2)
        n0, t0 = h.stats.evaluations, time.monotonic()
        while time.monotonic() - t0 < window_s:
            if h.stats.queued < 2 * workers:
                h.submit(list(itertools.islice(plans, 2 * workers)))
            time.sleep(0.2)
        n1, t1 = h.stats.evaluations, time.monotonic()
    finally:
        h.close()
    rate = (n1 - n0) / (t1 - t0)
    return {
        "workers": workers,
        "per_s": rate,
        "ideal": workers / sleep_s,
        "efficiency": rate / (workers / sleep_s),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--load-s", type=float, default=20.0)
    ap.add_argument("--sleep-s", type=float, default=2.0)
    ap.add_argument("--window-s", type=float, default=16.0)
    ap.add_argument("--workers", type=int, nargs="+", default=[8, 16, 32, 64])
    add_out_argument(ap, "scale.md")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        load = load_test(root, 8, 4, args.load_s)
        print(
            f"load: {load['per_s']:.0f} results/s, p50 {load['p50_ms']:.1f} ms, lost {load['lost']}",
            flush=True,
        )
        scale = []
        for n in args.workers:
            scale.append(scale_test(root, n, args.sleep_s, args.window_s))
            print(
                f"scale {n}: {scale[-1]['per_s']:.2f}/s, efficiency {scale[-1]['efficiency']:.3f}", flush=True
            )
    lines = [
        *report_header("Load and scale", "bench.scale", argv),
        "",
        f"## Load: {load['agents']} synthetic agents, {load['workers']} workers, trivial evaluator, "
        f"{load['seconds']:.0f} s",
        "",
        "| results | per second | submit-to-result p50 | p90 | p99 | acknowledged results lost "
        "| recorded twice | answered from the archive |",
        "|---|---|---|---|---|---|---|---|",
        f"| {load['results']} | {load['per_s']:.0f} | {load['p50_ms']:.1f} ms | {load['p90_ms']:.1f} ms "
        f"| {load['p99_ms']:.1f} ms | {load['lost']} | {load['duplicates']} | {load['same_plan']} |",
        "",
        "Answered from the archive: a random plan that canonicalises to one already evaluated "
        "(stops clamped to a section end, waits rounded) is answered at once, not evaluated again.",
        "",
        f"## Scale: sleep evaluator ({args.sleep_s:g} s a job), a submitter keeping every worker busy, "
        f"{args.window_s:g} s window",
        "",
        "| workers | completions per second | ideal | parallel efficiency |",
        "|---|---|---|---|",
        *(f"| {s['workers']} | {s['per_s']:.2f} | {s['ideal']:.1f} | {s['efficiency']:.3f} |" for s in scale),
        "",
        "Bar: 64 simulated workers keep a parallel efficiency of at least 0.9.",
    ]
    write_report(args.out, lines)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
