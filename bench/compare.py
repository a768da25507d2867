"""The paper's comparison: A-Teams against the two-level GA baseline and against Optuna.

For each scenario and seed: `ateams run` (the A-Team), `ateams baseline` (the GA, population 30,
up to 11 generations), and Optuna's CMA-ES and TPE samplers with the budget of distinct
evaluations the GA used on that seed; every method on the same evaluator and the same number of
workers over the bus. Reported per method and scenario: wall time (mean +- sd), evaluations, best
objective, feasible rate (of evaluated plans), and the wall time and evaluations to reach within
1% or 1 minute (whichever is larger) of the best objective any method found on that scenario.

    python -m bench.compare --quick          # scenario 3, one seed, small budgets: under a minute (32 s here)
    python -m bench.compare                  # 3 scenarios x 5 seeds: 21-75 min on two cores (by the hour)
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from agents.run import run_config, run_team
from bench.machine import report_header, write_report
from population_store.protocol import RunConfig
from scenarios import Scenario, load_scenario

METHODS = ("ateams", "baseline", "cmaes", "tpe")


def _config(run: str, scenario: str, seed: int, inner_budget: int, **settings: object) -> RunConfig:
    """The CLI's builder, with the inner solver's deterministic budget."""
    return run_config(run, scenario, {"mode": "deterministic", "budget": inner_budget}, seed=seed, **settings)


def run_optuna(
    sampler_name: str, scenario: str, seed: int, budget_evals: int, workers: int, inner_budget: int, out: Path
) -> dict:
    """Optuna ask/tell in batches of `workers` trials, each trial one evaluation job on the bus."""
    import optuna

    from agents.process import BusContext
    from agents.run import Team, free_port
    from agents.run import build_result as build
    from agents.search.base import penalised
    from agents.search.space import ParamSpace
    from population_store.bus import BusOptions, open_session
    from population_store.sqlite_store import SqliteStore

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    out.mkdir(parents=True, exist_ok=True)
    run = f"optuna-{sampler_name}-{seed}"
    cfg = _config(run, scenario, seed, inner_budget, rounds=10**6)
    SqliteStore(out / "store.sqlite", cfg).close()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    team = Team(log_dir=out)
    import time

    t0 = time.monotonic()
    try:
        team.start("router", ["router", "--listen", endpoint])
        bus = ["--connect", endpoint, "--run", run]
        team.start("store", ["store", "--db", str(out / "store.sqlite"), *bus])
        for i in range(workers):
            team.start(f"worker{i}", ["worker", *bus])
        with open_session(BusOptions(connect=(endpoint,)), deadline_s=30) as session:
            ctx = BusContext(session, run, sampler_name, f"{sampler_name}-{seed}", seed)
            space = ParamSpace.of(load_scenario(scenario))
            sampler = (
                optuna.samplers.CmaEsSampler(seed=seed)
                if sampler_name == "cmaes"
                else optuna.samplers.TPESampler(seed=seed)
            )
            study = optuna.create_study(sampler=sampler)
            names = ["s1x", "s1y", "s2x", "s2y", "w1", "w2", "depot"]
            lows = [*space.low[:6], 0.5]
            highs = [*space.high[:6], 3.499]
            distinct: set[str] = set()
            while len(distinct) < budget_evals:
                trials = [study.ask() for _ in range(workers)]
                xs = [
                    [t.suggest_float(n, lo, hi) for n, lo, hi in zip(names, lows, highs, strict=True)]
                    for t in trials
                ]
                members = ctx.evaluate([space.clip(x) for x in xs])
                for t, m in zip(trials, members, strict=True):
                    study.tell(t, penalised(m))
                    if m is not None:
                        distinct.add(m.key)
            ctx.stop(f"{sampler_name}: {len(distinct)} distinct evaluations")
    finally:
        team.stop()
    return build(out / "store.sqlite", time.monotonic() - t0)


def one(
    method: str, scenario: str, seed: int, args: argparse.Namespace, root: Path, ga_evals: int | None
) -> dict:
    out = root / f"{scenario}-{method}-{seed}"
    if method == "ateams":
        cfg = _config(f"at-{seed}", scenario, seed, args.inner_budget, population_size=args.population)
        return run_team(cfg, out, args.workers, None, progress=False)
    if method == "baseline":
        cfg = _config(
            f"ga-{seed}",
            scenario,
            seed,
            args.inner_budget,
            population_size=args.population,
            generations=args.generations,
            rounds=10**6,
        )
        return run_team(cfg, out, args.workers, None, progress=False, agent_kinds=("baseline",))
    return run_optuna(method, scenario, seed, ga_evals or 30, args.workers, args.inner_budget, out)


def reach(result: dict, target: float) -> tuple[float | None, int | None]:
    for h in result["history"]:
        if h["objective_min"] <= target:
            return h["t_s"], h["evaluations"]
    return None, None


def summarise(results: dict, scenarios: list[str], seeds: list[int]) -> list[str]:
    lines = [
        "| scenario | method | wall time s (mean +- sd) | evaluations | best objective min (mean) "
        "| best over seeds | feasible rate | reached (seeds) | time to reach s (median) "
        "| evaluations to reach (median) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for sc in scenarios:
        bests = [final(r) for (s, _, _), r in results.items() if s == sc]
        if not bests or not math.isfinite(min(bests)):
            continue
        best_any = min(bests)
        target = best_any + tolerance(best_any)
        for m in METHODS:
            rs = [results[(sc, m, seed)] for seed in seeds if (sc, m, seed) in results]
            if not rs:
                continue
            walls = [r["wall_time_s"] for r in rs]
            objs = [final(r) for r in rs]
            feas = [sum(p["feasible"] for p in r["population"]) / max(1, len(r["population"])) for r in rs]
            reached = [reach(r, target) for r in rs]
            hit = [x for x in reached if x[0] is not None]
            sd = statistics.stdev(walls) if len(walls) > 1 else 0.0
            lines.append(
                f"| {sc} | {m} | {statistics.mean(walls):.0f} +- {sd:.0f} | "
                f"{statistics.mean(r['evaluations'] for r in rs):.0f} | {statistics.mean(objs):.2f} "
                f"| {min(objs):.2f} "
                f"| {statistics.mean(feas):.2f} | {len(hit)}/{len(rs)} "
                f"| {statistics.median(h[0] for h in hit) if hit else float('nan'):.0f} "
                f"| {statistics.median(h[1] for h in hit) if hit else float('nan'):.0f} |"
            )
    return lines


def tolerance(objective: float) -> float:
    """The issue's "within 1% or 1 minute, whichever is larger"."""
    return max(0.01 * abs(objective), 1.0)


