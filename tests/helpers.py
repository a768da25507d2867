"""Helpers for tests with real processes: free ports, deadlines, the ateams command."""

from __future__ import annotations

import socket
import sys
import time
from collections.abc import Callable
from typing import TypeVar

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
