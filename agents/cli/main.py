"""The ``ateams`` command line."""

from __future__ import annotations

import inspect
import json
import logging
import os
import sys
import uuid
from pathlib import Path
from typing import Annotated, Any

import typer
from pydantic import ValidationError
from rich.console import Console

from agents.cli.errors import UNAVAILABLE, connection_code, fail, one_line_errors, output_file
from agents.cli.tables import evaluation_table, print_table, route_table, scenarios_table
from inner_solver import Evaluation, parse_params
from population_store.bus import BusOptions
from population_store.protocol import ProtocolError, RunConfig, check_name
from population_store.settings import changed_settings, kept_limits
from population_store.sqlite_store import SqliteStore
from scenarios import builtin_names, load_scenario
from scenarios.loader import describe_validation_error
from scenarios.model import SolverSettings

app = typer.Typer(
    help="Plan cooperative UAV-UGV routes with an A-Team of agents on the zenoh bus.\n\n"
    "Example: ateams run --scenario scenario1 --workers 2 --seed 1 --out out",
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
        float | None,
        typer.Option("--time-limit", help="wall-time mode: seconds of search; not with --budget"),
    ] = None,
    budget: Annotated[
        int | None,
        typer.Option(
            help="deterministic mode (the default, the scenario's budget): solutions of guided local search"
        ),
    ] = None,
    objective: Annotated[str | None, typer.Option(help="gap (default) or mission_time")] = None,
    copies: Annotated[
        int | None, typer.Option(help="recharge copies per depot and stop (default: the scenario's, 6)")
    ] = None,
    json_out: Annotated[Path | None, typer.Option("--json", help="write the evaluation here")] = None,
    route: Annotated[bool, typer.Option(help="also print the UAV route node by node")] = False,
    plot: Annotated[
        Path | None,
        typer.Option(
            help="draw the plan (map, both routes) to this PNG (or .svg, .pdf, .jpg: matplotlib's types)"
        ),
    ] = None,
) -> None:
    """Evaluate one UGV plan: the UAV route and the paper's Table III metrics.

    Example: ateams evaluate --scenario scenario1 --params 4.99,11.65,14.70,4.02,20,20,1 --json out.json
    """
    from inner_solver import evaluate

    json_out = output_file(json_out, "--json")
    plot = output_file(plot, "--plot", picture=True)
    sc = load_scenario(scenario)
    settings = solver_settings(sc.solver, time_limit, budget, objective, copies)
    ev = evaluate(sc, parse_params(params), settings)
    print_table(evaluation_table(ev))
    if route:
        print_table(route_table(ev))
    if json_out is not None:
        json_out.write_text(ev.model_dump_json(indent=2) + "\n")
        Console(stderr=True).print(f"wrote {json_out}")
    if plot is not None:
        from agents.cli.plots import route_figure, save

        save(route_figure(sc, ev), plot)
        Console(stderr=True).print(f"wrote {plot}")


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
    print_table(scenarios_table([sc], title=f"Scenario {sc.name}"))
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


# -- the team's processes ------------------------------------------------------------------
ConnectOpt = Annotated[
    list[str],
    typer.Option("--connect", help="zenoh endpoint(s) to connect to (default: tcp/127.0.0.1:7447)"),
]
ListenOpt = Annotated[list[str], typer.Option("--listen", help="zenoh endpoint(s) to listen on")]
ConfigOpt = Annotated[Path | None, typer.Option("--config", help="a zenoh JSON5 config file")]


def _run_id(value: str | None) -> str | None:
    """A run id is one chunk of the bus's keys (``ateams/<run>/...``)."""
    if value is None:
        return None
    try:
        return check_name(value)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None


RunOpt = Annotated[str, typer.Option("--run", help="the run id to join", callback=_run_id)]


def _patient(value: str) -> str:
    from agents.run import parse_patient_kinds

    try:
        parse_patient_kinds(value)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    return value


