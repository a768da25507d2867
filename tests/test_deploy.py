"""Deployment: TLS with authentication, team files on stand-in machines, the launcher."""

from __future__ import annotations

import json
import signal
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh

from tests.helpers import ATEAMS, free_port, wait_for


def _json5(path: Path, data: dict) -> Path:
    path.write_text(json.dumps(data, indent=2))  # JSON is JSON5
    return path


def _tls_configs(tmp: Path, port: int, password: str) -> tuple[Path, Path, Path]:
    certs = tmp / "certs"
    r = subprocess.run([*ATEAMS, "certs", str(certs), "--password", password], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    router = _json5(
        tmp / "router.json5",
        {
            "mode": "router",
            "listen": {"endpoints": [f"tls/localhost:{port}"]},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {
                "link": {
                    "tls": {
                        "listen_private_key": str(certs / "server.key"),
                        "listen_certificate": str(certs / "server.pem"),
                    }
                },
                "auth": {"usrpwd": {"dictionary_file": str(certs / "users.txt")}},
            },
        },
    )
    client = _json5(
        tmp / "client.json5",
        {
            "mode": "client",
            "connect": {"endpoints": [f"tls/localhost:{port}"]},
            "listen": {"endpoints": []},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {
                "link": {"tls": {"root_ca_certificate": str(certs / "ca.pem")}},
                "auth": {"usrpwd": {"user": "ateams", "password": password}},
            },
        },
    )
    return router, client, certs


def _connects(client_conf: Path, **override: object) -> bool:
    conf = zenoh.Config.from_file(str(client_conf))
    for key, value in override.items():
        conf.insert_json5(key.replace("__", "/"), json.dumps(value))
    try:
        with zenoh.open(conf):
            return True
    except zenoh.ZError:
        return False


def test_secured_router_refuses_strangers_and_a_run_completes_over_tls(tmp_path: Path) -> None:
    """A wrong password, none, a client without the CA, plain TCP: each refused, and each
    refusal in the router's log; then a run over TLS completes."""
    port = free_port()
    router_conf, client_conf, _ = _tls_configs(tmp_path, port, "right-pass")
    team = tmp_path / "team.toml"
    team.write_text(f"""
workers = 2
evaluator = "sleep:0.05"
[bus]
config = "{client_conf}"
[router]
config = "{router_conf}"
[store]
db = "{tmp_path / "tls.sqlite"}"
[run]
id = "itest-tls"
population_size = 8
max_evals = 40
rounds = 1000
[agents]
constructor = 1
ga = 1
destroyer = 1
""")
    launch = subprocess.Popen(
        [*ATEAMS, "launch", str(team), "--logs", str(tmp_path / "logs")],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        wait_for(lambda: _connects(client_conf), 30, "the TLS router to accept the right credentials")
        assert not _connects(client_conf, transport__auth__usrpwd__password="wrong")
        assert not _connects(client_conf, transport__auth__usrpwd={})
        assert not _connects(client_conf, transport__link__tls={})  # no CA: the server is not trusted
        assert not _connects(client_conf, connect__endpoints=[f"tcp/127.0.0.1:{port}"])  # plain TCP
        out, _ = launch.communicate(timeout=180)
    finally:
        if launch.poll() is None:
            launch.send_signal(signal.SIGINT)
            launch.wait(30)
    assert launch.returncode == 0, out[-2000:]
    assert "every process is done" in out
    db = sqlite3.connect(tmp_path / "tls.sqlite")
    assert _stop_reason(db).startswith("max_evals")
    assert db.execute("SELECT count(*) FROM archive").fetchone()[0] >= 40
    kinds = {k for (k,) in db.execute("SELECT kind FROM agents")}
    assert {"constructor", "ga", "destroyer"} <= kinds
    router_log = (tmp_path / "logs" / "router.log").read_text()  # each refusal, in zenoh's words
    for refused in ("Invalid password", "Expected extension", "fatal alert: UnknownCA", "InvalidContentType"):
        assert refused in router_log, router_log[-3000:]
    assert "Accepted TLS connection on 127.0.0.1:" in router_log and "\x1b[" not in router_log


def test_split_team_on_stand_in_machines(tmp_path: Path) -> None:
    """Hub on 127.0.0.2; a worker machine and an improver machine behind a router on 127.0.0.3."""
    hub_ep, edge_ep = f"tcp/127.0.0.2:{free_port()}", f"tcp/127.0.0.3:{free_port()}"
    files = {
        "hub": f"""
[bus]
connect = ["{hub_ep}"]
[router]
listen = ["{hub_ep}"]
[store]
db = "{tmp_path / "hub.sqlite"}"
[run]
id = "itest-split"
population_size = 8
max_evals = 120
rounds = 1000
[agents]
constructor = 1
ga = 1
destroyer = 1
""",
        "workers": f"""
workers = 2
evaluator = "sleep:0.05"
[bus]
connect = ["{edge_ep}"]
[router]
listen = ["{edge_ep}"]
connect = ["{hub_ep}"]
[run]
id = "itest-split"
""",
        "improvers": f"""
[bus]
connect = ["{edge_ep}"]
[run]
id = "itest-split"
[agents]
nm = 1
""",
    }
    procs = {}
    try:
        for name, text in files.items():
            (tmp_path / f"{name}.toml").write_text(text)
            procs[name] = subprocess.Popen(
                [*ATEAMS, "launch", str(tmp_path / f"{name}.toml")],
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
        outs = {name: p.communicate(timeout=240)[0] for name, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                p.wait(30)
    for name, p in procs.items():
        assert p.returncode == 0, f"{name}: {outs[name][-1500:]}"
    db = sqlite3.connect(tmp_path / "hub.sqlite")
    assert _stop_reason(db).startswith("max_evals")
    assert db.execute("SELECT count(*) FROM archive").fetchone()[0] >= 120
    nm_asked = db.execute("SELECT sum(asked) FROM agents WHERE kind = 'nm'").fetchone()[0]
    assert nm_asked and nm_asked > 0  # the improver machine's agent took part


def _one_machine_team(tmp: Path, ep: str, run: str, agents: str = "", settings: str = "") -> Path:
    """A team file of the whole team on one machine: a router on ``ep``, the store, a
    constructor (and ``agents``), one sleeping worker, a short back-off."""
    team = tmp / "team.toml"
    team.write_text(f"""
workers = 1
evaluator = "sleep:0.1"
[bus]
connect = ["{ep}"]
[router]
listen = ["{ep}"]
[store]
db = "{tmp / "l.sqlite"}"
[run]
id = "{run}"
{settings}[agents]
constructor = 1
{agents}[supervise]
backoff_s = 0.2
""")
    return team


def test_launcher_restarts_a_killed_worker_and_leaves_nothing_behind(tmp_path: Path) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    run = "itest-launch"
    team = _one_machine_team(tmp_path, ep, run, "ga = 1\n", "population_size = 8\n")
    log = tmp_path / "launch.log"
    launch = subprocess.Popen([*ATEAMS, "launch", str(team)], stdout=open(log, "w"), stderr=subprocess.STDOUT)  # noqa: SIM115
    try:
        first = wait_for(lambda: _pids(f"worker --evaluator sleep:0.1 --run {run}"), 30, "the worker")
        subprocess.run(["kill", "-9", str(first[0])], check=True)
        wait_for(
            lambda: "worker0 exited with -9; restarting" in log.read_text(), 30, "the launcher to notice"
        )
        second = wait_for(
            lambda: [p for p in _pids(f"worker --evaluator sleep:0.1 --run {run}") if p != first[0]],
            30,
            "a new worker",
        )
        assert second and "started worker0" in log.read_text() and "restart 1" in log.read_text()
        launch.send_signal(signal.SIGINT)
        assert launch.wait(30) == 0
    finally:
        if launch.poll() is None:
            launch.kill()
    assert _pids(f"--run {run}") == [] and _pids(f"router --listen {ep}") == []


def test_a_hub_whose_router_endpoint_is_taken_stops_at_once(tmp_path: Path) -> None:
    """A real launch whose router cannot bind (another program holds the port): the launcher
    says the router cannot run and stops the team, exit 2 (the router had exited 1 and been
    restarted with back-off, the others retrying the router that was not theirs)."""
    import socket

    run = "itest-taken"
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        ep = f"tcp/127.0.0.1:{held.getsockname()[1]}"
        team = _one_machine_team(tmp_path, ep, run)
        p = subprocess.run([*ATEAMS, "launch", str(team)], capture_output=True, text=True, timeout=120)
    out = p.stdout + p.stderr
    assert p.returncode == 2, out
    assert "router exited with 2 (bad input: see its log); not restarted" in out
    assert "stopping every process: the router cannot run" in out and "restarting" not in out
    assert _pids(f"--run {run}") == []


def _pids(pattern: str) -> list[int]:
    out = subprocess.run(["pgrep", "-f", pattern], capture_output=True, text=True).stdout
    return [int(p) for p in out.split()]


def _stop_reason(db: sqlite3.Connection) -> str:
    (state,) = db.execute("SELECT v FROM meta WHERE k = 'state'").fetchone()
    return json.loads(state)["stop_reason"] or ""


def _launch_stand_ins(specs: str, grace_s: float | None = None) -> tuple[int, str, float]:
    """The real launcher over stand-in processes (``specs``: lines of Supervised(name, [python
    code])), in a child Python: (its exit code, its output, seconds it took)."""
    grace = f"launcher.run_over_grace_s = {grace_s}" if grace_s is not None else ""
    script = f"""
import sys, time
from agents.launch import Launcher, Supervised
from agents.teamfile import TeamFile

class StandIns(Launcher):
    def command(self, s):
        return [sys.executable, "-c", s.args[0]]

team = TeamFile.model_validate({{"run": {{"id": "x"}}, "supervise": {{"backoff_s": 30}}}})
launcher = StandIns(team)
launcher.specs = [
{specs}
]
{grace}
t0 = time.monotonic()
code = launcher.run(poll_s=0.05)
print(f"took {{time.monotonic() - t0:.1f}} s")
sys.exit(code)
"""
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    return r.returncode, r.stdout + r.stderr, float(r.stdout.split("took ")[1].split()[0])


def test_a_team_files_agents_of_a_kind_are_numbered_where_the_store_is() -> None:
    """Two NMs of one run and seed drew the same numbers and built the same simplex (every plan
    of the second a duplicate): where the store is, the launcher numbers a kind's agents; on
    another machine (``deploy/improvers.toml``) it does not, so each draws numbers of its own
    rather than repeat the home machine's first."""
    from agents.launch import process_specs
    from agents.teamfile import TeamFile

    def instances(data: dict) -> list[list[str]]:
        specs = process_specs(TeamFile.model_validate(data))
        return [
            s.args[s.args.index("--instance") :][:2] if "--instance" in s.args else []
            for s in specs
            if s.args[0] == "agent" and s.args[1] == "nm"
        ]

    agents = {"nm": 2, "ga": 0, "compass": 0, "sweep": 0, "constructor": 0, "destroyer": 0}
    home = {"store": {"db": "x.sqlite"}, "run": {"id": "x"}, "agents": agents}
    assert instances(home) == [["--instance", "0"], ["--instance", "1"]]
    assert instances({"run": {"id": "x"}, "agents": agents}) == [[], []]


@pytest.mark.parametrize(("kinds", "flag"), [(None, "sweep"), (["nm", "sweep"], "nm,sweep"), ([], "none")])
def test_a_team_files_patient_kinds_reach_its_stores_command(kinds: list[str] | None, flag: str) -> None:
    """The store is the process that counts the rounds: it is started with the file's
    patient_kinds (``[]`` counts every evaluation, said ``none`` on its command line)."""
    from agents.launch import process_specs
    from agents.teamfile import TeamFile

    run = {"id": "x"} | ({} if kinds is None else {"patient_kinds": kinds})
    team = TeamFile.model_validate({"store": {"db": "x.sqlite"}, "run": run})
    (store,) = [s for s in process_specs(team) if s.name == "store"]
    i = store.args.index("--patient-kinds")
    assert store.args[i + 1] == flag


def test_the_launcher_does_not_restart_a_process_once_the_store_has_finished() -> None:
    """The store exits 0 when the run has stopped; a process that failed before that and waits
    out its back-off, or fails after it, is not started again against no store: the launcher
    ends at once; one that exits 2 (bad input) is not started again at all, one that found no
    router or store (75) is; one still running after the grace is stopped. The processes are
    stand-ins (a sleep that exits 0, exits 75, 3 and 2, a long sleep)."""
    code, out, took = _launch_stand_ins(
        """
    Supervised("store", ["import time; time.sleep(1.5)"]),
    Supervised("worker0", ["raise SystemExit(75)"]),
    Supervised("worker1", ["import time; time.sleep(3); raise SystemExit(3)"]),
    Supervised("worker2", ["raise SystemExit(2)"]),
    Supervised("agent", ["import time; time.sleep(60)"]),  # never reached the store: stopped
""",
        grace_s=4.0,
    )
    assert code == 2, out  # a process had bad input: said at the end too
    assert "worker0 exited with 75; restarting in 30 s" in out  # before the store finished
    assert "worker2 exited with 2 (bad input: see its log); not restarted" in out
    assert out.count("started worker2") == 1 and "worker2 not restarted: the run" not in out
    assert "store finished" in out and "worker0 not restarted: the run has stopped" in out
    assert "worker1 exited with 3 after the run stopped; not restarted" in out
    assert "the run is over: stopping what still runs (agent)" in out
    assert out.count("started worker0") == 1 and took < 20, out


def test_a_machine_without_the_store_takes_a_finished_process_for_the_run_over() -> None:
    """On a worker machine one worker finishing (exit 0: it heard the run stop) ends the run
    for the launcher: one in back-off (it had found no store, 75) is not started again, one
    still trying is stopped after the grace (they were restarted until Ctrl-C)."""
    code, out, took = _launch_stand_ins(
        """
    Supervised("worker0", ["import time; time.sleep(1)"]),
    Supervised("worker1", ["raise SystemExit(75)"]),
    Supervised("agent", ["import time; time.sleep(60)"]),
""",
        grace_s=2.0,
    )
    assert code == 0, out
    assert "worker1 exited with 75; restarting in 30 s" in out and "worker0 finished" in out
    assert "worker1 not restarted: the run has stopped" in out
    assert "the run is over: stopping what still runs (agent)" in out
    assert out.count("started worker1") == 1 and took < 20, out


def test_a_process_stopped_by_a_sigterm_is_left_stopped_and_is_not_the_run_over() -> None:
    """A worker that a SIGTERM from outside stopped (143) is not started again, and is not taken
    for the run's end: the one in back-off is dropped only once another has finished (0)."""
    code, out, took = _launch_stand_ins(
        """
    Supervised("worker0", ["raise SystemExit(143)"]),
    Supervised("worker1", ["raise SystemExit(75)"]),
    Supervised("agent", ["import time; time.sleep(3)"]),
""",
    )
    assert code == 0, out
    assert "worker0 was stopped by a SIGTERM (exit 143); not restarted" in out
    assert out.index("agent finished") < out.index("worker1 not restarted: the run has stopped"), out
    assert out.count("started worker0") == 1 and "every process is done" in out and took < 20, out


def test_a_store_with_bad_input_stops_the_launcher_and_is_no_finished_run() -> None:
    """A store that exits 2 (its database another run's, say) is not a run that has finished:
    a worker that then finds no store (75) was counted as late for a run over, and the launcher
    said every process was done and exited 0. It now stops everything and exits 2."""
    code, out, took = _launch_stand_ins(
        """
    Supervised("store", ["import time; time.sleep(0.5); raise SystemExit(2)"]),
    Supervised("worker0", ["raise SystemExit(75)"]),
    Supervised("worker1", ["import time; time.sleep(60)"]),
"""
    )
    assert code == 2, out
    assert "worker0 exited with 75; restarting in 30 s" in out
    assert "store exited with 2 (bad input: see its log); not restarted" in out
    assert "stopping every process: the store cannot run" in out and "run has stopped" not in out
    assert took < 20, out  # worker1 stopped, not waited for


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ('evaluator = "nope"\n[run]\nid = "x"\n', "field evaluator: unknown evaluator 'nope'"),
        ('[run]\nid = "x"\nseed = -1\n', "field run.seed: Input should be greater than or equal to 0"),
        ('[run]\nid = "a/b"\n', "field run.id: String should match pattern"),
        (
            '[store]\ndb = "new.sqlite"\n[run]\nid = "x"\nscenario = "nope"\n',
            "run.scenario: unknown scenario 'nope'",
        ),
        ('[bus]\nconnect = ["garbage"]\n[run]\nid = "x"\n', "field bus.connect: endpoint 'garbage'"),
        ('[router]\nlisten = ["127.0.0.1"]\n[run]\nid = "x"\n', "field router.listen: endpoint"),
        (
            'workers = "many"\n[run]\nid = "x"\n',
            "field workers: expected a number of workers 0-256 or \"cores\", got 'many'",
        ),
        (
            'workers = 300\n[run]\nid = "x"\n',
            'field workers: expected a number of workers 0-256 or "cores", got 300',
        ),
        ('[bus]\nconfig = "no.json5"\n[run]\nid = "x"\n', "zenoh config no.json5 does not exist"),
        (
            '[run]\nid = "x"\nmax_eval = 3\n',
            "unknown key [run] max_eval: did you mean max_evals? the keys are id, ",
        ),
        ('[run]\nid = "x"\npatient_kinds = ["swep"]\n', "unknown agent kind 'swep' in patient kinds"),
        ('[run]\nid = "x"\npatient_kinds = ["sweep,nm"]\n', "unknown agent kind 'sweep,nm'"),
        ('[run]\nid = "x"\npatient_kinds = ["none"]\n', "[] to count every evaluation"),
        (
            'worker = 2\n[run]\nid = "x"\n',
            "unknown key worker: did you mean workers? the keys are bus, router,",
        ),
    ],
)
def test_a_bad_team_file_is_one_clear_error(tmp_path: Path, text: str, needle: str) -> None:
    """Refused when read, before the launcher starts anything (a store that exits on a bad
    setting was restarted for ever)."""
    from agents.teamfile import TeamFileError, load_team_file

    p = tmp_path / "team.toml"
    p.write_text(text)
    with pytest.raises(TeamFileError, match=r"team\.toml: ") as err:
        load_team_file(p)
    assert needle in str(err.value)


def test_a_team_files_store_database_is_checked_when_it_is_read(tmp_path: Path) -> None:
    """A store that exits at once on its database (a folder, another run's) would be restarted
    for ever: refused when the file is read."""
    from agents.teamfile import TeamFileError, load_team_file
    from population_store.protocol import RunConfig
    from population_store.sqlite_store import SqliteStore

    SqliteStore(tmp_path / "old.sqlite", RunConfig(run="old", scenario={"name": "x"})).close()
    p = tmp_path / "team.toml"
    for db, needle in ((tmp_path, "is a folder"), (tmp_path / "old.sqlite", "holds run 'old', not 'x'")):
        p.write_text(f'[store]\ndb = "{db}"\n[run]\nid = "x"\n')
        with pytest.raises(TeamFileError, match=r"team\.toml: store\.db ") as err:
            load_team_file(p)
        assert needle in str(err.value)
    p.write_text(f'[store]\ndb = "{tmp_path / "old.sqlite"}"\n[run]\nid = "old"\n')
    assert load_team_file(p).store is not None  # its own run: resumed
    # Only the store loads the scenario: a workers' machine need not have the hub's file.
    p.write_text('workers = 1\n[run]\nid = "x"\nscenario = "hub/only.toml"\n')
    assert load_team_file(p).run.scenario == "hub/only.toml"


def test_a_team_file_that_is_a_folder_or_not_text_is_one_clear_error(tmp_path: Path) -> None:
    from agents.teamfile import TeamFileError, load_team_file

    with pytest.raises(TeamFileError, match="Is a directory"):
        load_team_file(tmp_path)
    p = tmp_path / "team.toml"
    p.write_bytes(b"\xff\xfe[run]\n")
    with pytest.raises(TeamFileError, match=r"team\.toml: not a text file"):
        load_team_file(p)


def test_a_zenoh_config_naming_a_missing_certificate_is_bad_input(tmp_path: Path) -> None:
    """deploy/tls/client.json5 run where its certificates are not: zenoh said so only as a
    failure to connect (exit 75, retried for ever by a supervisor); it is bad input, exit 2,
    with the key and the path named."""
    cfg = tmp_path / "client.json5"
    text = (Path(__file__).parents[1] / "deploy" / "tls" / "client.json5").read_text()
    cfg.write_text(text.replace("deploy/certs/ca.pem", str(tmp_path / "nowhere" / "ca.pem")))
    r = subprocess.run(
        [*ATEAMS, "worker", "--run", "x", "--config", str(cfg)], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip() == (
        f"ateams: error: zenoh config {cfg}: transport.link.tls.root_ca_certificate "
        f"{tmp_path / 'nowhere' / 'ca.pem'} does not exist"
    )
    # With the CA there, the shipped placeholder password: the router would refuse it, and the
    # client said only that it could not reach a router (75), retried for ever.
    (tmp_path / "ca.pem").write_text("a CA\n")
    cfg.write_text(text.replace("deploy/certs/ca.pem", str(tmp_path / "ca.pem")))
    r = subprocess.run(
        [*ATEAMS, "worker", "--run", "x", "--config", str(cfg)], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 2 and r.stderr.strip() == (
        f"ateams: error: zenoh config {cfg}: transport.auth.usrpwd.password is still CHANGE-ME: "
        "set the password `ateams certs` printed"
    )


def test_certs_refuses_to_replace_a_ca_without_force(tmp_path: Path) -> None:
    """A second `ateams certs` into the same folder made a new CA and password silently, and
    every machine given the old ones was then refused as if the hub were down."""
    certs = tmp_path / "certs"
    first = subprocess.run([*ATEAMS, "certs", str(certs)], capture_output=True, text=True, timeout=60)
    assert first.returncode == 0, first.stderr
    ca, users = (certs / "ca.pem").read_bytes(), (certs / "users.txt").read_bytes()
    again = subprocess.run([*ATEAMS, "certs", str(certs)], capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and again.stderr.strip() == (
        f"ateams: error: {certs / 'ca.pem'} exists: "
        "a new CA locks out every machine given the old one; use --force"
    )
    assert (certs / "ca.pem").read_bytes() == ca and (certs / "users.txt").read_bytes() == users
    forced = subprocess.run(
        [*ATEAMS, "certs", str(certs), "--force"], capture_output=True, text=True, timeout=60
    )
    assert forced.returncode == 0 and (certs / "ca.pem").read_bytes() != ca
