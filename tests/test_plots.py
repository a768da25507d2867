"""The pictures hold what they should: count the artists, not only the files."""

from __future__ import annotations

import itertools
import json
import subprocess
from pathlib import Path

import matplotlib.pyplot as plt
import pytest

from agents.cli.plots import convergence_figure, phases_figure, route_figure
from inner_solver import Evaluation, evaluate
from scenarios import Scenario, load_scenario, scenario_targets
from tests.conftest import FEASIBLE_PLANS, YARD_TOML
from tests.helpers import ATEAMS


@pytest.fixture(scope="module")
def plan() -> tuple[Scenario, Evaluation]:
    s = load_scenario("scenario3")
    return s, evaluate(s, FEASIBLE_PLANS["scenario3"])


def _gids(fig: plt.Figure, prefix: str) -> list[str]:
    out = []
    for ax in fig.axes:
        for art in [*ax.lines, *ax.patches, *ax.collections]:
            gid = art.get_gid()
            if gid and gid.startswith(prefix):
                out.append(gid)
    return out


def test_route_figure_counts(plan) -> None:
    s, ev = plan
    fig = route_figure(s, ev)
    targets = _gids(fig, "target:")
    assert len(targets) == len(scenario_targets(s))
    assert sum(g.startswith("target:ugv:") for g in targets) == ev.ugv.targets_visited
    assert sum(g.startswith("target:uav:") for g in targets) == ev.uav.targets_visited
    assert sorted(_gids(fig, "depot:")) == ["depot:1", "depot:2", "depot:3"]
    assert sorted(_gids(fig, "stop:")) == ["stop:1", "stop:2"]
    legs = _gids(fig, "leg:")
    assert len(legs) == len(ev.uav.route) - 1
    assert legs.count("leg:ride") == sum(n.rode for n in ev.uav.route)
    recharges = ev.uav.recharges_on_ugv + ev.uav.recharges_at_depots
    assert len(_gids(fig, "recharge:")) == len(_gids(fig, "range:")) == recharges
    assert len(_gids(fig, "ugv:")) == 3
    plt.close(fig)


def test_phases_split_every_leg_once(plan) -> None:
    s, ev = plan
    fig = phases_figure(s, ev)
    assert len(fig.axes) == 3
    per_panel = [sum(1 for a in ax.lines if (a.get_gid() or "").startswith("leg:")) for ax in fig.axes]
    assert sum(per_panel) == len(ev.uav.route) - 1 and all(n > 0 for n in per_panel[:2])
    assert [sum(1 for a in ax.lines if (a.get_gid() or "").startswith("ugv:")) for ax in fig.axes] == [
        1,
        1,
        1,
    ]
    plt.close(fig)


def test_convergence_points_per_agent() -> None:
    history = [
        {"t_s": 1.0, "evaluations": 3, "objective_min": 50.0, "agent": "constructor-1"},
        {"t_s": 2.0, "evaluations": 9, "objective_min": 40.0, "agent": "ga-1"},
        {"t_s": 3.0, "evaluations": 20, "objective_min": 30.0, "agent": "ga-1"},
    ]
    fig = convergence_figure(history, {"ga-1": {"kind": "ga"}, "constructor-1": {"kind": "constructor"}})
    counts = {}
    for ax in fig.axes:
        for c in ax.collections:
            counts[c.get_gid()] = counts.get(c.get_gid(), 0) + len(c.get_offsets())
    assert counts == {"improvements:constructor": 2, "improvements:ga": 4}  # two panels each
    plt.close(fig)


