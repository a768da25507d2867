"""Readable tables of evaluations and scenarios (rich)."""

from __future__ import annotations

from rich.console import Console
from rich.table import Table

from inner_solver.evaluation import Evaluation
from scenarios.model import Scenario, StopRange
from scenarios.targets import scenario_targets


def evaluation_table(ev: Evaluation) -> Table:
    """The paper's Table III for one plan, plus feasibility and the dropped targets."""
    p = ev.params
    title = (
        f"{ev.scenario}: stop 1 ({p[0]:.3f}, {p[1]:.3f}) km, stop 2 ({p[2]:.3f}, {p[3]:.3f}) km, "
        f"waits {p[4]:g} / {p[5]:g} min, start depot {p[6]:g}"
    )
    t = Table(title=title, title_justify="left", min_width=len(title))  # the title on one line
    t.add_column("metric")
    t.add_column("value", justify="right")
    label = "gap T_UGV - T_UAV" if ev.objective == "gap" else "mission time T_UGV"
    t.add_row(f"objective ({label})", f"{ev.objective_min:.2f} min")
    t.add_row("feasible", "yes" if ev.feasible else "[red]no[/red]")
    t.add_row("total time (T_UGV)", f"{ev.total_time_min:.2f} min")
    t.add_section()
    t.add_row("UGV travel time (waits included)", f"{ev.ugv.travel_time_min:.2f} min")
    t.add_row("UGV energy", f"{ev.ugv.energy_mj:.3f} MJ")
    t.add_row("UGV targets visited", str(ev.ugv.targets_visited))
    for i, s in enumerate(ev.ugv.stops, 1):
        t.add_row(f"UGV at stop {i}", f"{s.arrive_min:.2f} - {s.leave_min:.2f} min")
    t.add_section()
    t.add_row("UAV travel time (T_UAV, last landing)", f"{ev.uav.travel_time_min:.2f} min")
    t.add_row("UAV energy", f"{ev.uav.energy_kj:.1f} kJ")
    t.add_row("UAV recharges on the UGV", str(ev.uav.recharges_on_ugv))
    t.add_row("UAV recharges at depots", str(ev.uav.recharges_at_depots))
    t.add_row("UAV targets visited", str(ev.uav.targets_visited))
    t.add_section()
    t.add_row("dropped targets", ", ".join(ev.dropped) or "none")
    for r in ev.reasons:
        t.add_row("[red]infeasible[/red]", r)
    s = ev.solver
    limit = f"budget {s.budget}" if s.mode == "deterministic" else f"{s.time_limit_s:g} s"
    t.add_row("solver", f"{s.mode} ({limit}), {s.solve_time_s:.2f} s")
    return t


def route_table(ev: Evaluation) -> Table:
    t = Table(title="UAV route", title_justify="left")
    for col in ("#", "node", "x km", "y km", "arrive min", "depart min", "how", "energy used kJ"):
        t.add_column(col, justify="right" if col not in ("node", "how") else "left")
    for i, n in enumerate(ev.uav.route):
        how = "ride" if n.rode else ("start" if i == 0 else "fly")
        t.add_row(
            str(i),
            n.id,
            f"{n.x_km:.3f}",
            f"{n.y_km:.3f}",
            f"{n.arrive_min:.2f}",
            f"{n.depart_min:.2f}",
            how,
            f"{n.energy_used_kj:.1f}",
        )
    return t


def scenarios_table(scenarios: list[Scenario], title: str = "Built-in scenarios") -> Table:
    t = Table(title=title, title_justify="left")
    for col in ("name", "targets", "home km", "b1 km", "b2 km", "stop 1 range", "stop 2 range", "waits"):
        t.add_column(col)
    for s in scenarios:
        net = s.network
        t.add_row(
            s.name,
            str(len(scenario_targets(s))),
            *(f"{net.length_km(b):.2f}" for b in ("home", "b1", "b2")),
            _range(s, s.stop1),
            _range(s, s.stop2),
            f"{s.wait_min[0]:g}-{s.wait_min[1]:g} min",
        )
    return t


def _range(s: Scenario, rng: StopRange) -> str:
    a = s.roads.model_dump()[rng.branch][rng.orders[0]]
    b = s.roads.model_dump()[rng.branch][rng.orders[1]]
    return f"{rng.branch} {rng.orders[0]}-{rng.orders[1]}: ({a[0]:.2f}, {a[1]:.2f})-({b[0]:.2f}, {b[1]:.2f})"


def print_table(table: Table) -> None:
    Console(width=max(120, Console().width)).print(table)