PatientOpt = Annotated[
    str,
    typer.Option(
        help="agent kinds whose evaluations do not fill the rounds, comma-separated, or none "
        "(every evaluation counts); five times the rounds of every evaluation end the run too",
        callback=_patient,
    ),
]
# Options that several commands share, declared once.
ScenarioOpt = Annotated[str, typer.Option(help="a built-in name or a .toml/.json file")]
WorkersOpt = Annotated[
    int, typer.Option(min=1, help="evaluation workers (default: this machine's cores)", show_default=False)
]
TimeLimitOpt = Annotated[
    float | None, typer.Option("--time-limit", help="inner solver wall time (s); not with --budget")
]
BudgetOpt = Annotated[
    int | None,
    typer.Option(
        help="inner solver deterministic budget (default mode, the scenario's budget); not with --time-limit"
    ),
]
MaxEvalsOpt = Annotated[int | None, typer.Option(min=1, help="stop after this many evaluations")]
SeedOpt = Annotated[int, typer.Option(min=0, help="the search's random seed")]
MaxMinutesOpt = Annotated[
    float | None,
    typer.Option(help="stop after this many minutes of search (a resumed run's pause is not counted)"),
]
RouterOpt = Annotated[str | None, typer.Option(help="the router's endpoint (default: a free loopback port)")]


def _evaluator(value: str) -> str:
    from agents.evaluators import check_evaluator

    try:
        return check_evaluator(value)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None


EvaluatorOpt = Annotated[
    str, typer.Option(callback=_evaluator, help="inner, or sleep:SECONDS (a stand-in for tests)")
]


def _bus(connect: list[str], listen: list[str], config: Path | None) -> BusOptions:
    """The bus flags, checked now (a BusConfigError), before a command creates anything."""
    opts = BusOptions(connect=tuple(connect), listen=tuple(listen), config_file=config)
    opts.config()
    return opts


def _logging(level: str = "INFO") -> None:
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s %(message)s")


@app.command("router")
@one_line_errors
def router_cmd(
    listen: Annotated[
        list[str], typer.Option("--listen", help="endpoint(s) (default tcp/127.0.0.1:7447, or the config's)")
    ] = [],  # noqa: B006
    connect: ConnectOpt = [],  # noqa: B006
    config: ConfigOpt = None,
) -> None:
    """Run a zenoh router (loopback by default). It prints zenoh's line for each link it
    accepts and each handshake it refuses (a wrong password, a client without the CA); RUST_LOG
    replaces that filter.

    Example: ateams router --listen tcp/127.0.0.1:7447
    """
    from agents.router import run_router

    _logging()
    raise typer.Exit(run_router(_bus(connect, listen, config)))


def _run_config(
    run: str,
    scenario: str,
    time_limit: float | None,
    budget: int | None,
    patient_kinds: str,
    **settings: Any,
) -> RunConfig:
    """agents.run.run_config, with the CLI's --time-limit/--budget rule, --patient-kinds parsed,
    and one-line errors."""
    from agents.run import parse_patient_kinds, run_config

    solver = solver_settings(load_scenario(scenario).solver, time_limit, budget, None, None)
    kinds = parse_patient_kinds(patient_kinds)
    return run_config(run, scenario, solver.model_dump(), patient_kinds=kinds, **settings)


@app.command("store")
@one_line_errors
def store_cmd(
    ctx: typer.Context,
    db: Annotated[Path, typer.Option(help="the SQLite database (created, or resumed)")],
    run: RunOpt,
    connect: ConnectOpt = [],  # noqa: B006
    listen: ListenOpt = [],  # noqa: B006
    config: ConfigOpt = None,
    scenario: Annotated[str, typer.Option(help="for a new run")] = "scenario1",
    population_size: Annotated[int, typer.Option(help="for a new run")] = 30,
    rounds: Annotated[
        int,
        typer.Option(
            help="rounds without improvement before stopping (the --patient-kinds' evaluations not counted)"
        ),
    ] = 5,
    patient_kinds: PatientOpt = "sweep",
    max_evals: MaxEvalsOpt = None,
    max_minutes: MaxMinutesOpt = None,
    seed: SeedOpt = 0,
    time_limit: TimeLimitOpt = None,
    budget: BudgetOpt = None,
    linger_s: Annotated[
        float,
        typer.Option(
            min=0.0,
            help="at the run's end, wait at most this long for its agents, workers and watchers "
            "to hear the stop and go",
        ),
    ] = 3.0,
) -> None:
    """Serve the population store of a run (creates it on a new database, resumes an old one).

    Example: ateams store --db run.sqlite --run demo --connect tcp/127.0.0.1:7447 --scenario scenario3
    """
    from population_store.service import run_store

    _logging()
    cfg = _command_line_config(ctx, run)
    given = _named_settings(ctx)
    raise typer.Exit(run_store(_bus(connect, listen, config), run, db, cfg, linger_s=linger_s, given=given))