def final(r: dict) -> float:
    return r["best"]["objective_min"] if r["best"] and r["best"]["feasible"] else math.inf


def _median(xs: list[float]) -> float:
    return statistics.median(xs) if xs else math.nan


def bars(
    results: dict, scenarios: list[str], seeds: list[int], title: str = "The bars, judged from these runs"
) -> list[str]:
    """The issue's three bars, judged from the figures (medians over seeds; a seed that never
    reaches counts as infinitely slow), with the per-seed counts beside them. Times are on the
    store's clock, which starts when the run is created (start-up counts, for both): A-Teams'
    time to reach against the GA's time of its last evaluation (its teardown does not count)."""
    lines = [f"## {title}", ""]
    present = [m for m in METHODS if any(k[1] == m for k in results)]
    judge1 = {"ateams", "baseline"} <= set(present)  # bar 1 needs the GA; bar 2 both samplers
    judge2 = {"ateams", "cmaes", "tpe"} <= set(present)
    ok1 = ok2 = ok3 = True
    judged = 0
    rows = [
        "| scenario | GA final (median) | A-Teams final (median) | A-Teams time to GA final / GA time "
        "(median; seeds <= 0.5) | evaluations to best-found target: A-Teams / CMA-ES / TPE (median) "
        "| A-Teams seeds reaching best found |",
        "|---|---|---|---|---|---|",
    ]
    for sc in scenarios:
        have = [s for s in seeds if all((sc, m, s) in results for m in present)]
        if "ateams" not in present or not have:
            continue
        best_any = min(final(results[(sc, m, s)]) for m in present for s in have)
        target = best_any + tolerance(best_any)
        judged += 1
        bar1 = "- | - | -"
        if judge1:
            ratios, ga_finals, at_finals = [], [], []
            for s in have:
                ga, at = results[(sc, "baseline", s)], results[(sc, "ateams", s)]
                g = final(ga)
                t, _ = reach(at, g + tolerance(g)) if math.isfinite(g) else (None, None)
                ratios.append(t / ga["last_evaluation_s"] if t is not None else math.inf)
                ga_finals.append(g)
                at_finals.append(final(at))
            r_med = _median(ratios)
            g_med, a_med = _median(ga_finals), _median(at_finals)
            ok1 &= r_med <= 0.5 and a_med <= g_med + tolerance(g_med)
            bar1 = f"{g_med:.2f} | {a_med:.2f} | {r_med:.2f} ({sum(x <= 0.5 for x in ratios)}/{len(have)})"
        bar2 = "-"
        if judge2:
            to_reach = {}
            for m in ("ateams", "cmaes", "tpe"):
                ev = [reach(results[(sc, m, s)], target)[1] for s in have]
                to_reach[m] = _median([e if e is not None else math.inf for e in ev])
            ok2 &= to_reach["ateams"] < min(to_reach["cmaes"], to_reach["tpe"])
            bar2 = f"{to_reach['ateams']:.0f} / {to_reach['cmaes']:.0f} / {to_reach['tpe']:.0f}"
        hits = sum(reach(results[(sc, "ateams", s)], target)[0] is not None for s in have)
        ok3 &= hits == len(have)
        rows.append(f"| {sc} | {bar1} | {bar2} | {hits}/{len(have)} |")

    def verdict(ok: bool, judge: bool = True, needs: str = "") -> str:
        if not judged or not judge:
            return f"not judged{f' (needs {needs})' if needs else ''}"
        return "met" if ok else "not met"

    lines += [
        *rows,
        "",
        f"- Bar 1 (A-Teams within tolerance of the GA's final in at most half the GA's wall time, final "
        f"no worse than the GA's by more than the tolerance; medians): "
        f"**{verdict(ok1, judge1, 'ateams and baseline')}**",
        f"- Bar 2 (fewer evaluations than CMA-ES and TPE to the best-found target; medians): "
        f"**{verdict(ok2, judge2, 'ateams, cmaes and tpe')}**",
        f"- Bar 3 (A-Teams reaches the best-found target on every seed of every scenario): "
        f"**{verdict(ok3)}**"
        + ("" if set(present) == set(METHODS) else f" (the target is the best of {', '.join(present)} only)"),
    ]
    return lines


