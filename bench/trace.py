"""Every evaluation of a recorded run: the agent that asked for it, its plan, its objective.

Why: a run's result and the comparison give the best plan against time; where a search spends
its evaluations, and which agent found each new best, is in the store's archive. This lists it
from a run's database (``store.sqlite`` in the ``--out`` of ``ateams run`` or ``ateams
baseline``), each plan by its key (road coordinates: the stops in metres along their branch,
the waits in minutes, the depot). On scenario 2 it showed the sweep's stop-2 passes bisecting
w2 up to plans 5-15 min worse than the run's best.

    python -m bench.trace out/store.sqlite --kind sweep --from 100 --to 300 --out /tmp/trace.md

A row's state is ``F`` for a feasible plan, ``Dn`` with n targets dropped, ``E`` over the UGV's
energy, ``X`` infeasible otherwise; ``*`` marks a new best of the run (feasible, lower than
every feasible plan before it; the store's own history, in ``result.json``, counts only a best
0.01 min better by its ranking, so it can list fewer). Beside the report: its rows as JSON, and
a picture (every evaluation's objective against its order, by agent kind, and the run's best so
far).
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from pydantic import ValidationError

from bench.machine import add_out_argument, report_header, write_report
from population_store.sqlite_store import SqliteStore, StoreFileError, check_store_path

if TYPE_CHECKING:
    from matplotlib.figure import Figure


@dataclass(frozen=True)
class Row:
    """One evaluation of a run, as the trace lists it."""

    eval_index: int
    kind: str  # the asking agent's kind ("?" for an agent the run did not record)
    agent: str
    key: str
    objective_min: float
    state: str  # F, Dn, E or X
    new_best: bool


def state(feasible: bool, dropped: int, over_mj: float) -> str:
    if feasible:
        return "F"
    if over_mj > 0:
        return "E"
    return f"D{dropped}" if dropped else "X"


def trace(db: Path) -> list[Row]:
    """The run's evaluations in order, new bests marked."""
    members = SqliteStore.read_archive(db)  # first: an agent is recorded before its first plan
    kinds = SqliteStore.read_agents(db)
    rows, best = [], math.inf
    for m in members:
        new_best = m.feasible and m.objective_min < best
        best = m.objective_min if new_best else best
        rows.append(
            Row(
                m.eval_index,
                kinds.get(m.agent, "?"),
                m.agent,
                m.key,
                m.objective_min,
                state(m.feasible, m.dropped, m.ugv_over_mj),
                new_best,
            )
        )
    return rows


def chosen(rows: list[Row], kinds: list[str] | None, first: int, last: int | None) -> list[Row]:
    """The rows of those kinds (all if none) with an evaluation index in [first, last]."""
    return [
        r
        for r in rows
        if (not kinds or r.kind in kinds) and r.eval_index >= first and (last is None or r.eval_index <= last)
    ]


def summary(rows: list[Row]) -> list[str]:
    """Per agent kind: its evaluations, the share feasible, the new bests it found."""
    lines = ["| agent kind | evaluations | feasible | new bests | last new best |", "|---|---|---|---|---|"]
    for kind in sorted({r.kind for r in rows}):
        mine = [r for r in rows if r.kind == kind]
        bests = [r for r in mine if r.new_best]
        last = f"{bests[-1].objective_min:.2f} (evaluation {bests[-1].eval_index})" if bests else "-"
        feasible = sum(r.state == "F" for r in mine) / len(mine)
        lines.append(f"| {kind} | {len(mine)} | {feasible:.0%} | {len(bests)} | {last} |")
    return lines


def table(rows: list[Row]) -> list[str]:
    lines = ["| evaluation | agent kind | objective min | state | plan |", "|---|---|---|---|---|"]
    for r in rows:
        mark = " *" if r.new_best else ""
        lines.append(f"| {r.eval_index} | {r.kind} | {r.objective_min:.2f} | {r.state}{mark} | {r.key} |")
    return lines


