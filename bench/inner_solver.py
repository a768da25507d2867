"""Inner-solver benchmark: default settings against a long reference solve of the same plans.

For each scenario and N seeded random plans: the evaluation time at the default
settings (deterministic mode), and its quality against a reference solve of the
same plan (wall-time mode, 30 s): the same number of dropped targets, a UAV
end time within 2%, and an outer objective within the comparison's tolerance
(1% or 1 min). The reference solves run first, in parallel; the default solves
are then timed one at a time, alone on the machine.

Random plans are mostly far from good ones; ``--plans-from`` takes instead the
plans a comparison's runs ended on (the last best-so-far plans of every run in
its JSON), where an under-solved inner run matters: there a UAV landing late
shrinks the gap and the outer search is rewarded for it.

    python -m bench.inner_solver                       # 20 plans, 30 s reference
    python -m bench.inner_solver --plans 5 --reference-s 5   # a quick look
    python -m bench.inner_solver --plans-from bench/results/compare.json --last 6 \\
        --reference-s 3 --out bench/results/inner_solver_search_plans.md
"""

from __future__ import annotations

import argparse
import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from bench.compare import load_runs, tolerance
from bench.machine import add_out_argument, report_header
from bench.plans import random_plans
from inner_solver import evaluate
from inner_solver.plan import params_of_key
from scenarios import builtin_names, load_scenario
from scenarios.model import SolverSettings


def _reference(job: tuple[str, list[float], float]) -> tuple[int, float, float, float]:
    name, params, seconds = job
    ev = evaluate(load_scenario(name), params, SolverSettings(mode="wall_time", time_limit_s=seconds))
    return len(ev.dropped), ev.uav.travel_time_min, ev.solver.solve_time_s, ev.gap_min