def _last(r: dict) -> float:
    """The final best of a run from its history (the feasible improvements)."""
    return r["history"][-1]["objective_min"] if r["history"] else math.inf


_SCENARIOS: dict[tuple[str, int], Scenario] = {}


def _reevaluate(job: tuple[str, str, int]) -> float:
    """One plan of a history solved again with a larger inner budget: its objective, or inf."""
    from inner_solver import evaluate, params_of_key

    name, key, budget = job
    if (name, budget) not in _SCENARIOS:
        sc = load_scenario(name)
        solver = sc.solver.model_copy(update={"mode": "deterministic", "budget": budget})
        _SCENARIOS[(name, budget)] = sc.model_copy(update={"solver": solver})
    sc = _SCENARIOS[(name, budget)]
    e = evaluate(sc, params_of_key(sc, key))
    return e.objective_min if e.feasible else math.inf


def reverify(results: dict, budget: int, processes: int) -> dict:
    """The runs as they look when every best-so-far in their histories is solved again with the
    inner budget ``budget``: the history's objectives replaced, the final best being the last
    entry's. The inner solver minimises the UAV's last landing while the gap rewards a late
    one, so an under-solved inner run can score far better than its plan is (model note); this
    view shows which finals hold. Keys as in ``results``; each value has best, history and
    last_evaluation_s, enough for ``bars``."""
    todo = sorted({(k[0], h["key"]) for k, r in results.items() for h in r["history"]})
    with ProcessPoolExecutor(processes) as pool:
        values = dict(zip(todo, pool.map(_reevaluate, [(sc, key, budget) for sc, key in todo]), strict=True))
    out = {}
    for k, r in results.items():
        hist = [{**h, "objective_min": values[(k[0], h["key"])]} for h in r["history"]]
        last = _last({"history": hist})
        best = {"objective_min": last, "feasible": math.isfinite(last)}
        out[k] = {"best": best, "history": hist, "last_evaluation_s": r["last_evaluation_s"]}
    return out


