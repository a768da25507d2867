"""The CLI through a subprocess, as a user runs it."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ATEAMS = [shutil.which("ateams") or str(Path(sys.executable).with_name("ateams"))]
PLAN = "4.99,11.65,14.70,4.02,20,20,1"


def run(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([*ATEAMS, *args], capture_output=True, text=True, timeout=timeout)


def test_evaluate_prints_table_and_writes_json(tmp_path: Path) -> None:
    out = tmp_path / "ev.json"
    r = run("evaluate", "--scenario", "scenario1", "--params", PLAN, "--budget", "10", "--json", str(out))
    assert r.returncode == 0, r.stderr
    for label in ("objective (gap T_UGV - T_UAV)", "UGV energy", "UAV recharges on the UGV", "dropped"):
        assert label in r.stdout
    ev = json.loads(out.read_text())
    for field in ("scenario", "params", "feasible", "reasons", "objective_min", "total_time_min", "dropped"):
        assert field in ev
    assert set(ev["ugv"]) >= {"travel_time_min", "energy_mj", "targets_visited", "targets", "stops"}
    assert set(ev["uav"]) >= {
        "travel_time_min",
        "energy_kj",
        "recharges_on_ugv",
        "recharges_at_depots",
        "targets_visited",
        "targets",
        "route",
    }
    node = ev["uav"]["route"][0]
    assert set(node) == {"kind", "id", "x_km", "y_km", "arrive_min", "depart_min", "rode", "energy_used_kj"}
    assert ev["scenario"] == "scenario1" and len(ev["params"]) == 7 and ev["feasible"] is True
    # The canonical params are accepted as input as they are.
    again = run("evaluate", "--params", ",".join(str(v) for v in ev["params"]), "--time-limit", "0.2")
    assert again.returncode == 0, again.stderr


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (
            ["evaluate", "--params", "4.99,11.65,14.70,4.02,60,20,1"],
            "w1 = 60 min is outside the wait range [2, 50]",
        ),
        (["evaluate", "--params", "4.99,11.65"], "expected 7 comma-separated numbers"),
        (["evaluate", "--params", "a,11.65,14.70,4.02,20,20,1"], "s1x = 'a' is not a number"),
        (["evaluate", "--scenario", "nope", "--params", PLAN], "unknown scenario 'nope'"),
        (["evaluate", "--params", PLAN, "--time-limit", "1", "--budget", "3"], "not both"),
        (["evaluate", "--params", PLAN, "--budget", "0"], "solver setting budget"),
        (["scenarios", "show", "nope"], "unknown scenario 'nope'"),
        (["run", "--lockstep", "--resume", "--out", "/nonexistent"], "a --lockstep run starts afresh"),
    ],
)
def test_bad_input_one_line_exit_2(args: list[str], needle: str) -> None:
    r = run(*args)
    assert r.returncode == 2
    assert needle in r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["run", "--run", "a#b"], "run id 'a#b': use 1-64 letters"),
        (["worker", "--run", "a/b"], "run id 'a/b': use 1-64 letters"),
        (["run", "--workers", "0"], "'--workers'"),
        (["run", "--max-evals", "0"], "'--max-evals': Input should be greater than or equal to 1 (got 0)"),
        (["run", "--workers=0"], "(got 0)"),
        (["run", "--evaluator", "bogus"], "unknown evaluator 'bogus': use inner or sleep:SECONDS"),
        (["worker", "--run", "x", "--evaluator", "sleep:-1"], "unknown evaluator 'sleep:-1'"),
        (["run", "--seed", "-1"], "'--seed': Input should be greater than or equal to 0 (got -1)"),
        (["agent", "ga", "--run", "x", "--seed", "-1"], "'--seed'"),
        (["store", "--db", "/nonexistent/never.db", "--run", "x", "--connect", "bogus"], "endpoint 'bogus'"),
        (["run", "--population-size", "0"], "population_size: Input should be greater than or equal to 2"),
        (["run", "--patient-kinds", "sweep,swep"], "unknown agent kind 'swep' in patient kinds"),
        (
            ["run", "--patient-kinds", ""],
            "patient kinds '': give agent kinds, comma-separated, or none alone",
        ),
        (["run", "--patient-kinds", "none,sweep"], "or none alone"),
        (["store", "--db", "x.db", "--run", "x", "--patient-kinds", "gaa"], "unknown agent kind 'gaa'"),
        (["run", "--listen", "garbage", "--out", "/nonexistent/never"], "endpoint 'garbage'"),
    ],
)
def test_bad_run_settings_are_refused_before_anything_starts(args: list[str], needle: str) -> None:
    """A run id becomes a key chunk and a run needs a worker and a population: each is refused
    at the prompt (exit 2, no traceback) rather than by the store after the processes started."""
    r = run(*args)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    (line,) = r.stderr.strip().splitlines()  # one line, not a framed box
    assert line.startswith("ateams: error: ") and needle in line


def test_patient_kinds_reach_the_runs_settings_and_its_stop_reason(tmp_path: Path) -> None:
    """--patient-kinds none counts every evaluation toward convergence: recorded in the run's
    settings, and the stop reason names no uncounted kind; by default the sweep's are not
    counted."""
    from population_store.sqlite_store import SqliteStore

    common = ["run", "--lockstep", "--scenario", "scenario3", "--budget", "5", "--population-size", "4"]
    r = run(
        *common,
        "--rounds",
        "1",
        "--patient-kinds",
        "none",
        "--max-evals",
        "300",
        "--out",
        str(tmp_path / "a"),
    )
    assert r.returncode == 0, r.stderr
    assert SqliteStore.read_config(tmp_path / "a" / "store.sqlite").patient_kinds == []
    reason = json.loads((tmp_path / "a" / "result.json").read_text())["stop_reason"]
    assert (
        reason.startswith("converged: no improvement in 1 rounds of 4 evaluations")
        and "counting" not in reason
    )
    r = run(*common, "--max-evals", "2", "--out", str(tmp_path / "b"))
    assert r.returncode == 0, r.stderr
    assert SqliteStore.read_config(tmp_path / "b" / "store.sqlite").patient_kinds == ["sweep"]


def test_an_output_that_cannot_be_written_is_one_line() -> None:
    """(evaluate's --json and --plot: ``test_evaluates_output_files_are_checked_before_the_solve``.)"""
    args = ["run", "--max-evals", "5", "--out", "/proc/nope"]
    r = run(*args)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [f"ateams: error: {args[-1]}: No such file or directory"]


def test_bad_scenario_file_one_line(tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text('name = "x"\n[roads]\nhome = [[0, 0]]\n')
    r = run("evaluate", "--scenario", str(p), "--params", PLAN)
    assert r.returncode == 2 and "field roads.home" in r.stderr and "Traceback" not in r.stderr


def test_scenarios_list_and_show_json() -> None:
    r = run("scenarios")
    assert r.returncode == 0
    for name in ("scenario1", "scenario2", "scenario3"):
        assert name in r.stdout
    shown = run("scenarios", "show", "scenario3", "--json")
    assert shown.returncode == 0
    data = json.loads(shown.stdout)
    assert data["name"] == "scenario3" and data["stop1"] == {"branch": "b1", "orders": [0, 1]}


def test_every_command_has_help_with_an_example() -> None:
    commands = [
        "evaluate",
        "run",
        "baseline",
        "router",
        "store",
        "worker",
        "agent",
        "watch",
        "report",
        "launch",
        "certs",
    ]
    for cmd in (*([c] for c in commands), ["scenarios"], ["scenarios", "show"]):
        r = run(*cmd, "--help")
        assert r.returncode == 0 and "Example: ateams" in r.stdout, cmd


def test_a_commands_help_is_wrapped_to_the_terminal_not_to_its_source() -> None:
    """A docstring's paragraph wrapped at the source's width broke again at 80 columns, leaving
    half-empty lines ("..., it first" alone); reflowed, every line of it but its last is filled."""
    r = subprocess.run(
        [*ATEAMS, "report", "--help"], capture_output=True, text=True, env={**os.environ, "COLUMNS": "80"}
    )
    lines = [ln.strip() for ln in r.stdout.splitlines()]
    start = next(i for i, ln in enumerate(lines) if ln.startswith("Given a store's database"))
    paragraph = lines[start : lines.index("", start)]
    assert len(paragraph) >= 3 and all(len(ln) >= 70 for ln in paragraph[:-1]), paragraph
    assert " ".join(paragraph).startswith(
        "Given a store's database (a run started with ateams store, even one"
    )


def test_run_refuses_to_overwrite_a_recorded_run(tmp_path: Path) -> None:
    from population_store.protocol import RunConfig
    from population_store.sqlite_store import SqliteStore

    SqliteStore(tmp_path / "store.sqlite", RunConfig(run="old", scenario={"name": "x"})).close()
    r = run("run", "--out", str(tmp_path))
    assert r.returncode == 2 and "already holds a run: continue it with --resume" in r.stderr
    assert SqliteStore.read_config(tmp_path / "store.sqlite").run == "old"


def test_resume_refuses_a_baseline_run_and_says_what_it_ignores(tmp_path: Path) -> None:
    """A baseline's run resumed as an A-Team (with its million rounds) never converged: refused.
    An A-Team run resumes with its recorded settings, and the options given anyway are named."""
    from population_store.protocol import RunConfig
    from population_store.sqlite_store import SqliteStore
    from scenarios import load_scenario

    base, team = tmp_path / "base", tmp_path / "team"
    for out, kind, cfg in (
        (base, "baseline", RunConfig(run="b", scenario={"name": "x"}, rounds=10**6)),
        (tmp_path / "early", None, RunConfig(run="e", scenario={"name": "x"}, method="baseline")),
        (team, "ga", RunConfig(run="t", scenario=load_scenario("scenario1").model_dump(), max_evals=1)),
    ):
        out.mkdir()
        s = SqliteStore(out / "store.sqlite", cfg)
        if kind:  # else a baseline stopped before it asked for anything: no agent recorded
            s.submit(f"{kind}-1", kind, [])
        s.close()
    for folder in (base, tmp_path / "early"):
        r = run("run", "--resume", "--out", str(folder))
        assert r.returncode == 2 and "holds a GA baseline run (ateams baseline), which does not" in r.stderr
    r = run(
        "run",
        "--resume",
        "--out",
        str(team),
        "--seed",
        "9",
        "--population-size",
        "10",
        "--rounds",
        "5",
        "--run",
        "other",
        "--evaluator",
        "sleep:0",
    )
    assert r.returncode == 0, r.stderr
    ignored = "--run other (recorded: t); --seed 9 (recorded: 0); --population-size 10 (recorded: 30)\n"
    assert "--resume keeps the recorded run's settings; ignored: " + ignored in r.stderr  # not --rounds 5
    assert "--resume keeps the recorded run's limits: --max-evals 1\n" in r.stderr  # kept, not given
    assert json.loads((team / "result.json").read_text())["run"] == "t"


def test_baseline_runs_its_generations_and_writes_the_same_result(tmp_path: Path) -> None:
    out = tmp_path / "b"
    r = run(
        "baseline",
        "--evaluator",
        "sleep:0.05",
        "--population-size",
        "6",
        "--generations",
        "3",
        "--workers",
        "2",
        "--out",
        str(out),
        timeout=180,
    )
    assert r.returncode == 0, r.stdout[-1500:] + r.stderr[-1500:]
    result = json.loads((out / "result.json").read_text())
    assert result["stop_reason"] == "baseline: 3 generations of 6"
    assert [a["kind"] for a in result["agents"].values()] == ["baseline"]
    (agent,) = result["agents"].values()
    assert agent["evaluations_asked"] == 18 and result["evaluations"] <= 18
    assert result["history"] and result["population"] and result["scenario"]["name"] == "scenario1"


def test_report_on_a_file_that_is_not_a_result_says_so(tmp_path: Path) -> None:
    for name, data in (("bin.json", b"\xf8\x00\x01"), ("text.json", b"nope"), ("other.json", b'{"a": 1}')):
        (tmp_path / name).write_bytes(data)
        r = run("report", str(tmp_path / name))
        assert r.returncode == 2 and "Traceback" not in r.stderr
        assert f"{tmp_path / name}: not a result.json of ateams run" in r.stderr


def test_launch_of_a_team_file_that_starts_nothing_says_so(tmp_path: Path) -> None:
    team = tmp_path / "team.toml"
    team.write_text('[bus]\nconnect = ["tcp/127.0.0.1:9"]\n[run]\nid = "x"\n')
    r = run("launch", str(team), timeout=60)
    assert r.returncode == 2 and r.stderr.strip() == (
        f"ateams: error: {team}: starts nothing: give a [router], a [store], workers or [agents]"
    )


def test_launch_with_a_log_folder_it_cannot_make_is_one_line(tmp_path: Path) -> None:
    team = tmp_path / "team.toml"
    team.write_text('workers = 1\n[run]\nid = "x"\n')
    r = run("launch", str(team), "--logs", "/proc/nope")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == ["ateams: error: /proc/nope: No such file or directory"]


def test_a_store_database_it_cannot_use_is_one_line_and_left_as_it_was(tmp_path: Path) -> None:
    """A folder, a folder it cannot make, a file that is not SQLite and another program's
    database: each refused with the path named (sqlite3's errors were tracebacks, and another program's
    database had the store's tables written into it)."""
    import sqlite3

    garbage = tmp_path / "garbage.db"
    garbage.write_text("not a database\n")
    foreign = tmp_path / "foreign.db"
    with sqlite3.connect(foreign) as db:
        db.execute("CREATE TABLE accounts (id INTEGER)")
    cases = {  # --db: (the path the error names, what it says)
        Path("/proc/nope/x.db"): (Path("/proc/nope"), "No such file or directory"),  # cannot make
        tmp_path: (tmp_path, "is a folder, not a database file"),
        garbage: (garbage, "not a store's database (file is not a database)"),
        foreign: (foreign, "not a store's database: it holds other tables (accounts)"),
    }
    for path, (named, needle) in cases.items():
        r = run("store", "--db", str(path), "--run", "x", "--connect", "tcp/127.0.0.1:9")
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        (line,) = r.stderr.strip().splitlines()
        assert line.startswith(f"ateams: error: {named}: ") and needle in line
    with sqlite3.connect(foreign) as db:
        assert [n for (n,) in db.execute("SELECT name FROM sqlite_master")] == ["accounts"]
    assert garbage.read_text() == "not a database\n"


def test_a_process_that_finds_no_router_exits_75_and_bad_input_exits_2() -> None:
    """Two failures a supervisor must tell apart (``ateams launch``, the systemd units): no
    router to reach (a hub not up yet) is worth another try, exit 75; a bad option fails the
    same way every time, exit 2. Each is one line."""
    import os

    from tests.helpers import free_port

    nowhere = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    env = {**os.environ, "ATEAMS_CONNECT_S": "0.5"}
    cmd = [*ATEAMS, "worker", "--run", "x", "--connect", nowhere]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 75, r.stderr
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith("ateams: error: ") and "cannot reach a zenoh router" in line
    bad = subprocess.run([*cmd, "--evaluator", "nope"], capture_output=True, text=True, env=env, timeout=60)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and "nope" in bad.stderr


def test_evaluates_output_files_are_checked_before_the_solve(tmp_path: Path) -> None:
    """A --plot of a type matplotlib cannot write came as a traceback after the solve, and a
    --json into a missing folder failed after the table: each is now one line before anything
    is solved (no table on stdout); a --plot without a type is a PNG, named as written."""
    cases = {
        ("--plot", str(tmp_path / "x.txt")): "a picture is .png, ",  # then matplotlib's types
        ("--json", str(tmp_path / "no" / "x.json")): f"no folder {tmp_path / 'no'}",
        ("--plot", str(tmp_path)): "is a folder, not a file",
    }
    for args, needle in cases.items():
        r = run("evaluate", "--params", PLAN, "--budget", "5", *args)
        assert r.returncode == 2 and r.stdout == "", r.stdout + r.stderr
        (line,) = r.stderr.strip().splitlines()
        assert line.startswith(f"ateams: error: {args[0]} ") and needle in line
    r = run("evaluate", "--params", PLAN, "--budget", "5", "--plot", str(tmp_path / "map"))
    assert r.returncode == 0 and f"wrote {tmp_path / 'map.png'}" in r.stderr
    assert (tmp_path / "map.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    r = run("evaluate", "--params", PLAN, "--budget", "5", "--plot", str(tmp_path / "map.JPG"))
    assert r.returncode == 0 and (tmp_path / "map.JPG").read_bytes()[:2] == b"\xff\xd8"  # any type it writes


def test_a_store_resuming_a_run_names_the_settings_it_ignores(tmp_path: Path) -> None:
    """A store on a database that holds its run keeps the recorded settings; the ones its
    command line gives otherwise are named with both values (they were ignored silently), and
    a command line that decides what the recorded run's did says nothing (the same kinds in
    another order, the same budget). A foreign database still gets the store's own error."""
    import os
    import sqlite3

    from agents.run import run_config
    from population_store.sqlite_store import SqliteStore
    from tests.helpers import free_port

    db = tmp_path / "run.sqlite"
    SqliteStore(db, run_config("x", "scenario2", rounds=5, patient_kinds=["sweep", "nm"])).close()
    env = {**os.environ, "ATEAMS_CONNECT_S": "0.5"}
    bus = ["--run", "x", "--connect", f"tcp/127.0.0.1:{free_port()}"]

    def warnings(*args: str, on: Path = db) -> list[str]:
        cmd = [*ATEAMS, "store", "--db", str(on), *bus, *args]
        r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=60)
        assert r.returncode == 75, r.stderr  # then no router: the settings are read before
        return [line for line in r.stderr.splitlines() if "ateams.store WARNING" in line]

    (line,) = warnings("--scenario", "scenario2", "--rounds", "7", "--patient-kinds", "none", "--budget", "9")
    assert f"{db} holds run x: resumed with its recorded settings; ignored: " in line
    assert line.split("ignored: ")[1].split("; ") == [
        "--budget 9 (recorded: budget 30)",
        "--rounds 7 (recorded: 5)",
        "--patient-kinds none (recorded: sweep,nm)",
    ]
    (line,) = warnings("--time-limit", "0.2", "--max-minutes", "1", "--scenario", "scenario2")
    assert line.endswith(
        "ignored: --max-minutes 1.0 (recorded: unset); --time-limit 0.2 (recorded: budget 30)"
    )
    same = ("--scenario", "scenario2", "--rounds", "5", "--seed", "0", "--patient-kinds", "nm,sweep")
    assert warnings(*same, "--budget", "30") == []
    (line,) = warnings("--scenario", "scenario1")
    assert line.endswith("ignored: --scenario scenario1 (recorded: scenario2)")
    edited = tmp_path / "s2.toml"  # scenario 2 under its own name, solved with other settings
    edited.write_text(
        ((Path(__file__).parents[1] / "scenarios/data/scenario2.toml").read_text())
        + "\n[solver]\ncopies = 4\n"
    )
    (line,) = warnings("--scenario", str(edited))
    assert line.endswith(f"ignored: --scenario {edited} (recorded: scenario2, its contents differ)")
    edited.write_text(edited.read_text().replace("copies = 4", "budget = 9"))  # its budget alone
    (line,) = warnings("--scenario", str(edited))  # as a run created with --budget, resumed without
    assert line.endswith(f"ignored: --scenario {edited} (recorded: scenario2 with budget 30)")

    limited = tmp_path / "limited.sqlite"  # a run with a limit, resumed by a team file without it
    SqliteStore(limited, run_config("x", "scenario2", max_evals=500, max_minutes=9.5)).close()

    def limits(*args: str) -> list[str]:
        cmd = [*ATEAMS, "store", "--db", str(limited), *bus, *args]
        r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=60)
        assert r.returncode == 75, r.stderr
        return [line.split(" INFO ", 1)[1] for line in r.stderr.splitlines() if "its recorded limits" in line]

    assert limits() == [
        f"{limited} holds run x: resumed with its recorded limits: --max-evals 500; --max-minutes 9.5"
    ]
    assert limits("--max-evals", "500") == [
        f"{limited} holds run x: resumed with its recorded limits: --max-minutes 9.5"
    ]
    assert limits("--max-evals", "500", "--max-minutes", "9.5") == []
    assert warnings() == []  # a limit kept is said, not warned about

    foreign = tmp_path / "foreign.db"  # a table named as the store's, and another program's
    with sqlite3.connect(foreign) as con:
        con.execute("CREATE TABLE meta (k TEXT, v TEXT)")
        con.execute("INSERT INTO meta VALUES ('config', 'not json')")
        con.execute("CREATE TABLE other (id INTEGER)")
    r = subprocess.run(
        [*ATEAMS, "store", "--db", str(foreign), *bus], capture_output=True, text=True, env=env
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.strip().splitlines() == [
        f"ateams: error: {foreign}: not a store's database: it holds other tables (other)"
    ]


def test_the_fault_tests_evaluators_are_refused_outside_the_tests() -> None:
    """``die`` kills its solver on every plan: a typo away from a user's worker, so it and
    ``raise`` are refused unless $ATEAMS_TEST_EVALUATORS=1 (the test suite sets it)."""
    import os

    env = {k: v for k, v in os.environ.items() if k != "ATEAMS_TEST_EVALUATORS"}
    for spec in ("die", "raise"):
        cmd = [*ATEAMS, "worker", "--run", "x", "--evaluator", spec]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=60, env=env)
        assert r.returncode == 2 and f"unknown evaluator {spec!r}: use inner or sleep:SECONDS" in r.stderr


def test_a_worker_whose_solver_refuses_the_runs_scenario_exits_2_in_one_line(monkeypatch, capsys) -> None:
    """A run's scenario this worker's release cannot read (the store, of the run's release, took
    it): its solver process refuses it at start (``test_solver_process``), and the command says
    so in one line and exits 2, which the systemd unit does not restart on. Only the CLI's
    mapping is tested here; run_worker is the stand-in."""
    import typer

    import agents.worker
    from agents.cli.main import worker_cmd
    from agents.solver_process import SolverRefused

    def refusing(*_args: object, **_kw: object) -> int:
        raise SolverRefused("the solver process could not start: ValidationError: field roads")

    monkeypatch.setattr(agents.worker, "run_worker", refusing)
    with pytest.raises(typer.Exit) as exit_:
        worker_cmd(run="x", connect=[], listen=[], config=None, evaluator="inner")
    assert exit_.value.exit_code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["ateams: error: the solver process could not start: ValidationError: field roads"]
