"""``ateams report``: a Markdown report and the pictures of a run's result (or of one evaluation)."""

from __future__ import annotations

import json
from pathlib import Path

from pydantic import ValidationError

from agents.cli.plots import convergence_figure, phases_figure, route_figure, save
from inner_solver.evaluation import Evaluation
from scenarios.loader import describe_validation_error
from scenarios.model import Scenario


def table_iii(ev: Evaluation) -> list[str]:
    p = ev.params
    return [
        "| metric | value |",
        "|---|---|",
        f"| plan | stop 1 ({p[0]:.3f}, {p[1]:.3f}) km, stop 2 ({p[2]:.3f}, {p[3]:.3f}) km, waits {p[4]:g} / "
        f"{p[5]:g} min, start depot {p[6]:g} |",
        f"| objective ({ev.objective}) | {ev.objective_min:.2f} min |",
        f"| feasible | {'yes' if ev.feasible else 'no: ' + '; '.join(ev.reasons)} |",
        f"| total time (T_UGV) | {ev.total_time_min:.2f} min |",
        f"| UGV travel time | {ev.ugv.travel_time_min:.2f} min |",
        f"| UGV energy | {ev.ugv.energy_mj:.3f} MJ |",
        f"| UGV targets visited | {ev.ugv.targets_visited} |",
        f"| UAV travel time (T_UAV) | {ev.uav.travel_time_min:.2f} min |",
        f"| UAV energy | {ev.uav.energy_kj:.1f} kJ |",
        f"| UAV recharges on the UGV | {ev.uav.recharges_on_ugv} |",
        f"| UAV recharges at depots | {ev.uav.recharges_at_depots} |",
        f"| UAV targets visited | {ev.uav.targets_visited} |",
        f"| dropped targets | {', '.join(ev.dropped) or 'none'} |",
    ]


def write_report(result_path: Path, out: Path) -> list[Path]:
    """report.md, route.png, phases.png and convergence.png from a result.json."""
    try:
        result = json.loads(result_path.read_text())
    except ValueError as exc:  # not UTF-8, not JSON
        raise ValueError(f"{result_path}: not a result.json of ateams run ({exc})") from None
    if not isinstance(result, dict) or "best" not in result or "scenario" not in result:
        raise ValueError(f"{result_path}: not a result.json of ateams run (no 'best' and 'scenario')")
    if not result.get("best"):
        raise ValueError(f"{result_path}: the run has no evaluated plan to report")
    if result["best"].get("stand_in") or result["best"].get("failed"):
        raise ValueError(
            f"{result_path}: no real evaluation (stand-in evaluator or failed), no route to draw"
        )
    try:
        scenario = Scenario.model_validate(result["scenario"])
        ev = Evaluation.model_validate(result["best"])
    except ValidationError as exc:
        raise ValueError(
            f"{result_path}: not a result.json of ateams run ({describe_validation_error(exc)})"
        ) from None
    out.mkdir(parents=True, exist_ok=True)
    files = [
        save(route_figure(scenario, ev), out / "route.png"),
        save(phases_figure(scenario, ev), out / "phases.png"),
        save(
            convergence_figure(result.get("history", []), result.get("agents", {}), _end(result)),
            out / "convergence.png",
        ),
    ]
    agents = result.get("agents", {})
    lines = [
        f"# Run {result.get('run', '?')} on {scenario.name}",
        "",
        f"Stopped after {result.get('evaluations')} evaluations in {result.get('wall_time_s', 0):.0f} s: "
        f"{result.get('stop_reason')}.",
        "",
        "## The best plan (the paper's Table III)",
        "",
        *table_iii(ev),
        "",
        "![route](route.png)",
        "",
        "![phases](phases.png)",
        "",
        "## The agents",
        "",
        "| agent | kind | evaluations asked | improvements of the best |",
        "|---|---|---|---|",
        *(
            f"| {a} | {s['kind']} | {s['evaluations_asked']} | {s['improvements']} |"
            for a, s in agents.items()
        ),
        "",
        "![convergence](convergence.png)",
        "",
    ]
    report = out / "report.md"
    report.write_text("\n".join(lines))
    return [report, *files]


def _end(result: dict) -> tuple[float, int] | None:
    """The run's last evaluation (seconds, evaluations), where the result says."""
    t = result.get("last_evaluation_s", result.get("wall_time_s"))
    n = result.get("evaluations")
    return (float(t), int(n)) if isinstance(t, int | float) and isinstance(n, int) else None
