"""A team's processes forked from its zygote: each the command it would have been as a new
interpreter (title, log, environment, session, exit codes, signals), none left behind, and new
interpreters again when the zygote cannot fork or the environment has changed since it started."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
from pathlib import Path

import pytest

from agents.run import Team
from agents.zygote import LOST, Forked
from tests.helpers import free_port, start_sleep_run, wait_for


def _router(team: Team, name: str = "router") -> Forked | subprocess.Popen:
    return team.start(name, ["router", "--listen", f"tcp/127.0.0.1:{free_port()}"])


def test_a_forked_child_is_the_command_it_would_have_been(tmp_path: Path) -> None:
    team = Team(log_dir=tmp_path, env={"ATEAMS_CONNECT_S": "soon"})
    try:
        help_ = team.start("help", ["--help"])
        bad = team.start(
            "bad", ["store", "--db", str(tmp_path / "x.db"), "--connect", "tcp/127.0.0.1:9", "--run", "r"]
        )
        router, other = _router(team), _router(team, "other")
        assert all(isinstance(p, Forked) for p in (help_, bad, router, other)), (
            "not forked: nothing was tested"
        )
        assert help_.wait(30) == 0 and "Usage:" in (tmp_path / "help.log").read_text()
        # The team's environment reached the child: the store read the bad value and said so.
        assert bad.wait(30) == 2
        assert "ATEAMS_CONNECT_S='soon'" in (tmp_path / "bad.log").read_text()
        wait_for(lambda: "listening" in (tmp_path / "router.log").read_text(), 30, "the router to listen")
        assert router.poll() is None
        cmdline = Path(f"/proc/{router.pid}/cmdline").read_bytes().decode()
        assert "-m agents.cli.main router --listen tcp/127.0.0.1:" in cmdline  # what ps and pgrep -f see
        assert os.getsid(router.pid) == router.pid  # a session of its own: no Ctrl-C of the terminal's
        router.send_signal(signal.SIGTERM)
        assert router.wait(30) == 143  # the router's own SIGTERM handling, as a new interpreter's
        with pytest.raises(subprocess.TimeoutExpired):
            other.wait(0.2)
        other.kill()
        assert other.wait(30) == -signal.SIGKILL
        other.send_signal(signal.SIGTERM)  # an ended child's pid is not signalled again
    finally:
        team.stop()
    assert team.zygote is None


def test_a_forked_child_without_a_log_can_still_write(tmp_path: Path) -> None:
    """Its stdout is /dev/null open for writing: help printed to it does not fail the command."""
    team = Team()
    try:
        p = team.start("help", ["--help"])
        assert isinstance(p, Forked)
        assert p.wait(30) == 0
    finally:
        team.stop()


def test_a_log_that_cannot_be_opened_fails_the_start_as_a_new_interpreters_did(tmp_path: Path) -> None:
    for fork in (True, False):
        team = Team(log_dir=tmp_path / "missing", fork=fork)
        try:
            with pytest.raises(FileNotFoundError):
                team.start("help", ["--help"])
        finally:
            team.stop()


def test_new_interpreters_when_the_zygote_has_a_thread_or_the_environment_changed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """A zygote with a thread after its imports (here started by a sitecustomize, as numpy's
    BLAS pool is by OPENBLAS_NUM_THREADS) does not fork: the children are new interpreters, and
    the warning says why. Nor does one whose environment is no longer the team's."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(
        "import threading, time\nthreading.Thread(target=time.sleep, args=(600,), daemon=True).start()\n"
    )
    with monkeypatch.context() as m:
        m.setenv("PYTHONPATH", os.pathsep.join([str(site), *filter(None, [os.environ.get("PYTHONPATH")])]))
        team = Team(log_dir=tmp_path)
        with caplog.at_level(logging.WARNING, logger="ateams.run"):
            try:
                p = team.start("help", ["--help"])
                assert isinstance(p, subprocess.Popen)
                assert p.wait(30) == 0 and "Usage:" in (tmp_path / "help.log").read_text()
            finally:
                team.stop()
        assert any("2 threads after its imports" in r.getMessage() for r in caplog.records)

    team = Team(log_dir=tmp_path)
    try:
        team.prepare()
        monkeypatch.setenv("ATEAMS_TEST_SET_LATER", "1")
        p = team.start("later", ["--help"])
        assert isinstance(p, subprocess.Popen) and p.wait(30) == 0
    finally:
        team.stop()
    monkeypatch.setenv("ATEAMS_FORK", "0")
    team = Team(log_dir=tmp_path)
    try:
        assert isinstance(team.start("off", ["--help"]), subprocess.Popen)
    finally:
        team.stop()


def test_a_killed_zygote_takes_its_children_and_the_team_waits_for_their_end(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    team = Team(log_dir=tmp_path)
    try:
        router = _router(team)
        assert isinstance(router, Forked) and team.zygote is not None
        wait_for(lambda: "listening" in (tmp_path / "router.log").read_text(), 30, "the router to listen")
        team.zygote.process.kill()
        with caplog.at_level(logging.WARNING, logger="ateams.zygote"):
            assert router.wait(30) == LOST  # its own code was never told
        assert not _alive(router.pid)  # waited for by its pidfd: gone, not just given up on
        assert any("its exit code is lost" in r.getMessage() for r in caplog.records)
    finally:
        team.stop()


def test_a_run_killed_9_leaves_no_process_behind(tmp_path: Path) -> None:
    """kill -9 of ``ateams run``: its zygote dies with it, and every process the zygote forked
    with the zygote (each PR_SET_PDEATHSIG), the workers' solver processes with their workers."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run = start_sleep_run(endpoint, "itest-kill9", tmp_path / "out", 10**6, start_new_session=True)
    try:
        # router, store, 2 workers, their 2 solver processes, 6 agents and the zygote
        team = wait_for(lambda: d if len(d := _descendants(run.pid)) >= 13 else None, 60, "the team")
        run.kill()
        run.wait(10)
        wait_for(
            lambda: not any(_alive(p) for p in team), 30, f"every process of the team ({sorted(team)}) to end"
        )
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()


def _alive(pid: int) -> bool:
    """Running (a zombie is not: its parent has yet to reap it)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _descendants(pid: int) -> set[int]:
    """Every process under ``pid``, from /proc's parent links."""
    parents: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    parents[int(entry)] = int(f.read().rsplit(")", 1)[1].split()[1])
            except OSError:
                pass
    found, frontier = set(), {pid}
    while frontier:
        frontier = {c for c, p in parents.items() if p in frontier} - found
        found |= frontier
    return found


def test_a_team_whose_folder_was_deleted_still_starts_its_children(tmp_path: Path) -> None:
    """``os.getcwd()`` fails in a deleted folder; that is not the zygote lost (which ended the
    run): the child starts where the zygote is, as an exec'd child inherits the deleted one."""
    here, gone = os.getcwd(), tmp_path / "gone"
    gone.mkdir()
    team = Team(log_dir=tmp_path)
    try:
        os.chdir(gone)
        assert isinstance(team.start("first", ["--help"]), Forked)  # the zygote starts here
        gone.rmdir()
        p = team.start("help", ["--help"])
        assert isinstance(p, Forked) and p.wait(30) == 0
        assert "Usage:" in (tmp_path / "help.log").read_text()
    finally:
        os.chdir(here)
        team.stop()