def _given(ctx: typer.Context, name: str) -> bool:
    return getattr(ctx.get_parameter_source(name), "name", None) == "COMMANDLINE"


def _command_line_config(ctx: typer.Context, run: str) -> RunConfig:
    """The run settings of a command (``ateams run``, ``ateams store``) as a RunConfig."""
    p = ctx.params
    names = ("population_size", "rounds", "max_evals", "max_minutes", "seed")
    return _run_config(
        run, p["scenario"], p["time_limit"], p["budget"], p["patient_kinds"], **{n: p[n] for n in names}
    )


def _named_settings(ctx: typer.Context) -> dict[str, str]:
    """The run settings given on the command line (all but --run), each with its text: what
    ``changed_settings`` compares with a resumed run's recorded ones."""
    return {n: str(ctx.params[n]) for n in _RUN_SETTINGS if n != "run" and _given(ctx, n)}


@app.command("worker")
@one_line_errors
def worker_cmd(
    run: RunOpt,
    connect: ConnectOpt = [],  # noqa: B006
    listen: ListenOpt = [],  # noqa: B006
    config: ConfigOpt = None,
    evaluator: EvaluatorOpt = "inner",
) -> None:
    """Lease evaluation jobs and solve them with the inner solver.

    Example: ateams worker --connect tcp/127.0.0.1:7447 --run demo
    """
    from agents.solver_process import SolverRefused
    from agents.worker import run_worker

    _logging()
    try:
        code = run_worker(_bus(connect, listen, config), run, evaluator)
    except SolverRefused as exc:  # the run's scenario, say, refused by this worker's version
        raise fail(str(exc)) from None
    raise typer.Exit(code)


@app.command("agent")
@one_line_errors
def agent_cmd(
    kind: Annotated[str, typer.Argument(help="constructor, ga, nm, compass, sweep, destroyer or baseline")],
    run: RunOpt,
    connect: ConnectOpt = [],  # noqa: B006
    listen: ListenOpt = [],  # noqa: B006
    config: ConfigOpt = None,
    seed: Annotated[int | None, typer.Option(min=0, help="default: the run's seed")] = None,
    instance: Annotated[
        int | None,
        typer.Option(
            min=0,
            help="which agent of its kind in the run (0 draws the seed's own random numbers); "
            "default: 0 with --seed, else numbers of its own",
        ),
    ] = None,
) -> None:
    """Start one agent; started while a search runs, it attaches to it.

    Example: ateams agent nm --connect tcp/127.0.0.1:7447 --run demo
    """
    from agents.process import run_agent
    from agents.search import AGENTS

    if kind not in AGENTS:
        raise fail(f"unknown agent kind {kind!r}: use one of {', '.join(AGENTS)}")
    _logging()
    raise typer.Exit(run_agent(_bus(connect, listen, config), run, kind, seed=seed, instance=instance))


_RUN_SETTINGS = (
    "scenario",
    "seed",
    "max_evals",
    "max_minutes",
    "time_limit",
    "budget",
    "population_size",
    "rounds",
    "patient_kinds",
    "run",
)


