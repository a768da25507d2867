"""Search quality, without timing: the A-Team against the GA baseline in lockstep runs.

Lockstep runs (agents.lockstep) repeat themselves, so two versions of an agent can be compared
on the same seeds without the noise of the asynchronous order of work. The seeds default to
100-104, disjoint from bench.compare's 0-4, so that a change is judged here on seeds the
comparison does not report (a change checked on the comparison's own seeds is tuned to them).

    python -m bench.search_quality                       # 3 scenarios x 5 seeds, about 15 min
    python -m bench.search_quality --scenarios scenario3 --seeds 100 101 --max-evals 400

For each scenario it prints, per method, the final best over seeds and the seeds that reach
within max(1%, 1 min) of the best either method found here (and the evaluations it took).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from agents.lockstep import run_lockstep
from agents.run import AGENT_KINDS, build_result, run_config
from bench.compare import _median, final, reach, tolerance
from bench.machine import add_out_argument, report_header, write_report

METHODS = {"ateams": AGENT_KINDS, "baseline": ("baseline",)}  # the agent kinds of each method


def run_key(scenario: str, method: str, seed: int) -> str:
    """A run's key in the results."""
    return f"{scenario}/{method}/{seed}"


def one(job: tuple[str, str, int, int, int, int, tuple[str, ...]]) -> tuple[str, dict]:
    scenario, method, seed, max_evals, inner_budget, rounds, kinds = job
    cfg = run_config(
        f"{method}-{seed}",
        scenario,
        {"mode": "deterministic", "budget": inner_budget},
        seed=seed,
        max_evals=max_evals,
        rounds=rounds,
    )
    with tempfile.TemporaryDirectory() as tmp:
        db = run_lockstep(cfg, Path(tmp), kinds)
        r = build_result(db, 0.0)
    best = final(r)
    return run_key(scenario, method, seed), {
        "evaluations": r["evaluations"],
        "best": best,
        "plan": r["best"]["key"] if r["best"] else None,
        "stop_reason": r["stop_reason"],
        "history": r["history"],
    }


def table(results: dict, scenarios: list[str], seeds: list[int], methods: list[str]) -> list[str]:
    lines = [
        "| scenario | target | method | evaluations (mean) | best over seeds | final (median) "
        "| reached (seeds) | evaluations to reach (median) "
        "| evaluations to the GA's final / the GA's (median) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for sc in scenarios:
        runs = {k: v for k, v in results.items() if k.startswith(sc + "/")}
        found = min(v["best"] for v in runs.values())
        target = found + tolerance(found)
        for method in methods:
            rs = [runs[run_key(sc, method, s)] for s in seeds]
            evals = [reach(r, target)[1] for r in rs]
            got = [e for e in evals if e is not None]
            to_ga = "-"
            if method != "baseline" and all(run_key(sc, "baseline", s) in runs for s in seeds):
                ratios = []
                for s, r in zip(seeds, rs, strict=True):
                    ga = runs[run_key(sc, "baseline", s)]
                    e = reach(r, ga["best"] + tolerance(ga["best"]))[1]
                    ratios.append(e / ga["evaluations"] if e is not None else float("inf"))
                to_ga = f"{_median(ratios):.2f} ({sum(x <= 0.5 for x in ratios)}/{len(ratios)} <= 0.5)"
            lines.append(
                f"| {sc} | {target:.2f} | {method} | {sum(r['evaluations'] for r in rs) / len(rs):.0f} "
                f"| {min(r['best'] for r in rs):.2f} | {_median([r['best'] for r in rs]):.2f} "
                f"| {len(got)}/{len(rs)} | {_median([e if e is not None else float('inf') for e in evals])} "
                f"| {to_ga} |"
            )
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenarios", nargs="+", default=["scenario1", "scenario2", "scenario3"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[100, 101, 102, 103, 104])
    ap.add_argument("--max-evals", type=int, default=800, help="each run's evaluation budget")
    ap.add_argument("--inner-budget", type=int, default=30, help="the inner solver's deterministic budget")
    ap.add_argument("--rounds", type=int, default=5, help="the A-Team's convergence rounds")
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    ap.add_argument("--processes", type=int, default=2)
    ap.add_argument(
        "--team",
        default=",".join(AGENT_KINDS),
        help=f"the A-Team's agent kinds, comma-separated (default {','.join(AGENT_KINDS)})",
    )
    ap.add_argument(
        "--baseline-from",
        type=Path,
        help="take the baseline's runs from an earlier results JSON (they are deterministic) "
        "instead of running them again",
    )
    add_out_argument(ap, "search_quality.md")
    args = ap.parse_args(argv)
    team = tuple(args.team.split(","))
    kinds = {**METHODS, "ateams": team}
    results: dict = {}
    if args.baseline_from:
        old = json.loads(args.baseline_from.read_text())
        wanted = [run_key(sc, "baseline", s) for sc in args.scenarios for s in args.seeds]
        results = {k: old[k] for k in wanted if k in old}
    jobs = [
        (sc, m, s, args.max_evals, args.inner_budget, args.rounds, kinds[m])
        for sc in args.scenarios
        for s in args.seeds
        for m in args.methods
        if run_key(sc, m, s) not in results
    ]
    with ProcessPoolExecutor(args.processes) as pool:
        for key, r in pool.map(one, jobs):
            results[key] = r
            print(f"{key}: best {r['best']:.2f} after {r['evaluations']} evaluations ({r['stop_reason']})")
    lines = report_header(
        "Search quality in lockstep: A-Teams against the GA baseline", "bench.search_quality", argv
    )
    lines += [
        f"- scenarios {args.scenarios}, seeds {args.seeds}, at most {args.max_evals} evaluations a run, "
        f"inner solver deterministic budget {args.inner_budget}, convergence rounds {args.rounds}, "
        f"A-Team {','.join(team)}; "
        "one evaluation at a time (no timing)",
        "",
        *table(results, args.scenarios, args.seeds, sorted({k.split("/")[1] for k in results})),
    ]
    write_report(args.out, lines)
    args.out.with_suffix(".json").write_text(json.dumps(results) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