def test_the_convergence_line_runs_to_the_runs_end_from_zero_and_an_empty_one_says_so() -> None:
    """The line stopped at the last improvement, so a run's stall did not show, and the time
    axis began at the first one; a run without a feasible plan drew empty axes and a legend
    warning."""
    import warnings

    history = [
        {"t_s": 6.0, "evaluations": 3, "objective_min": 50.0, "agent": "ga-1"},
        {"t_s": 9.0, "evaluations": 21, "objective_min": 30.0, "agent": "ga-1"},
    ]
    fig = convergence_figure(history, {"ga-1": {"kind": "ga"}}, end=(14.0, 40))
    for ax, last in zip(fig.axes, (14.0, 40), strict=True):
        (line,) = [x for x in ax.lines if x.get_gid() == "best-line"]
        assert list(line.get_xdata())[-1] == last and list(line.get_ydata())[-1] == 30.0
        assert ax.get_xlim()[0] == 0
    plt.close(fig)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fig = convergence_figure([], {}, end=(14.0, 40))
    assert all(any(t.get_text() == "no feasible plan found" for t in ax.texts) for ax in fig.axes)
    assert all(ax.get_legend() is None for ax in fig.axes)
    plt.close(fig)


def test_report_and_plot_commands(tmp_path: Path, plan) -> None:
    s, ev = plan
    result = {
        "run": "t",
        "best": ev.model_dump(mode="json"),
        "scenario": s.model_dump(mode="json"),
        "history": [{"t_s": 1.0, "evaluations": 1, "objective_min": ev.objective_min, "agent": "ga-1"}],
        "agents": {"ga-1": {"kind": "ga", "evaluations_asked": 1, "improvements": 1}},
        "evaluations": 1,
        "wall_time_s": 1.0,
        "stop_reason": "max_evals",
    }
    (tmp_path / "result.json").write_text(json.dumps(result))
    r = subprocess.run(
        [*ATEAMS, "report", str(tmp_path / "result.json"), "--out", str(tmp_path / "rep")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    for name in ("report.md", "route.png", "phases.png", "convergence.png"):
        assert (tmp_path / "rep" / name).stat().st_size > 1000 or name == "report.md"
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "UAV recharges on the UGV" in md and f"{ev.objective_min:.2f} min" in md
    png = tmp_path / "one.png"
    r = subprocess.run(
        [
            *ATEAMS,
            "evaluate",
            "--scenario",
            "scenario3",
            "--params",
            ",".join(map(str, FEASIBLE_PLANS["scenario3"])),
            "--budget",
            "5",
            "--plot",
            str(png),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    missing = subprocess.run([*ATEAMS, "report", str(tmp_path / "nope.json")], capture_output=True, text=True)
    assert missing.returncode == 2 and "does not exist" in missing.stderr
    into_a_file = subprocess.run(
        [*ATEAMS, "report", str(tmp_path / "result.json"), "--out", str(png)], capture_output=True, text=True
    )
    assert into_a_file.returncode == 2
    assert into_a_file.stderr.strip() == f"ateams: error: --out {png}: is a file, not a folder"


def test_a_ride_is_drawn_along_the_ugvs_way_through_the_stops_between(tmp_path: Path) -> None:
    """The README's yard: the UAV lands at stop 1 and rides home; the UGV goes by stop 2 (at
    the end of b2), so the ride's line must pass there, not along the home road straight."""
    p = tmp_path / "yard.toml"
    p.write_text(YARD_TOML)
    s = load_scenario(p)
    ev = evaluate(s, [4, 0, 1, -2, 10, 10, 1])
    rides = [(a.kind, b.kind) for a, b in itertools.pairwise(ev.uav.route) if b.rode]
    assert ("stop1", "depot") in rides, ev.uav.route
    fig = route_figure(s, ev)
    (ride,) = [ln for ax in fig.axes for ln in ax.lines if ln.get_gid() == "leg:ride"]
    xy = list(zip(*ride.get_data(), strict=True))
    stop2 = (ev.ugv.stops[1].x_km, ev.ugv.stops[1].y_km)
    assert any(abs(x - stop2[0]) < 1e-9 and abs(y - stop2[1]) < 1e-9 for x, y in xy), xy
    texts = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert "Depot 1 (start, end)" in texts and "Depot 3" in texts
    plt.close(fig)
