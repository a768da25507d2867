"""A team's processes forked from its zygote: each the command it would have been as a new
interpreter (log, environment, session, exit codes, signals), none left behind, and new
interpreters again when the zygote cannot fork."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
from pathlib import Path

import pytest

from agents.run import Team
from agents.zygote import Forked
from tests.helpers import free_port, start_sleep_run, wait_for


def test_a_forked_child_runs_its_command_in_its_own_session_log_and_environment(tmp_path: Path) -> None:
    team = Team(log_dir=tmp_path, env={"ATEAMS_CONNECT_S": "soon"})
    try:
        help_ = team.start("help", ["--help"])
        bad = team.start(
            "bad", ["store", "--db", str(tmp_path / "x.db"), "--connect", "tcp/127.0.0.1:9", "--run", "r"]
        )
        router = team.start("router", ["router", "--listen", f"tcp/127.0.0.1:{free_port()}"])
        assert all(isinstance(p, Forked) for p in (help_, bad, router)), "not forked: nothing was tested"
        assert help_.wait(30) == 0 and "Usage:" in (tmp_path / "help.log").read_text()
        # The team's environment reached the child: the store read the bad value and said so.
        assert bad.wait(30) == 2
        assert "ATEAMS_CONNECT_S='soon'" in (tmp_path / "bad.log").read_text()
        wait_for(
            lambda: "listening" in (tmp_path / "router.log").read_text().lower(), 30, "the router to listen"
        )
        assert router.poll() is None
        assert os.getsid(router.pid) == router.pid  # a session of its own: no Ctrl-C of the terminal's
        assert {router.pid, help_.pid, bad.pid}.isdisjoint({os.getpid(), team.zygote.process.pid})
        router.send_signal(signal.SIGTERM)
        assert router.wait(30) == 143  # the router's own SIGTERM handling, as a new interpreter's
        with pytest.raises(subprocess.TimeoutExpired):
            team.start("sleeper", ["router", "--listen", f"tcp/127.0.0.1:{free_port()}"]).wait(0.2)
    finally:
        team.stop()
    assert team.procs[-1][1].returncode == 143
    assert team.zygote is None


def test_a_zygote_left_with_a_thread_refuses_and_the_team_starts_interpreters(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """OpenBLAS told to use four threads starts a pool when numpy is imported: the zygote does
    not fork from a process with threads, and the team's children are new interpreters."""
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "4")
    team = Team(log_dir=tmp_path)
    with caplog.at_level(logging.WARNING, logger="ateams.run"):
        try:
            p = team.start("help", ["--help"])
            assert isinstance(p, subprocess.Popen)
            assert p.wait(30) == 0 and "Usage:" in (tmp_path / "help.log").read_text()
        finally:
            team.stop()
    assert any("threads after its imports" in r.getMessage() for r in caplog.records)


def test_a_killed_zygote_takes_its_children_and_the_team_still_stops(tmp_path: Path, caplog) -> None:
    team = Team(log_dir=tmp_path)
    try:
        router = team.start("router", ["router", "--listen", f"tcp/127.0.0.1:{free_port()}"])
        assert isinstance(router, Forked)
        assert team.zygote is not None
        team.zygote.process.kill()
        with caplog.at_level(logging.WARNING, logger="ateams.zygote"):
            assert router.wait(30) == 1  # its own code was never told
        wait_for(lambda: not _alive(router.pid), 30, "the router to die with its zygote")
        assert any("exit code is lost" in r.getMessage() for r in caplog.records)
    finally:
        team.stop()


def test_a_run_killed_9_leaves_no_process_behind(tmp_path: Path) -> None:
    """kill -9 of ``ateams run``: its zygote dies with it, and every process the zygote forked
    with the zygote (each PR_SET_PDEATHSIG), the workers' solver processes with their workers."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run = start_sleep_run(endpoint, "itest-kill9", tmp_path / "out", 10**6, start_new_session=True)
    try:
        team = wait_for(
            lambda: _descendants(run.pid) if len(_descendants(run.pid)) >= 13 else None, 60, "the team"
        )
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