@app.command("run")
@one_line_errors
def run_cmd(
    ctx: typer.Context,
    scenario: ScenarioOpt = "scenario1",
    workers: WorkersOpt = os.cpu_count() or 1,
    seed: SeedOpt = 0,
    max_evals: MaxEvalsOpt = None,
    max_minutes: MaxMinutesOpt = None,
    time_limit: TimeLimitOpt = None,
    budget: BudgetOpt = None,
    population_size: Annotated[int, typer.Option(help="the shared pool's size (the paper's 30)")] = 30,
    rounds: Annotated[
        int,
        typer.Option(help="rounds of n evaluations without improvement (the --patient-kinds' not counted)"),
    ] = 5,
    patient_kinds: PatientOpt = "sweep",
    out: Annotated[Path, typer.Option(help="where result.json and store.sqlite go")] = Path("out"),
    listen: RouterOpt = None,
    run: Annotated[
        str | None, typer.Option("--run", help="the run id (default: a new one)", callback=_run_id)
    ] = None,
    resume: Annotated[bool, typer.Option(help="continue the run recorded in --out")] = False,
    evaluator: EvaluatorOpt = "inner",
    lockstep: Annotated[
        bool,
        typer.Option(
            help="one process, the agents in turns, one evaluation at a time: with --seed and "
            "--max-evals the run repeats itself exactly in the deterministic inner mode (not with "
            "--time-limit or --max-minutes; --workers is ignored)"
        ),
    ] = False,
) -> None:
    """Run the whole A-Team on this machine until it converges or hits a limit.

    Example: ateams run --scenario scenario1 --workers 2 --seed 1 --out out

    Example (repeatable): ateams run --scenario scenario3 --seed 1 --max-evals 200 --lockstep
    """
    _logging("WARNING")  # a dropped bus message is said, beside the progress lines
    if resume and lockstep:
        raise fail("--resume continues an asynchronous run; a --lockstep run starts afresh")
    recorded: RunConfig | None = None
    if resume:
        recorded = SqliteStore.read_config(out / "store.sqlite") if (out / "store.sqlite").exists() else None
        if recorded is None:
            raise fail(f"--resume: no run recorded in {out / 'store.sqlite'}")
        if recorded.method == "baseline" or "baseline" in SqliteStore.read_agent_kinds(out / "store.sqlite"):
            raise fail(
                f"--resume: {out / 'store.sqlite'} holds a GA baseline run (ateams baseline), "
                "which does not resume; start an A-Team run in another --out"
            )
        if reason := SqliteStore.read_stop_reason(out / "store.sqlite"):
            print(
                f"run {recorded.run} stopped already ({reason}): nothing to resume; its result:",
                file=sys.stderr,
            )
            result, wrote = _stopped_result(out, recorded.run, reason)
            _print_result(result, out, wrote=wrote)
            return
    elif (out / "store.sqlite").exists():
        raise fail(
            f"{out / 'store.sqlite'} already holds a run: continue it with --resume, or choose another --out"
        )
    cfg = _command_line_config(ctx, recorded.run if recorded else run or f"r{uuid.uuid4().hex[:8]}")
    if recorded is not None:  # the command line's settings, compared to name the ones ignored
        ignored = changed_settings(cfg, recorded, _named_settings(ctx))
        if run is not None and _given(ctx, "run") and run != recorded.run:
            ignored.insert(0, f"--run {run} (recorded: {recorded.run})")
        if ignored:
            print(
                f"--resume keeps the recorded run's settings; ignored: {'; '.join(ignored)}", file=sys.stderr
            )
        if kept := kept_limits(recorded, _named_settings(ctx)):
            print(f"--resume keeps the recorded run's limits: {'; '.join(kept)}", file=sys.stderr)
        cfg = recorded
    if lockstep:
        from agents.lockstep import lockstep_team

        _warn_unrepeatable(time_limit, max_minutes)
        result = lockstep_team(cfg, out, evaluator=evaluator)
    else:
        result = _team(cfg, out, workers, listen, evaluator=evaluator, resume=resume)
    _print_result(result, out)


