"""The objective around a plan: one or two genes on a grid, the others held.

A search's trouble is the shape of the objective near the best plans: how wide a basin is,
where its walls are, where a plan turns infeasible. This maps it, from a plan's key (as a
result, a history or a log names it), in the coordinates the agents search: a stop by its
distance along its branch (km), a wait in whole minutes.

    python -m bench.landscape --scenario scenario2 --plan b1@8517,b2@9089,w6,w11,d3 \\
        --vary s2=9.00:9.14:0.01 --vary w2=14:18:1 --out /tmp/landscape.md

A cell is the objective of a feasible plan (min), ``Dn`` when n targets were dropped, ``E``
when the plan is over the UGV's energy (screened from the roads, not solved), ``X`` when it is
infeasible otherwise (a route check failed). Beside the report:
the JSON of every point's evaluation summary and a picture (a heat map of two genes, a line of
one; infeasible plans grey, or crosses on the line).
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from agents.search.space import ParamSpace
from bench.machine import add_out_argument, report_header, write_report
from inner_solver import evaluate
from inner_solver.plan import ParamError, params_of_key
from scenarios import load_scenario
from scenarios.loader import ScenarioError
from scenarios.model import SolverSettings

if TYPE_CHECKING:
    from matplotlib.figure import Figure

GENES = ("s1", "s2", "w1", "w2")  # road coordinates 0-3 (ParamSpace.to_road)
LABELS = {
    "s1": "stop 1, km along its branch",
    "s2": "stop 2, km along its branch",
    "w1": "wait 1, min",
    "w2": "wait 2, min",
}


@dataclass(frozen=True)
class Vary:
    """One gene's grid: lo to hi inclusive, by step."""

    gene: str
    values: tuple[float, ...]

    @classmethod
    def parse(cls, text: str) -> Vary:
        """``GENE=LO:HI:STEP``, e.g. ``s2=9.0:9.14:0.01`` or ``w2=2:20:2``."""
        try:
            gene, spec = text.split("=", 1)
            lo, hi, step = (float(v) for v in spec.split(":"))
        except ValueError:
            raise argparse.ArgumentTypeError(f"--vary {text!r}: expected GENE=LO:HI:STEP") from None
        if gene not in GENES:
            raise argparse.ArgumentTypeError(f"--vary {text!r}: the gene is one of {', '.join(GENES)}")
        if step <= 0 or hi < lo:
            raise argparse.ArgumentTypeError(f"--vary {text!r}: needs LO <= HI and STEP > 0")
        n = int(np.floor((hi - lo) / step + 1e-9)) + 1
        return cls(gene, tuple(round(lo + i * step, 6) for i in range(n)))


def grid(base: np.ndarray, varies: list[Vary]) -> list[np.ndarray]:
    """The road coordinates of every grid point, the first gene slowest."""
    points = [base.copy()]
    for v in varies:
        i = GENES.index(v.gene)
        nxt = []
        for p in points:
            for value in v.values:
                q = p.copy()
                q[i] = value
                nxt.append(q)
        points = nxt
    return points


def _evaluate(job: tuple[str, list[float], SolverSettings]) -> dict:
    name, params, settings = job
    ev = evaluate(load_scenario(name), params, settings)
    return {
        "key": ev.key,
        "feasible": ev.feasible,
        "objective_min": ev.objective_min,
        "total_time_min": ev.total_time_min,
        "dropped": len(ev.dropped),
    }


def cell(r: dict) -> str:
    """The objective; Dn with n targets dropped; E over the UGV's energy; X infeasible otherwise
    (a route check failed)."""
    if r.get("over_energy_mj", 0) > 0:
        return "E"
    if r["feasible"]:
        return f"{r['objective_min']:.2f}"
    return f"D{r['dropped']}" if r["dropped"] else "X"


def table(results: list[dict], varies: list[Vary]) -> list[str]:
    """One row per value of the first gene; one column per value of the second, if any."""
    first = varies[0]
    cols = varies[1].values if len(varies) > 1 else (None,)
    head = [first.gene] + ([f"{varies[1].gene}={c:g}" for c in cols] if len(varies) > 1 else ["objective"])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r, value in enumerate(first.values):
        row = results[r * len(cols) : (r + 1) * len(cols)]
        lines.append(f"| {value:g} | " + " | ".join(cell(x) for x in row) + " |")
    return lines


