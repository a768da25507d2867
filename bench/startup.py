"""A team's start-up: its processes forked from a zygote against each a new interpreter.

For the A-Team (ten processes on two workers) and the GA baseline (five), on one scenario and
seed, the run's first evaluations the two ways, one after the other, each pair repeated: the
time from the run's creation to its first evaluation and to its Nth, and the CPU the whole run
took (this process's children: the team, its zygote, the workers' solvers). Evaluations are the
search's own (deterministic inner budget), so both ways evaluate the same plans but for the
agents' timing. A first run of each team is not counted (the page cache warm for both ways), and
the ratios are of the medians.

    python -m bench.startup                  # writes bench/results/startup.md (about 2 min)
"""

from __future__ import annotations

import argparse
import resource
import statistics
import tempfile
from pathlib import Path

from agents.run import Team, run_config, run_team
from agents.zygote import Forked
from bench.machine import add_out_argument, report_header, write_report
from population_store.sqlite_store import SqliteStore

TEAMS = {"ateams": None, "baseline": ("baseline",)}  # None: the A-Team's own kinds


def created_times(db: Path) -> list[float]:
    """Every evaluation's time since the run's creation, in order."""
    store = SqliteStore.create_or_open(db, None)
    try:
        return sorted(m.created_s for m in store.archive.values())
    finally:
        store.close()


def one(team: str, fork: bool, args: argparse.Namespace, out: Path) -> dict:
    cfg = run_config(
        f"{team}-{'fork' if fork else 'exec'}",
        args.scenario,
        {"mode": "deterministic", "budget": 30},
        seed=args.seed,
        max_evals=args.evals,
        rounds=10**6,
        generations=11,
    )
    kinds = TEAMS[team]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    run_team(
        cfg, out, args.workers, None, progress=False, fork=fork, **({"agent_kinds": kinds} if kinds else {})
    )
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    times = created_times(out / "store.sqlite")
    if len(times) < args.nth:
        raise SystemExit(f"{team}: {len(times)} evaluations, fewer than --nth {args.nth}")
    return {
        "first_s": times[0],
        "nth_s": times[args.nth - 1],
        "cpu_s": (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime),
    }


def check_forks(root: Path) -> None:
    """The fork runs must fork: a zygote that refuses (threads after its imports, say) falls back
    to new interpreters with only a warning, and its runs would be reported as forks."""
    team = Team(log_dir=root)
    try:
        if not isinstance(team.start("check", ["--help"]), Forked):
            raise SystemExit(
                "the team's zygote does not fork here (see the warning above): nothing to compare"
            )
    finally:
        team.stop()


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="scenario2")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--evals", type=int, default=40, help="each run stops after this many evaluations")
    ap.add_argument(
        "--nth", type=int, default=30, help="the evaluation whose time is reported beside the first"
    )
    ap.add_argument("--repeats", type=int, default=5)
    add_out_argument(ap, "startup.md")
    args = ap.parse_args(argv)
    rows: dict[tuple[str, bool], list[dict]] = {(t, f): [] for t in TEAMS for f in (False, True)}
    with tempfile.TemporaryDirectory() as tmp:
        check_forks(Path(tmp))
        for team in TEAMS:  # a first run of each, not counted: the page cache warm for both ways
            one(team, False, args, Path(tmp) / f"{team}-warm-up")
        for i in range(args.repeats):
            for team in TEAMS:
                for fork in (False, True) if i % 2 == 0 else (True, False):  # alternate who goes first
                    r = one(team, fork, args, Path(tmp) / f"{team}-{fork}-{i}")
                    rows[(team, fork)].append(r)
                    print(
                        f"{team} {'fork' if fork else 'exec'} #{i}: first {r['first_s']:.2f} s, "
                        f"{args.nth}th {r['nth_s']:.2f} s, CPU {r['cpu_s']:.1f} s",
                        flush=True,
                    )
    med = {
        k: {m: statistics.median(r[m] for r in v) for m in ("first_s", "nth_s", "cpu_s")}
        for k, v in rows.items()
    }
    lines = [
        *report_header(
            "A team's start-up: forked from a zygote against new interpreters", "bench.startup", argv
        ),
        f"- {args.scenario}, seed {args.seed}, {args.workers} workers, inner budget 30 (deterministic), "
        f"runs of {args.evals} evaluations, {args.repeats} pairs per team (who goes first alternating); "
        "medians",
        "- first: the run's creation to its first evaluation; nth: to its evaluation "
        f"{args.nth}; CPU: the whole run's processes",
        "",
        f"| team | first, exec (s) | first, fork (s) | ratio | {args.nth}th, exec (s) "
        f"| {args.nth}th, fork (s) | ratio | CPU, exec (s) | CPU, fork (s) | ratio |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for team in TEAMS:
        e, f = med[(team, False)], med[(team, True)]
        lines.append(
            f"| {team} | {e['first_s']:.2f} | {f['first_s']:.2f} | {f['first_s'] / e['first_s']:.2f} "
            f"| {e['nth_s']:.2f} | {f['nth_s']:.2f} | {f['nth_s'] / e['nth_s']:.2f} "
            f"| {e['cpu_s']:.1f} | {f['cpu_s']:.1f} | {f['cpu_s'] / e['cpu_s']:.2f} |"
        )
    gap_e = med[("ateams", False)]["first_s"] - med[("baseline", False)]["first_s"]
    gap_f = med[("ateams", True)]["first_s"] - med[("baseline", True)]["first_s"]
    lines += [
        "",
        f"- the A-Team's first evaluation after the GA's: {gap_e:.2f} s as new interpreters, "
        f"{gap_f:.2f} s forked",
    ]
    write_report(args.out, lines)


if __name__ == "__main__":
    main()
