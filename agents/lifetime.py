"""A process started by this package ends with its parent: no process is left behind."""

from __future__ import annotations

import signal
import sys


def die_with_parent(sig: int = signal.SIGTERM) -> None:
    """In the child: ``sig`` when the parent dies, even by kill -9 (Linux; elsewhere nothing).
    The C library is the process's own (``CDLL(None)``: glibc's or musl's). The signal comes
    when the parent's thread that started the child ends, which is the parent's end for a child
    started from its main thread."""
    if sys.platform.startswith("linux"):
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, sig)  # PR_SET_PDEATHSIG


def ateams_command(args: list[str]) -> list[str]:
    """The command line of an ``ateams`` process this package starts (this Python's), as a new
    interpreter runs it and as a forked one shows it in ``ps``."""
    return [sys.executable, "-m", "agents.cli.main", *args]