def _team(*args: Any, **kwargs: Any) -> dict:
    """``run_team``, a child that died under it said in one line (exit code 1), not a traceback."""
    from agents.run import TeamError, run_team

    try:
        return run_team(*args, **kwargs)
    except TeamError as exc:
        print(f"ateams: error: {exc}", file=sys.stderr)
        raise typer.Exit(1) from None


def _warn_unrepeatable(time_limit: float | None, max_minutes: float | None) -> None:
    """A lockstep run with a clock in it is allowed, but it will not repeat itself: say so."""
    if time_limit is not None or max_minutes is not None:
        flag = "--time-limit" if time_limit is not None else "--max-minutes"
        print(
            f"ateams: note: with {flag} a --lockstep run depends on timing and will not repeat itself",
            file=sys.stderr,
        )


def _stopped_result(out: Path, run: str, reason: str) -> tuple[dict, bool]:
    """A stopped run's result: its result.json where that is of the run's end (this run, this
    stop reason, every evaluation), else rebuilt from the store and written (one missing, not
    JSON, or of an earlier session: interrupted, then stopped in a session killed before it
    wrote its own). (result, whether it was written.)"""
    db = out / "store.sqlite"
    try:
        result = json.loads((out / "result.json").read_text())
    except (OSError, ValueError):
        result = None
    if (
        isinstance(result, dict)
        and result.get("run") == run
        and result.get("stop_reason") == reason
        and result.get("evaluations") == SqliteStore.read_evaluated(db)
    ):
        return result, False
    from agents.run import recorded_result

    result = recorded_result(db)
    (out / "result.json").write_text(json.dumps(result, indent=2) + "\n")
    return result, True


def _print_result(result: dict, out: Path, wrote: bool = True) -> None:
    best = result["best"]
    print(
        f"stopped after {result['evaluations']} evaluations, {result['wall_time_s']:.0f} s: "
        f"{result['stop_reason']}"
    )
    if best and best.get("failed"):
        print(f"no plan could be evaluated; the last reason: {best['reasons'][0]}")
    elif best and best.get("stand_in"):
        print(f"best (stand-in evaluator): {best['key']}, objective {best['objective_min']:.2f}")
    elif best:
        print_table(evaluation_table(Evaluation.model_validate(best)))
    print(f"{'wrote' if wrote else 'in'} {out / 'result.json'}")


@app.command("baseline")
@one_line_errors
def baseline_cmd(
    scenario: ScenarioOpt = "scenario1",
    workers: WorkersOpt = os.cpu_count() or 1,
    seed: SeedOpt = 0,
    time_limit: TimeLimitOpt = None,
    budget: BudgetOpt = None,
    population_size: Annotated[int, typer.Option(help="the GA's population (the paper's 30)")] = 30,
    generations: Annotated[int, typer.Option(help="generations (the paper: up to 11)")] = 11,
    max_minutes: MaxMinutesOpt = None,
    out: Annotated[Path, typer.Option(help="where result.json and store.sqlite go")] = Path("out-baseline"),
    listen: RouterOpt = None,
    evaluator: EvaluatorOpt = "inner",
    lockstep: Annotated[
        bool,
        typer.Option(
            help="one process, one evaluation at a time: with --seed the run repeats itself "
            "exactly in the deterministic inner mode (--workers is ignored)"
        ),
    ] = False,
) -> None:
    """The conventional two-level GA (the paper's baseline), on the same workers and evaluator.

    Example: ateams baseline --scenario scenario1 --workers 2 --seed 1 --out out-baseline
    """
    if (out / "store.sqlite").exists():
        raise fail(f"{out / 'store.sqlite'} already holds a run: choose another --out")
    cfg = _run_config(
        f"b{uuid.uuid4().hex[:8]}",
        scenario,
        time_limit,
        budget,
        "none",  # the GA's generations end it
        population_size=population_size,
        rounds=10**6,
        max_minutes=max_minutes,
        seed=seed,
        generations=generations,
        method="baseline",
    )
    if lockstep:
        from agents.lockstep import lockstep_team

        _warn_unrepeatable(time_limit, max_minutes)
        result = lockstep_team(cfg, out, ("baseline",), evaluator=evaluator)
    else:
        result = _team(cfg, out, workers, listen, evaluator=evaluator, agent_kinds=("baseline",))
    _print_result(result, out)