def figure(rows: list[Row], title: str) -> Figure:
    """Each evaluation's objective against its order, one colour an agent kind (feasible dots,
    infeasible crosses), and the run's best so far."""
    from agents.cli.plots import plt  # the Agg backend, set there (imported when drawing only)

    fig, ax = plt.subplots(figsize=(9, 5))
    floor = 0.01  # a log scale: a plan that closes the gap exactly is drawn here
    for kind in sorted({r.kind for r in rows}):
        mine = [r for r in rows if r.kind == kind]
        ok = [r for r in mine if r.state == "F"]
        bad = [r for r in mine if r.state != "F"]
        (dots,) = ax.plot(
            [r.eval_index for r in ok], [max(r.objective_min, floor) for r in ok], "o", ms=3, label=kind
        )
        ax.plot(
            [r.eval_index for r in bad],
            [max(r.objective_min, floor) for r in bad],
            "x",
            ms=3,
            color=dots.get_color(),
            alpha=0.5,
        )
    best = [r for r in rows if r.new_best]
    if best:
        xs = [b.eval_index for b in best] + [rows[-1].eval_index]
        ys = [max(b.objective_min, floor) for b in best] + [max(best[-1].objective_min, floor)]
        ax.step(xs, ys, where="post", color="black", lw=1, label="best so far")
    ax.set_yscale("log")
    ax.set_xlabel("evaluation")
    ax.set_ylabel("objective (min); crosses: infeasible plans (their gap)")
    ax.legend(title="asked by", fontsize=8)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("db", type=Path, help="a run's store.sqlite, or the --out folder that holds it")
    ap.add_argument("--kind", action="append", help="only this agent kind's evaluations (repeatable)")
    ap.add_argument("--from", dest="first", type=int, default=1, help="the first evaluation listed")
    ap.add_argument("--to", dest="last", type=int, default=None, help="the last evaluation listed")
    add_out_argument(ap, "trace.md")
    args = ap.parse_args(argv)
    db = args.db / "store.sqlite" if args.db.is_dir() else args.db
    if not db.is_file():
        ap.error(f"{db}: no such file (a run's store.sqlite, or its --out folder)")
    if args.last is not None and args.last < args.first:
        ap.error(f"--to {args.last} is before --from {args.first}")
    try:
        check_store_path(db)
        config = SqliteStore.read_config(db)
        rows = trace(db)
    except StoreFileError as exc:
        ap.error(f"{exc.filename}: {exc.strerror}")
    except ValidationError as exc:  # a store of another version, or a damaged record
        first = exc.errors()[0]["msg"]
        ap.error(f"{db}: a record this version cannot read ({exc.error_count()} errors; the first: {first})")
    if config is None or not rows:
        ap.error(f"{db}: no evaluation recorded")
    kinds = sorted({r.kind for r in rows})
    if unknown := sorted(set(args.kind or []) - set(kinds)):
        ap.error(f"--kind {', '.join(unknown)}: no such agent in this run (its kinds: {', '.join(kinds)})")
    shown = chosen(rows, args.kind, args.first, args.last)
    feasible = [r.objective_min for r in rows if r.state == "F"]
    run = f"run {config.run} ({config.scenario.get('name', '?')})"
    lines = report_header(f"Every evaluation of {run}", "bench.trace", argv)
    lines += [
        f"- {len(rows)} evaluations, {len(shown)} listed; "
        + (f"the run's best {min(feasible):.2f} min" if feasible else "no feasible plan"),
        "- state: F feasible, Dn n targets dropped, E over the UGV's energy, X infeasible otherwise; "
        "* a new best of the run",
        "",
        *summary(rows),
        "",
        *table(shown),
    ]
    write_report(args.out, lines)
    args.out.with_suffix(".json").write_text(json.dumps([asdict(r) for r in rows]) + "\n")
    from agents.cli.plots import save

    save(figure(rows, f"{run}: every evaluation"), args.out.with_suffix(".png"))
    print(f"wrote {args.out}, {args.out.with_suffix('.json')} and {args.out.with_suffix('.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
