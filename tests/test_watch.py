"""`ateams watch`: a snapshot for scripts, and the live view under tmux, against a real run."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from population_store.bus import BusOptions, Keys, open_session, request
from population_store.protocol import Stats, StopReply, StopRequest, decode
from tests.helpers import ATEAMS, free_port, online, start_sleep_run, wait_for

ROLES = ("store", "worker", "constructor", "ga", "nm", "compass", "sweep", "destroyer")


def test_watch_once_and_live(tmp_path: Path) -> None:
    if shutil.which("tmux") is None:
        pytest.fail("tmux is needed for the live-view test (.ci/run installs it)")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run = "itest-watch"
    run_err = tmp_path / "run.err"
    with run_err.open("wb") as err:
        # A run longer than the test (the test stops it): one that ended on its own budget could
        # end under a loaded machine before the garbled sample below reached it.
        team = start_sleep_run(endpoint, run, tmp_path, 100000, stdout=subprocess.DEVNULL, stderr=err)
    session_name = f"watch{free_port()}"
    try:
        with open_session(BusOptions(connect=(endpoint,)), deadline_s=30) as s:
            stats: list[Stats] = []
            _sub = s.declare_subscriber(
                Keys(run).stats, lambda smp: stats.append(decode(smp.payload.to_bytes(), Stats))
            )
            wait_for(lambda: stats and stats[-1].evaluations >= 10, 60, "10 evaluations")
            # Every process online before the snapshot that lists them: with the sleep evaluator
            # ten evaluations can come before a slow agent's start. (The suite failed once in
            # this test, its detail not kept; of its assertions without a message, the roles'
            # is the one a slow start explains.)
            for role in ROLES:
                wait_for(lambda r=role: online(s, Keys(run), r), 30, f"{role} online")
        once = subprocess.run(
            [*ATEAMS, "watch", "--connect", endpoint, "--run", run, "--once"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert once.returncode == 0, once.stderr
        out = once.stdout
        assert f"run {run}" in out and "best " in out and "population (best" in out
        assert "│  1 │" in out  # the first population row
        for role in ROLES:
            assert role in out
        assert " watch       │     1 │" in out, out  # itself, once (its own token came twice)
        # Into a file (not a terminal): progress lines, then the whole view once the run stops
        # (rich's live view printed only its last frame there, 80 columns, every number cut).
        logged = (tmp_path / "watch.log").open("w")
        to_file = subprocess.Popen(
            [*ATEAMS, "watch", "--connect", endpoint, "--run", run], stdout=logged, stderr=subprocess.STDOUT
        )
        wait_for(
            lambda: " evaluations " in (tmp_path / "watch.log").read_text(),
            30,
            "the watch's first line in its file",
        )
        watch_cmd = " ".join([*ATEAMS, "watch", "--connect", endpoint, "--run", run])
        subprocess.run(
            [
                "tmux",
                "new-session",
                "-d",
                "-s",
                session_name,
                "-x",
                "160",
                "-y",
                "60",
                f"{watch_cmd}; echo WATCH-EXIT=$?; sleep 60",
            ],
            check=True,
        )

        def screen() -> str:
            return subprocess.run(
                ["tmux", "capture-pane", "-p", "-t", session_name], capture_output=True, text=True
            ).stdout

        def full_view() -> bool:
            text = screen()  # one capture, checked whole
            return all(
                part in text
                for part in (
                    "│  1 │",
                    " worker      │     2 │",
                    " ga          │     1 │",
                    "online",
                    "improvements of the best",
                    f"run {run}",
                )
            )

        wait_for(full_view, 30, "the population rows and the agents online on the live screen")
        with open_session(BusOptions(connect=(endpoint,)), deadline_s=30) as s:
            s.put(Keys(run).stats, b"\x93not msgpack of a Stats")  # garbled: said, and survived
            wait_for(lambda: "rejected 1 garbled" in screen(), 30, "the watch to show the rejection")
            wait_for(lambda: "dropped a stats sample" in run_err.read_text(), 30, "ateams run to log it")
            stop = StopRequest(run=run, agent="tester", reason="the test ends the run")
            assert request(s, Keys(run).stop, stop, StopReply).stopped
        assert team.wait(120) == 0
        wait_for(lambda: "WATCH-EXIT=0" in screen(), 30, "watch to exit 0 when the run ends")
        assert "stopped: the test ends the run" in screen()
        assert to_file.wait(30) == 0, (tmp_path / "watch.log").read_text()
        text = (tmp_path / "watch.log").read_text()
        progress = [line for line in text.splitlines() if line.startswith(f"run {run}   ")]
        assert progress and all(" evaluations " in line and " done, " in line for line in progress), text
        assert "stopped: the test ends the run" in text and "improvements of the best" in text
        rows = [line for line in text.splitlines() if line.startswith("│  1 │")]
        assert rows and "…" not in rows[-1] and "age s" in text, text  # the full width, no cut numbers
    finally:
        subprocess.run(["tmux", "kill-session", "-t", session_name], capture_output=True)
        if "to_file" in locals() and to_file.poll() is None:
            to_file.kill()
        if team.poll() is None:
            team.kill()


def test_a_new_best_in_an_update_marks_the_improvements_list_stale() -> None:
    """The improvements list comes by query only, the population by updates too: a better plan
    in an update made the view show a best its improvements list did not have (`watch --once`
    showed 100.45 above a list ending at 101.26). Such an update marks the list for a re-query;
    a worse plan or an infeasible better one does not."""
    import threading
    from types import SimpleNamespace

    from agents.cli.watch import Watcher
    from population_store.protocol import PopulationUpdate, encode
    from tests.test_search import member

    w = Watcher.__new__(Watcher)  # its state and callbacks, without a session
    w.run, w.lock, w.members, w.seq, w.stale = "r", threading.Lock(), {}, 0, False
    w.history = [{"t_s": 1.0, "evaluations": 5, "objective_min": 101.26, "agent": "ga-1"}]

    def update(seq: int, *added: object) -> None:
        data = encode(PopulationUpdate(run="r", seq=seq, added=list(added)))
        w._on_update(SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: data), key_expr="k"))

    update(1, member("worse", [1.0] * 7, 102.0), member("short", [2.0] * 7, 50.0, feasible=False))
    assert w.seq == 1 and set(w.members) == {"worse", "short"} and not w.stale
    update(2, member("tie", [4.0] * 7, 101.255))  # within the store's IMPROVEMENT_MIN: not recorded
    assert w.seq == 2 and not w.stale
    update(3, member("better", [3.0] * 7, 100.45))
    assert w.seq == 3 and w.stale


class _StoreGone:
    """A watcher whose store has gone for good: every query times out."""

    def __init__(self, stale: bool) -> None:
        self.stopped_reason, self.seq, self.stale, self.lines, self.queried = None, 0, stale, 0, 0

    def wait_for_stats(self) -> None:
        pass

    def log_line(self) -> str:
        self.lines += 1
        assert self.lines < 50, "the log repeated its last line: no query noticed the store gone"
        return "run r   1 s   evaluations 5 done"

    def snapshot(self, deadline_s: float = 30.0) -> None:
        self.queried += 1
        raise TimeoutError("ateams/r/population: nobody answers (is the store running?)")


@pytest.mark.parametrize("stale", [False, True])
def test_a_watch_into_a_file_ends_when_its_store_has_gone(monkeypatch, stale: bool) -> None:
    """Into a file the watch queried only after a gap or a new best, so with its store killed
    it wrote the same line for ever; it now queries every LOG_EVERY_S, as the live view does,
    and a new best (``stale``) makes it query at once."""
    from agents.cli import watch

    monkeypatch.setattr(watch, "LOG_EVERY_S", 1e9 if stale else 0.0)
    w = _StoreGone(stale)
    with pytest.raises(TimeoutError, match="nobody answers"):
        watch._log(w, refresh_s=0.0)
    assert w.queried == 1 and w.lines == 1
