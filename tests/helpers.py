"""Helpers for tests with real processes: free ports, deadlines, the ateams command."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

if TYPE_CHECKING:
    import zenoh

    from population_store.bus import Keys

T = TypeVar("T")
ATEAMS = [sys.executable, "-m", "agents.cli.main"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(cond: Callable[[], T], timeout_s: float, what: str, every_s: float = 0.05) -> T:
    """Poll a condition until it holds, or fail after the deadline (never a fixed sleep)."""
    end = time.monotonic() + timeout_s
    while True:
        v = cond()
        if v:
            return v
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(every_s)


def start_sleep_run(endpoint: str, run: str, out: Path, max_evals: int, **popen) -> subprocess.Popen:
    """`ateams run` with the sleep stand-in evaluator on a known endpoint: a real team, fast."""
    args = [
        "run",
        "--evaluator",
        "sleep:0.05",
        "--workers",
        "2",
        "--max-evals",
        str(max_evals),
        "--rounds",
        "1000",
        "--population-size",
        "10",
        "--listen",
        endpoint,
        "--run",
        run,
        "--out",
        str(out),
    ]
    return subprocess.Popen([*ATEAMS, *args], **popen)


def online(session: zenoh.Session, keys: Keys, kind: str) -> list[str]:
    """The ids of the run's processes of ``kind`` online now (their liveliness tokens)."""
    replies = session.liveliness().get(keys.alive(kind, "*"), timeout=2.0)
    return [str(r.ok.key_expr).rsplit("/", 1)[-1] for r in replies if r.ok is not None]