def reverified_table(results: dict, again: dict, scenarios: list[str], seeds: list[int]) -> list[str]:
    """Per method and scenario, the finals of ``results`` and of the same runs re-solved
    (``again``): medians and best."""
    lines = [
        "| scenario | method | final (median) | final re-solved (median) | best re-solved over seeds "
        "| finals that got worse by more than the tolerance |",
        "|---|---|---|---|---|---|",
    ]
    for sc in scenarios:
        for m in METHODS:
            ks = [(sc, m, s) for s in seeds if (sc, m, s) in again]
            if not ks:
                continue
            raw = [_last(results[k]) for k in ks]
            new = [final(again[k]) for k in ks]
            worse = sum(n > r + tolerance(r) for r, n in zip(raw, new, strict=True))
            lines.append(
                f"| {sc} | {m} | {_median(raw):.2f} | {_median(new):.2f} | {min(new):.2f} "
                f"| {worse}/{len(ks)} |"
            )
    return lines


def reverified_section(results: dict, scenarios: list[str], seeds: list[int], budget: int) -> list[str]:
    again = reverify(results, budget, 2)
    return [
        f"## Re-solved: every best-so-far evaluated again with inner budget {budget}",
        "",
        "The objective rewards an under-solved inner run (the UAV landing late shrinks the gap), so",
        "a few plans score far better at the runs' budget than they are. Here each plan a history",
        "names is solved again with a larger budget; times and evaluations stay those of the runs.",
        "The issue's bars are judged above on the runs' own figures; this is a second view.",
        "",
        *reverified_table(results, again, scenarios, seeds),
        "",
        *bars(again, scenarios, seeds, title=f"The bars on the re-solved figures (budget {budget})"),
    ]


def draw(results: dict, scenario: str, out: Path) -> None:
    """Best objective against wall time and evaluations, a line a method and seed to the run's
    last evaluation; the objective on a log scale, so the last few minutes of gap (where the
    methods differ) show."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.5))
    colours = dict(zip(METHODS, ("tab:green", "tab:purple", "tab:orange", "tab:blue"), strict=True))
    labelled: set[str] = set()
    for (sc, m, _seed), r in sorted(results.items()):
        if sc != scenario or not r["history"]:
            continue
        end = {"t_s": r.get("last_evaluation_s", 0.0), "evaluations": r["evaluations"]}
        h = [*r["history"], {**r["history"][-1], **{k: max(v, r["history"][-1][k]) for k, v in end.items()}}]
        for ax, key in ((a1, "t_s"), (a2, "evaluations")):
            ax.step(
                [x[key] for x in h],
                [x["objective_min"] for x in h],
                where="post",
                color=colours[m],
                alpha=0.7,
                label=m if m not in labelled else None,
            )
        labelled.add(m)
    for ax, label in ((a1, "wall time on the store's clock (s)"), (a2, "evaluations")):
        ax.set_xlabel(label)
        ax.set_ylabel("best objective (min, log scale)")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
    a1.legend(fontsize=8, title="one line a seed")
    fig.suptitle(f"{scenario}: best objective of each method and seed")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def load_runs(path: Path) -> dict:
    """A compare JSON's runs, keyed (scenario, method, seed)."""
    results = {}
    for k, v in json.loads(path.read_text()).items():
        sc, method, seed = k.split("/")
        results[(sc, method, int(seed))] = v
    return results