def figure(results: list[dict], varies: list[Vary], title: str) -> Figure:
    """The grid as a picture: feasible objectives coloured (or a line), infeasible plans grey."""
    from agents.cli.plots import plt  # the Agg backend, set there (imported when drawing only)

    values = np.array([r["objective_min"] if r.get("feasible") else np.nan for r in results])
    fig, ax = plt.subplots(figsize=(8, 5))
    first = np.array(varies[0].values)
    if len(varies) == 1:
        ax.plot(first, values, "o-", ms=3, color="tab:blue", label="feasible")
        bad = np.isnan(values)
        floor = np.nanmin(values) if np.any(~bad) else 0.0
        ax.plot(first[bad], np.full(bad.sum(), floor), "x", color="grey", label="infeasible or over energy")
        ax.set_xlabel(LABELS[varies[0].gene])
        ax.set_ylabel("objective (min)")
        ax.legend()
    else:
        second = np.array(varies[1].values)
        grid_values = values.reshape(len(first), len(second))
        ax.set_facecolor("lightgrey")  # NaN cells: infeasible or over the energy
        mesh = ax.pcolormesh(
            second, first, np.ma.masked_invalid(grid_values), shading="nearest", cmap="viridis_r"
        )
        fig.colorbar(mesh, ax=ax, label="objective (min); grey: infeasible or over energy")
        ax.set_xlabel(LABELS[varies[1].gene])
        ax.set_ylabel(LABELS[varies[0].gene])
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="scenario2", help="a built-in name or a .toml/.json file")
    ap.add_argument("--plan", required=True, help="a plan's key, e.g. b1@8517,b2@9089,w6,w11,d3")
    ap.add_argument(
        "--vary", type=Vary.parse, action="append", required=True, help="GENE=LO:HI:STEP (one or two)"
    )
    ap.add_argument("--budget", type=int, default=30, help="the inner solver's deterministic budget")
    ap.add_argument("--processes", type=int, default=2)
    add_out_argument(ap, "landscape.md")
    args = ap.parse_args(argv)
    if len(args.vary) > 2 or len({v.gene for v in args.vary}) < len(args.vary):
        ap.error("--vary: one or two different genes")
    try:
        scenario = load_scenario(args.scenario)
        base = params_of_key(scenario, args.plan)
    except (ScenarioError, ParamError) as exc:
        ap.error(str(exc))
    space = ParamSpace.of(scenario)
    lo, hi = space.road_bounds()
    for v in args.vary:  # past a bound, from_road would clip: one plan many times over
        i = GENES.index(v.gene)
        if v.values[0] < lo[i] - 1e-9 or v.values[-1] > hi[i] + 1e-9:
            ap.error(
                f"--vary {v.gene}: {v.values[0]:g}-{v.values[-1]:g} leaves its range {lo[i]:.3f}-{hi[i]:.3f}"
            )
    points = grid(space.to_road(base), args.vary)
    plans = [space.from_road(p) for p in points]
    over = [space.over_energy_mj(p) for p in plans]
    settings = SolverSettings.model_validate(
        {**scenario.solver.model_dump(), "mode": "deterministic", "budget": args.budget}
    )
    todo = [i for i, o in enumerate(over) if o <= 0]
    results: list[dict] = [{"over_energy_mj": o, "feasible": False} for o in over]
    with ProcessPoolExecutor(args.processes) as pool:
        jobs = [(args.scenario, plans[i], settings) for i in todo]
        for n, (i, r) in enumerate(zip(todo, pool.map(_evaluate, jobs), strict=True), 1):
            results[i] = r
            print(f"  {n}/{len(todo)} evaluated", end="\r", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    lines = report_header(f"The objective around {args.plan} ({args.scenario})", "bench.landscape", argv)
    lines += [
        f"- inner solver deterministic budget {args.budget}; stops in km along their branch, waits in min; "
        "a cell is the objective (min) of a feasible plan, Dn with n targets dropped, "
        "E over the UGV's energy (not solved), X infeasible otherwise",
        "",
        *table(results, args.vary),
    ]
    write_report(args.out, lines)
    rows = [{"road": [float(v) for v in p], **r} for p, r in zip(points, results, strict=True)]
    args.out.with_suffix(".json").write_text(json.dumps(rows) + "\n")
    from agents.cli.plots import save

    fig = figure(results, args.vary, f"{args.scenario}: the objective around {args.plan}")
    save(fig, args.out.with_suffix(".png"))
    print(f"wrote {args.out}, {args.out.with_suffix('.json')} and {args.out.with_suffix('.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