@app.command("watch")
def watch_cmd(
    run: RunOpt,
    connect: ConnectOpt = [],  # noqa: B006
    listen: ListenOpt = [],  # noqa: B006
    config: ConfigOpt = None,
    once: Annotated[bool, typer.Option(help="print one snapshot and exit (for scripts)")] = False,
) -> None:
    """Watch a running search live: population, agents online, throughput, improvements.

    Example: ateams watch --connect tcp/127.0.0.1:7447 --run demo
    """
    from agents.cli.watch import watch
    from population_store.bus import open_session

    try:
        with open_session(_bus(connect, listen, config)) as session:
            code = watch(session, run, once)
    except ProtocolError as exc:
        raise fail(f"cannot watch run {run}: {exc}") from None
    except ConnectionError as exc:
        raise fail(f"cannot watch run {run}: {exc}", connection_code(exc)) from None
    except TimeoutError as exc:
        raise fail(f"cannot watch run {run}: {exc}", UNAVAILABLE) from None
    raise typer.Exit(code)


@app.command("launch")
@one_line_errors
def launch_cmd(
    team_file: Annotated[Path, typer.Argument(help="a team file, e.g. deploy/local.toml")],
    logs: Annotated[Path | None, typer.Option(help="write each process's log here")] = None,
) -> None:
    """Start the processes a team file names for this machine, restart any that crash, stop all on Ctrl-C.

    Example: ateams launch deploy/local.toml --logs out/logs
    """
    from agents.launch import Launcher
    from agents.teamfile import TeamFileError, load_team_file

    try:
        team = load_team_file(team_file)
    except TeamFileError as exc:
        raise fail(str(exc)) from None
    launcher = Launcher(team, logs)
    if not launcher.specs:  # it showed an empty table and waited for ever
        raise fail(f"{team_file}: starts nothing: give a [router], a [store], workers or [agents]")
    raise typer.Exit(launcher.run())


@app.command("certs")
def certs_cmd(
    out: Annotated[Path, typer.Argument(help="where to write the files")],
    host: Annotated[list[str], typer.Option(help="DNS name(s) of the router")] = ["localhost"],  # noqa: B006
    ip: Annotated[list[str], typer.Option(help="IP address(es) of the router")] = ["127.0.0.1"],  # noqa: B006
    user: Annotated[str, typer.Option(help="the user name clients authenticate with")] = "ateams",
    password: Annotated[str | None, typer.Option(help="default: a random one")] = None,
    force: Annotated[bool, typer.Option(help="replace a CA already in the folder")] = False,
) -> None:
    """Make a test CA, a router certificate and a user/password file (for TLS and authentication).

    Example: ateams certs deploy/certs --host hub.example.org --ip 192.0.2.10
    """
    import subprocess

    from agents.certs import make_certs

    if (out / "ca.pem").exists() and not force:  # every machine holding the old one is refused
        raise fail(
            f"{out / 'ca.pem'} exists: a new CA locks out every machine given the old one; use --force"
        )

    try:
        files, secret = make_certs(out, host, ip, user, password)
    except (OSError, subprocess.CalledProcessError) as exc:
        raise fail(f"openssl failed: {getattr(exc, 'stderr', b'') or exc}") from None
    for label, path in files.items():
        print(f"{label}: {path}")
    print(f"user {user!r}, password {secret!r} (also in {files['users']})")


def _rebuilt_from(path: Path) -> str | None:
    """The database a result.json was rebuilt from by ``ateams report`` (None: a run's own)."""
    try:
        return json.loads(path.read_text()).get("rebuilt_from")
    except (ValueError, AttributeError):
        return None


