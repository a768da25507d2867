"""The ``ateams`` command line."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from pydantic import ValidationError
from rich.console import Console

from agents.cli.errors import fail, one_line_errors
from agents.cli.tables import evaluation_table, print_table, route_table, scenarios_table
from inner_solver import evaluate, parse_params
from scenarios import builtin_names, load_scenario
from scenarios.loader import describe_validation_error
from scenarios.model import SolverSettings

app = typer.Typer(
    help="Plan cooperative UAV-UGV routes with an A-Team of agents on the zenoh bus.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
scenarios_app = typer.Typer(
    help="List the built-in scenarios, or show one.\n\nExample: ateams scenarios show scenario1 --json",
    invoke_without_command=True,
)
app.add_typer(scenarios_app, name="scenarios")


def solver_settings(
    base: SolverSettings,
    time_limit: float | None,
    budget: int | None,
    objective: str | None,
    copies: int | None,
) -> SolverSettings:
    """--time-limit selects the wall-time mode, --budget the deterministic one; neither: the default."""
    if time_limit is not None and budget is not None:
        raise fail("give --time-limit (wall-time mode) or --budget (deterministic mode), not both")
    update: dict = {}
    if time_limit is not None:
        update.update(mode="wall_time", time_limit_s=time_limit)
    if budget is not None:
        update.update(mode="deterministic", budget=budget)
    if objective is not None:
        update["objective"] = objective
    if copies is not None:
        update["copies"] = copies
    try:
        return SolverSettings.model_validate({**base.model_dump(), **update})
    except ValidationError as exc:
        raise fail(f"solver setting {describe_validation_error(exc).removeprefix('field ')}") from None


@app.command("evaluate")
@one_line_errors
def evaluate_cmd(
    params: Annotated[
        str, typer.Option(help="s1x,s1y,s2x,s2y,w1,w2,depot: stops in km, waits in min, depot 1-3")
    ],
    scenario: Annotated[str, typer.Option(help="a built-in name or a .toml/.json file")] = "scenario1",
    time_limit: Annotated[
        float | None, typer.Option("--time-limit", help="wall-time mode: seconds of search")
    ] = None,
    budget: Annotated[
        int | None, typer.Option(help="deterministic mode: solutions of guided local search")
    ] = None,
    objective: Annotated[str | None, typer.Option(help="gap (default) or mission_time")] = None,
    copies: Annotated[int | None, typer.Option(help="recharge copies per depot and stop")] = None,
    json_out: Annotated[Path | None, typer.Option("--json", help="write the evaluation here")] = None,
    route: Annotated[bool, typer.Option(help="also print the UAV route node by node")] = False,
) -> None:
    """Evaluate one UGV plan: the UAV route and the paper's Table III metrics.

    Example: ateams evaluate --scenario scenario1 --params 4.99,11.65,14.70,4.02,20,20,1 --json out.json
    """
    sc = load_scenario(scenario)
    settings = solver_settings(sc.solver, time_limit, budget, objective, copies)
    ev = evaluate(sc, parse_params(params), settings)
    print_table(evaluation_table(ev))
    if route:
        print_table(route_table(ev))
    if json_out is not None:
        json_out.write_text(ev.model_dump_json(indent=2) + "\n")
        Console(stderr=True).print(f"wrote {json_out}")


@scenarios_app.callback()
def scenarios_list(ctx: typer.Context) -> None:
    """List the built-in scenarios: targets, branch lengths, stop ranges."""
    if ctx.invoked_subcommand is None:
        print_table(scenarios_table([load_scenario(n) for n in builtin_names()]))


@scenarios_app.command("show")
@one_line_errors
def scenarios_show(
    name: Annotated[str, typer.Argument(help="a built-in name or a .toml/.json file")],
    as_json: Annotated[bool, typer.Option("--json", help="print the full scenario as JSON")] = False,
) -> None:
    """Show one scenario (with --json: every field, as a scenario file accepts it).

    Example: ateams scenarios show scenario1 --json > my_scenario.json
    """
    sc = load_scenario(name)
    if as_json:
        print(json.dumps(sc.model_dump(mode="json"), indent=2))
        return
    print_table(scenarios_table([sc]))
    net = sc.network
    for label, rng in (("stop 1", sc.stop1), ("stop 2", sc.stop2)):
        (xlo, xhi), (ylo, yhi) = net.box(rng)
        print(f"{label} parameter box: x {xlo:.3f}-{xhi:.3f} km, y {ylo:.3f}-{yhi:.3f} km")
    u = sc.uav
    print(
        f"UAV {u.speed_mps:g} m/s, {u.capacity_kj:g} kJ, {u.power_w:.1f} W flying, "
        f"range {u.range_km:.2f} km, "
        f"recharge {u.recharge_time_s:.0f} s; UGV {sc.ugv.speed_mps:g} m/s, {sc.ugv.capacity_mj:g} MJ, "
        f"{sc.ugv.drive_power_w:.1f} W driving, {sc.ugv.parked_power_w:g} W parked"
    )
    if sc.targets:
        print(f"off-road targets: {', '.join(t.id for t in sc.targets)}")


def main() -> None:
    app()