def search_plans(path: Path, last: int) -> dict[str, list[list[float]]]:
    """The distinct plans named by the last ``last`` entries of every run's history, by scenario."""
    keys: dict[str, list[str]] = {}
    for (name, _method, _seed), run in load_runs(path).items():
        for entry in run["history"][-last:]:
            if entry["key"] not in keys.setdefault(name, []):
                keys[name].append(entry["key"])
    return {name: [params_of_key(load_scenario(name), k) for k in ks] for name, ks in keys.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plans", type=int, default=20)
    ap.add_argument("--reference-s", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=2, help="parallel reference solves")
    ap.add_argument(
        "--plans-from", type=Path, help="a comparison's JSON: its runs' last plans instead of random ones"
    )
    ap.add_argument("--last", type=int, default=6, help="with --plans-from: the last N plans of each run")
    add_out_argument(ap, "inner_solver.md")
    args = ap.parse_args(argv)

    if args.plans_from is not None:
        by_name = search_plans(args.plans_from, args.last)
    else:
        by_name = {
            name: random_plans(load_scenario(name), args.plans, args.seed * 100 + i)
            for i, name in enumerate(builtin_names())
        }
    cases = [(name, k, params) for name, plans in by_name.items() for k, params in enumerate(plans)]
    n_ref = len(cases)
    print(f"reference solves: {n_ref} x {args.reference_s:g} s on {args.jobs} processes", flush=True)
    with ProcessPoolExecutor(args.jobs) as pool:
        refs = []
        for i, r in enumerate(pool.map(_reference, [(c[0], c[2], args.reference_s) for c in cases])):
            refs.append(r)
            print(f"  {i + 1}/{n_ref}", end="\r", flush=True)
    print()
    rows = []
    for (name, k, params), (ref_drop, ref_t, ref_s, ref_gap) in zip(cases, refs, strict=True):
        scenario = load_scenario(name)
        t0 = time.perf_counter()
        ev = evaluate(scenario, params)
        elapsed = time.perf_counter() - t0
        again = evaluate(scenario, params)
        same = again.model_dump(exclude={"solver"}) == ev.model_dump(exclude={"solver"})
        rel = abs(ev.uav.travel_time_min - ref_t) / max(ref_t, 1e-9)
        rows.append(
            dict(
                scenario=name,
                plan=k,
                key=ev.key,
                feasible=ev.feasible,
                time_s=elapsed,
                dropped=len(ev.dropped),
                ref_dropped=ref_drop,
                t_uav=ev.uav.travel_time_min,
                ref_t_uav=ref_t,
                ref_s=ref_s,
                rel=rel,
                gap=ev.gap_min,
                ref_gap=ref_gap,
                gap_close=abs(ev.gap_min - ref_gap) <= tolerance(ref_gap),
                warm_dropped=ev.solver.warm_start_dropped,
                repeat=same,
            )
        )
        print(
            f"{name} #{k:2d} {elapsed:5.2f}s dropped {len(ev.dropped):2d} (ref {ref_drop:2d}) "
            f"T_UAV {ev.uav.travel_time_min:7.2f} (ref {ref_t:7.2f}) repeat={same}",
            flush=True,
        )
    report = render(rows, args, argv)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(report)
    print(report)
    return 0


def render(rows: list[dict], args: argparse.Namespace, argv: list[str] | None) -> str:
    lines = [
        *report_header(
            "Inner solver: default settings against a reference solve", "bench.inner_solver", argv
        ),
        (
            f"- plans: the distinct plans of the last {args.last} best-so-far entries of every run in "
            f"`{args.plans_from}`"
            if args.plans_from is not None
            else f"- plans: {args.plans} seeded random plans per scenario (seed {args.seed} * 100 + "
            "scenario index), uniform in the parameter box, waits and depot"
        ),
        f"- default: {SolverSettings().mode} mode, budget {SolverSettings().budget} solutions, "
        f"{SolverSettings().copies} copies; reference: wall-time mode, {args.reference_s:g} s, "
        "same model and warm start",
        "- same drops: the default drops as many targets as the reference; within 2%: "
        "|T_UAV - T_UAV ref| <= 2% of T_UAV ref; gap within tol: |gap - gap ref| <= 1% or 1 min; "
        "warm complete: the warm start drops no target the reference covers",
        "",
        "| scenario | plans | feasible | median s | p90 s | max s | same drops | within 2% "
        "| gap within tol | warm complete | repeats |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    groups = {}
    for r in rows:
        groups.setdefault(r["scenario"], []).append(r)
    groups["all"] = rows
    for name, rs in groups.items():
        times = sorted(r["time_s"] for r in rs)
        p90 = times[min(len(times) - 1, int(0.9 * len(times)))]
        same = sum(r["dropped"] == r["ref_dropped"] for r in rs)
        close = sum(r["rel"] <= 0.02 for r in rs)
        gap_close = sum(r["gap_close"] for r in rs)
        warm = sum((r["warm_dropped"] or 0) <= r["ref_dropped"] for r in rs)
        lines.append(
            f"| {name} | {len(rs)} | {sum(r['feasible'] for r in rs)} | {statistics.median(times):.3f} "
            f"| {p90:.3f} | {times[-1]:.3f} | {same}/{len(rs)} ({100 * same / len(rs):.0f}%) "
            f"| {close}/{len(rs)} ({100 * close / len(rs):.0f}%) | {gap_close}/{len(rs)} "
            f"| {warm}/{len(rs)} | {sum(r['repeat'] for r in rs)}/{len(rs)} |"
        )
    lines += [
        "",
        "## Every plan",
        "",
        "| scenario | # | key | time s | ref time s | dropped (ref) | warm dropped | T_UAV min (ref) "
        "| rel diff | gap min (ref) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['scenario']} | {r['plan']} | `{r['key']}` | {r['time_s']:.3f} | {r['ref_s']:.1f} "
            f"| {r['dropped']} ({r['ref_dropped']}) | {r['warm_dropped']} "
            f"| {r['t_uav']:.2f} ({r['ref_t_uav']:.2f}) | {100 * r['rel']:.2f}% "
            f"| {r['gap']:.2f} ({r['ref_gap']:.2f}) |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