@app.command("report")
@one_line_errors
def report_cmd(
    result: Annotated[
        Path, typer.Argument(help="a result.json of ateams run or baseline, or a store's database")
    ],
    out: Annotated[Path | None, typer.Option(help="where to write (default: beside the result)")] = None,
) -> None:
    """Write report.md (the paper's Table III) and route.png, phases.png, convergence.png.

    Given a store's database (a run started with ateams store, even one still going), it first
    writes the run's result.json from it, never over a run's own; given a folder, it takes the
    result.json or store.sqlite in it.

    Example: ateams report out/result.json --out out/report

    Example: ateams report /var/lib/ateams/demo.sqlite --out demo-report
    """
    from agents.cli.report import write_report

    if result.is_dir():  # an --out of ateams run, or a store's folder
        found = [p for p in (result / "result.json", result / "store.sqlite") if p.is_file()]
        if not found:
            raise fail(f"{result} holds neither a result.json nor a store.sqlite")
        result = found[0]
    if not result.exists():
        raise fail(f"{result} does not exist")
    if out is not None and out.exists() and not out.is_dir():
        raise fail(f"--out {out}: is a file, not a folder")
    files = []
    with result.open("rb") as f:
        is_db = f.read(16) == b"SQLite format 3\x00"
    if is_db:
        from agents.run import recorded_result

        if SqliteStore.read_config(result) is None:
            raise fail(f"{result}: a database without a run")
        target = (out or result.parent) / "result.json"
        if target.exists() and _rebuilt_from(target) != str(result.resolve()):
            raise fail(f"{target} exists (the run's own result): report it, or give another --out")
        recorded = recorded_result(result)
        recorded["rebuilt_from"] = str(result.resolve())
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(json.dumps(recorded, indent=2) + "\n")
        files.append(target)
        result = target
    try:
        files += write_report(result, out or result.parent)
    except (ValueError, KeyError) as exc:
        raise fail(str(exc)) from None
    for f in files:
        print(f"wrote {f}")


def given_value(opts: list[str], argv: list[str]) -> str | None:
    """The value the command line gave option ``opts`` last (``--opt V`` or ``--opt=V``), for
    a parser's range error, which names the option and the range but not the value."""
    value = None
    for i, arg in enumerate(argv):
        for opt in opts:
            if arg == opt and i + 1 < len(argv):
                value = argv[i + 1]
            elif arg.startswith(f"{opt}="):
                value = arg[len(opt) + 1 :]
    return value


def reflow_help(*apps: typer.Typer) -> None:
    """Each command's help from its docstring, a paragraph a line: typer's rich help keeps the
    line breaks inside a paragraph, so a docstring wrapped at the source's width broke again at
    a terminal's (``ateams report --help`` at 80 columns: "... it first" alone on a line)."""
    for a in apps:
        for c in a.registered_commands:
            if c.help is None and c.callback is not None and c.callback.__doc__:
                paragraphs = inspect.cleandoc(c.callback.__doc__).split("\n\n")
                c.help = "\n\n".join(" ".join(p.split()) for p in paragraphs)


reflow_help(app, scenarios_app)


def main() -> None:
    """The ``ateams`` command. A usage error (a bad option value, an unknown option) is one
    line on stderr with exit 2, like every other bad input, instead of a framed box."""
    try:
        code = app(prog_name="ateams", standalone_mode=False)
    except typer.Abort:
        print("Aborted!", file=sys.stderr)
        sys.exit(1)
    except Exception as exc:
        show, exit_code = getattr(exc, "format_message", None), getattr(exc, "exit_code", None)
        if show is None or not isinstance(exit_code, int):  # not a usage error of the parser
            raise
        if type(exc).__name__ == "NoArgsIsHelpError":  # ``ateams`` alone: its help, as it was
            exc.show()
        else:
            ctx = getattr(exc, "ctx", None)
            where = f"ateams {ctx.command_path.removeprefix('ateams').strip()}".strip() if ctx else "ateams"
            param = getattr(exc, "param", None)
            given = given_value(getattr(param, "opts", []), sys.argv[1:])
            got = f" (got {given})" if given is not None else ""
            print(f"ateams: error: {show()}{got} (see {where} --help)", file=sys.stderr)
        sys.exit(exit_code)
    except KeyboardInterrupt:
        sys.exit(130)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
