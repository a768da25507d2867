"""Pictures of a plan: the map with both routes, the same map in three time phases, and the
convergence of a run (matplotlib, no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import itertools

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from inner_solver.evaluation import Evaluation
from scenarios.geometry import RoadPos
from scenarios.model import Scenario
from scenarios.targets import scenario_targets

UGV_COLOUR = "tab:blue"
UAV_COLOUR = "tab:orange"
DROPPED_COLOUR = "tab:red"
RIDE_COLOUR = "navy"
LABEL_BOX = {"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.75}
AGENT_COLOURS = {
    "constructor": "tab:green",
    "ga": "tab:purple",
    "nm": "tab:brown",
    "compass": "tab:olive",
    "sweep": "tab:cyan",
    "destroyer": "tab:gray",
}


def draw_map(
    ax: Axes, scenario: Scenario, ev: Evaluation, t_from_min: float = 0.0, t_to_min: float = float("inf")
) -> None:
    """Roads, depots, targets by who covers them, the UGV stops, the UAV's legs (flying solid,
    riding dashed) that start in [t_from, t_to), its recharges and their range circles."""
    net = scenario.network
    for name, line in net.lines.items():
        ax.plot(line.xy[:, 0], line.xy[:, 1], color="0.75", lw=2.5, zorder=1, gid=f"road:{name}")
    for d in (1, 2, 3):
        x, y = net.xy(net.depot_pos(d))
        ax.plot(
            x,
            y,
            marker="*" if d == 1 else "s",
            ms=16 if d == 1 else 10,
            color="black" if d == 1 else "0.3",
            ls="none",
            zorder=5,
            gid=f"depot:{d}",
        )
        start = d == int(ev.params[6])
        ax.annotate(
            f"Depot {d} (start, end)" if start else f"Depot {d}",
            (x, y),
            textcoords="offset points",
            xytext=(6, 6),
            fontsize=8,
            fontweight="bold" if start else "normal",
            zorder=8,
            bbox=LABEL_BOX,
        )
    ugv_ids, dropped = set(ev.ugv.targets), set(ev.dropped)
    for t in scenario_targets(scenario):
        who = "ugv" if t.id in ugv_ids else "dropped" if t.id in dropped else "uav"
        colour = {"ugv": UGV_COLOUR, "uav": UAV_COLOUR, "dropped": DROPPED_COLOUR}[who]
        ax.plot(
            t.x_km,
            t.y_km,
            "o",
            ms=6 if who != "dropped" else 8,
            color=colour,
            zorder=5,  # above the UAV's ride on the UGV's band, edged white: blue on blue hid them
            mfc=colour if who != "dropped" else "none",
            mec="white" if who != "dropped" else colour,
            mew=0.8 if who != "dropped" else 1.0,
            gid=f"target:{who}:{t.id}",
        )
    for i, s in enumerate(ev.ugv.stops, 1):
        ax.plot(s.x_km, s.y_km, "D", ms=11, mfc="none", mec=UGV_COLOUR, mew=2, zorder=6, gid=f"stop:{i}")
        ax.annotate(
            f"stop {i}\n{s.arrive_min:.0f}-{s.leave_min:.0f} min",
            (s.x_km, s.y_km),
            textcoords="offset points",
            xytext=(8, -22) if i == 1 else (-70, 8),
            fontsize=8,
            color=UGV_COLOUR,
            zorder=8,  # above the UGV's band, on a box: the band hid the label's first letters
            bbox=LABEL_BOX,
        )
    route = ev.uav.route
    radius = scenario.uav.range_km / 2
    places = _road_places(scenario, ev)
    itinerary = [("start", 0.0), ("stop1", ev.ugv.stops[0].leave_min), ("stop2", ev.ugv.stops[1].leave_min)]
    ends = ["stop1", "stop2", "end"]
    for (frm, left), to in zip(itinerary, ends, strict=True):
        if t_from_min <= left < t_to_min:
            xy = net.path_xy(places[frm], places[to])
            ax.plot(xy[:, 0], xy[:, 1], color=UGV_COLOUR, lw=7, alpha=0.35, zorder=2, gid=f"ugv:{frm}-{to}")
    leaves = dict(itinerary)
    for a, b in itertools.pairwise(route):
        src = "start" if a is route[0] else a.kind
        # A ride starts when the UGV leaves, a flight when the UAV takes off.
        t = leaves.get(src, a.depart_min) if b.rode else a.depart_min
        if not t_from_min <= t < t_to_min:
            continue
        if b.rode:  # along the road, as the UGV drives: through the stops between
            xy = _ride_xy(scenario, places, src, "end" if b is route[-1] else b.kind)
            ax.plot(xy[:, 0], xy[:, 1], color=RIDE_COLOUR, ls="--", lw=2.2, zorder=4.5, gid="leg:ride")
        else:
            ax.plot([a.x_km, b.x_km], [a.y_km, b.y_km], color=UAV_COLOUR, lw=1.6, zorder=3, gid="leg:fly")
    for i, n in enumerate(route[1:-1], 1):
        if n.kind != "target" and not n.rode and t_from_min <= n.arrive_min < t_to_min:
            ax.plot(
                n.x_km, n.y_km, marker="P", ms=12, color="tab:green", ls="none", zorder=7, gid=f"recharge:{i}"
            )
            ax.add_patch(
                plt.Circle(
                    (n.x_km, n.y_km),
                    radius,
                    fill=False,
                    ls=":",
                    color="tab:green",
                    alpha=0.7,
                    gid=f"range:{i}",
                )
            )
    ax.set_aspect("equal")
    ax.set_xlabel("x (km)")
    ax.set_ylabel("y (km)")
    ax.grid(alpha=0.3)


ITINERARY = ("start", "stop1", "stop2", "end")


def _ride_xy(scenario: Scenario, places: dict[str, RoadPos], src: str, dst: str) -> np.ndarray:
    """A ride's path: the UGV's from ``src`` to ``dst`` through the stops between (a ride from
    stop 1 home goes by stop 2, where the UGV waits)."""
    net = scenario.network
    i, j = ITINERARY.index(src), ITINERARY.index(dst)
    legs = [net.path_xy(places[a], places[b]) for a, b in itertools.pairwise(ITINERARY[i : j + 1])]
    return np.vstack(legs)


def _road_places(scenario: Scenario, ev: Evaluation) -> dict[str, RoadPos]:
    """The UGV's itinerary points as road positions (the evaluation's stops are canonical)."""
    net = scenario.network
    start = net.depot_pos(int(ev.params[6]))
    p = ev.params
    return {
        "start": start,
        "end": start,
        "stop1": net.project(scenario.stop1, p[0], p[1]),
        "stop2": net.project(scenario.stop2, p[2], p[3]),
    }


def _legend(ax: Axes) -> None:
    handles = [
        plt.Line2D([], [], color="0.75", lw=2.5, label="road"),
        plt.Line2D([], [], marker="*", ms=12, color="black", ls="none", label="Depot 1"),
        plt.Line2D([], [], marker="s", ms=8, color="0.3", ls="none", label="Depots 2, 3"),
        plt.Line2D(
            [], [], marker="o", color=UGV_COLOUR, mec="white", ls="none", label="target covered by the UGV"
        ),
        plt.Line2D(
            [], [], marker="o", color=UAV_COLOUR, mec="white", ls="none", label="target covered by the UAV"
        ),
        plt.Line2D([], [], marker="o", mfc="none", color=DROPPED_COLOUR, ls="none", label="dropped target"),
        plt.Line2D([], [], marker="D", mfc="none", mec=UGV_COLOUR, ls="none", label="UGV stop"),
        plt.Line2D([], [], color=UGV_COLOUR, lw=7, alpha=0.35, label="UGV route"),
        plt.Line2D([], [], color=UAV_COLOUR, label="UAV flying"),
        plt.Line2D([], [], color=RIDE_COLOUR, ls="--", lw=2.2, label="UAV riding the UGV"),
        plt.Line2D([], [], marker="P", color="tab:green", ls="none", label="UAV recharge"),
        plt.Line2D([], [], color="tab:green", ls=":", label="half range from a recharge"),
    ]
    ax.legend(handles=handles, loc="best", fontsize=7, framealpha=0.85)


def route_figure(scenario: Scenario, ev: Evaluation) -> Figure:
    fig, ax = plt.subplots(figsize=(9, 8))
    draw_map(ax, scenario, ev)
    _legend(ax)
    status = "feasible" if ev.feasible else f"infeasible ({'; '.join(ev.reasons)[:80]})"
    ax.set_title(
        f"{scenario.name}: objective {ev.objective_min:.2f} min, T_UGV {ev.total_time_min:.1f} min, "
        f"T_UAV {ev.uav.travel_time_min:.1f} min, {status}",
        fontsize=10,
    )
    fig.tight_layout()
    return fig


def phase_bounds(ev: Evaluation) -> list[tuple[float, float, str]]:
    l1, l2 = ev.ugv.stops[0].leave_min, ev.ugv.stops[1].leave_min
    return [
        (0.0, l1, f"start to UGV leaving stop 1 (0-{l1:.0f} min)"),
        (l1, l2, f"to UGV leaving stop 2 ({l1:.0f}-{l2:.0f} min)"),
        (l2, float("inf"), f"to the end ({l2:.0f}-{ev.total_time_min:.0f} min)"),
    ]


def phases_figure(scenario: Scenario, ev: Evaluation) -> Figure:
    fig, axes = plt.subplots(1, 3, figsize=(18, 6.5), sharex=True, sharey=True)
    for ax, (lo, hi, title) in zip(axes, phase_bounds(ev), strict=True):
        draw_map(ax, scenario, ev, lo, hi)
        ax.set_title(title, fontsize=10)
    _legend(axes[0])
    fig.suptitle(f"{scenario.name}: the routes in three phases")
    fig.tight_layout()
    return fig


def convergence_figure(
    history: list[dict], agents: dict[str, dict], end: tuple[float, int] | None = None
) -> Figure:
    """Best objective against wall time and against evaluations, coloured by the agent. The
    best line runs on to ``end`` (the run's last evaluation: seconds, evaluations), so that a
    run's stall shows, and the axes start at 0; a run without a feasible plan says so."""
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.5))
    kinds = [agents.get(h["agent"], {}).get("kind", h["agent"].split("-")[0]) for h in history]
    for ax, xkey, label, i in ((a1, "t_s", "wall time (s)", 0), (a2, "evaluations", "evaluations", 1)):
        xs = [h[xkey] for h in history]
        ys = [h["objective_min"] for h in history]
        last = [end[i]] if end is not None and xs and end[i] > xs[-1] else []
        ax.step(xs + last, ys + ys[-1:] * len(last), where="post", color="0.5", lw=1, gid="best-line")
        for kind in sorted(set(kinds)):
            pts = [(x, y) for x, y, k in zip(xs, ys, kinds, strict=True) if k == kind]
            ax.scatter(
                [p[0] for p in pts],
                [p[1] for p in pts],
                color=AGENT_COLOURS.get(kind, "black"),
                label=kind,
                zorder=3,
                gid=f"improvements:{kind}",
            )
        if not history:
            ax.text(0.5, 0.5, "no feasible plan found", ha="center", va="center", transform=ax.transAxes)
        ax.set_xlim(left=0)
        ax.set_xlabel(label)
        ax.set_ylabel("best objective (min)")
        ax.grid(alpha=0.3)
    if history:
        a1.legend(title="improved by")
    fig.suptitle("Convergence: every improvement of the best plan")
    fig.tight_layout()
    return fig


def save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