def redraw(path: Path, out: Path, prefix: str = "") -> None:
    """The pictures again from a compare JSON (its per-run histories), without running."""
    results = load_runs(path)
    for sc in sorted({k[0] for k in results}):
        draw(results, sc, out / f"{prefix}convergence_{sc}.png")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="scenario 3, one seed, small budgets")
    ap.add_argument("--scenarios", nargs="+", default=["scenario1", "scenario2", "scenario3"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument(
        "--methods",
        nargs="+",
        choices=METHODS,
        default=list(METHODS),
        help="a subset, e.g. ateams baseline for bar 1 on more seeds (Optuna's samplers need the "
        "baseline: their budget is its evaluations); its files are compare_<methods>.*",
    )
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--population", type=int, default=30)
    ap.add_argument("--generations", type=int, default=11)
    ap.add_argument("--inner-budget", type=int, default=30, help="the inner solver's deterministic budget")
    ap.add_argument(
        "--out",
        type=Path,
        default=None,
        help="default: bench/results (committed), bench/results/quick with --quick (not tracked)",
    )
    ap.add_argument(
        "--redraw", action="store_true", help="only draw the pictures again from the JSON in --out"
    )
    ap.add_argument(
        "--resolve-budget",
        type=int,
        default=300,
        help="solve every best-so-far again with this inner budget for a second view (0: skip)",
    )
    ap.add_argument(
        "--resolve",
        action="store_true",
        help="only the re-solved view, from the JSON in --out, into compare_resolved.md",
    )
    args = ap.parse_args(argv)
    if args.out is None:  # a quick look does not overwrite files of the repository
        args.out = Path("bench/results/quick" if args.quick else "bench/results")
    methods = [m for m in METHODS if m in args.methods]
    if {"cmaes", "tpe"} & set(methods) and "baseline" not in methods:
        ap.error("--methods: cmaes and tpe get the GA's evaluations as their budget; add baseline")
    name = "compare_quick" if args.quick else "compare"
    if methods != list(METHODS):
        name += "_" + "_".join(methods)  # a subset never overwrites the full comparison
    prefix = name.removeprefix("compare").removeprefix("_")
    prefix = f"{prefix}_" if prefix else ""  # of the pictures: convergence_<scenario>.png
    if args.resolve:
        results = load_runs(args.out / f"{name}.json")
        scenarios = sorted({k[0] for k in results})
        seeds = sorted({k[2] for k in results})
        lines = [
            *report_header("A-Teams against the GA baseline and Optuna, re-solved", "bench.compare", argv),
            f"- from `{args.out / f'{name}.json'}`",
            "",
            *reverified_section(results, scenarios, seeds, args.resolve_budget),
        ]
        write_report(args.out / f"{name}_resolved.md", lines)
        return 0
    if args.redraw:
        redraw(args.out / f"{name}.json", args.out, prefix)
        return 0
    if args.quick:
        args.scenarios, args.seeds, args.population, args.generations, args.inner_budget = (
            ["scenario3"],
            [0],
            10,
            4,
            10,
        )
    results: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for sc in args.scenarios:
            for seed in args.seeds:
                for m in ("baseline", "ateams", "cmaes", "tpe"):  # the GA first: it sets the budget
                    if m not in methods:
                        continue
                    ga = results.get((sc, "baseline", seed))
                    r = results[(sc, m, seed)] = one(m, sc, seed, args, root, ga and ga["evaluations"])
                    if r["stop_reason"] == "interrupted":
                        raise SystemExit("interrupted: no table is written (it would mix in a cut run)")
                for m in methods:
                    r = results[(sc, m, seed)]
                    best = r["best"]["objective_min"] if r["best"] else float("nan")
                    print(
                        f"{sc} seed {seed} {m:8s} {r['wall_time_s']:6.0f} s {r['evaluations']:5d} evals "
                        f"best {best:.2f} ({r['stop_reason']})",
                        flush=True,
                    )
    table = [*summarise(results, args.scenarios, args.seeds), "", *bars(results, args.scenarios, args.seeds)]
    if args.resolve_budget:
        table += ["", *reverified_section(results, args.scenarios, args.seeds, args.resolve_budget)]
    args.out.mkdir(parents=True, exist_ok=True)
    for sc in args.scenarios:
        draw(results, sc, args.out / f"{prefix}convergence_{sc}.png")
    title = f"A-Teams against the GA baseline and Optuna{' (quick mode)' if args.quick else ''}"
    text = "\n".join(
        [
            *report_header(title, "bench.compare", argv),
            f"- methods {methods}, scenarios {args.scenarios}, seeds {args.seeds}, {args.workers} workers, "
            f"population {args.population}, "
            f"GA generations {args.generations}, inner solver deterministic budget {args.inner_budget}",
            "- Optuna's samplers get the distinct evaluations the GA used on that seed",
            "- A-Teams' agents screen their plans for the UGV's energy before asking for an evaluation "
            "(a plan over it is infeasible whatever the UAV does, and is not sent); the GA baseline "
            "and Optuna's samplers evaluate every plan they propose",
            "",
            *table,
            "",
        ]
    )
    (args.out / f"{name}.md").write_text(text)
    (args.out / f"{name}.json").write_text(
        json.dumps(
            {
                f"{k[0]}/{k[1]}/{k[2]}": {
                    "wall_time_s": v["wall_time_s"],
                    "last_evaluation_s": v["last_evaluation_s"],
                    "evaluations": v["evaluations"],
                    "best": v["best"]["objective_min"] if v["best"] else None,
                    "history": v["history"],
                }
                for k, v in results.items()
            },
            indent=1,
        )
    )
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
