"""A worker's solves, in a child process of their own.

Why: OR-Tools holds the GIL through a solve, so nothing else of a worker that solved in its own
process ran meanwhile: a renewal of its lease asked from a thread during a 2.5-5 s solve was
answered once the solve was over (measured, d29a112, reverted). With the solve in a child the
worker waits on a pipe, free to renew its lease between polls (``run_worker``); and a solve
that kills its process (a crash in the solver, the kernel's OOM killer) takes the child, started
again for the next job, not the worker, which records the loss.

The child is a new interpreter (``python -m agents.solver_process FD``) talking over a socket
pair, not a fork: the worker's zenoh session has threads of its own by then, and a fork copies
none of them but every lock they hold; nor multiprocessing's spawn, which imports the parent's
main module again in the child and fails in a program without a ``__main__`` guard."""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
import time
import traceback
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

from agents.evaluators import EvaluationError, make_evaluator
from agents.lifetime import die_with_parent

log = logging.getLogger("ateams.worker")

START_S = 120.0  # the child's imports and scenario: at most this long before it says it is ready


class SolverError(EvaluationError):
    """The solver process could not start, or its evaluator raised (the child's traceback logged)."""


class SolverDied(EvaluationError):
    """The solver process ended while it solved (a crash, a kill): that job's result is lost."""


class SolveTooLong(EvaluationError):
    """A solve ran past the worker's limit and its process was killed."""


def serve(conn: Connection, spec: str) -> None:
    """The child: the scenario first, then answer (key, params) with ("ok", result) or
    ("error", message, traceback) until the worker closes its end. The solver's imports come
    before the scenario: the worker starts its solver process first thing, and they overlap
    its joining the run (the first evaluation of a run waited for them)."""
    if spec == "inner":
        import inner_solver  # noqa: F401
    try:
        scenario = conn.recv()
    except (EOFError, OSError):
        return
    try:
        evaluate = make_evaluator(spec, scenario)
    except Exception as exc:
        conn.send(("error", f"{type(exc).__name__}: {exc}", traceback.format_exc()))
        return
    conn.send(("ready",))
    while True:
        try:
            key, params = conn.recv()
        except (EOFError, OSError):
            return
        try:
            reply: tuple[Any, ...] = ("ok", evaluate(key, params))
        except Exception as exc:
            reply = ("error", f"{type(exc).__name__}: {exc}", traceback.format_exc())
        conn.send(reply)


def main(argv: list[str]) -> None:
    """``python -m agents.solver_process FD PARENT_PID SPEC``: serve over the socket FD. It dies
    with its worker (SIGKILL: nothing of its own to clean up; a worker gone before that was set
    is seen as a new parent) and leaves Ctrl-C to the worker."""
    die_with_parent(signal.SIGKILL)
    if os.getppid() != int(argv[1]):
        return
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    serve(Connection(int(argv[0])), argv[2])


class SolverProcess:
    """The evaluator ``spec`` in a child process, for ``scenario`` once given (``load``): called
    like an evaluator, with ``tick`` called every ``every_s`` of a solve (the worker's lease
    renewal), and a solve past ``limit_s`` killed (SolveTooLong). A child that died is started
    again on the next call."""

    def __init__(self, spec: str, scenario: dict | None = None, limit_s: float = 600.0) -> None:
        self.spec, self.scenario, self.limit_s = spec, scenario, limit_s
        self.starts = 0
        self._spawn()
        if scenario is not None:
            self.load(scenario, limit_s)

    def load(self, scenario: dict, limit_s: float | None = None) -> None:
        """The scenario to solve (and the limit of a solve): the process ready for it, or a
        SolverError saying why it is not."""
        self.scenario = scenario
        self.limit_s = limit_s or self.limit_s
        self._handshake()

    def _spawn(self) -> None:
        ours, theirs = socket.socketpair()
        with ours, theirs:
            fd = theirs.fileno()
            command = [sys.executable, "-m", "agents.solver_process", str(fd), str(os.getpid()), self.spec]
            self.process = subprocess.Popen(command, pass_fds=(fd,), stdin=subprocess.DEVNULL)
            # the child's end lives in the child only (closed here by the with): its death is
            # an EOF on ours
            self.conn = Connection(ours.detach())
        self.starts += 1

    def _handshake(self) -> None:
        try:
            self.conn.send(self.scenario)
        except OSError:
            raise self._died("starting") from None
        if not self.conn.poll(START_S):
            self.close()
            raise SolverError(f"the solver process did not start within {START_S:.0f} s")
        reply = self._recv("starting")
        if reply[0] != "ready":
            self.close()
            raise SolverError(f"the solver process could not start: {reply[1]}")

    def __call__(
        self, key: str, params: list[float], tick: Callable[[], None] | None = None, every_s: float = 10.0
    ) -> dict:
        if self.scenario is None:
            raise SolverError("no scenario loaded")
        if self.process.poll() is not None:
            self._spawn()
            self._handshake()
        try:
            self.conn.send((key, params))
        except OSError:  # it died since the poll above
            raise self._died(f"solving {key}") from None
        start = time.monotonic()
        while not self.conn.poll(every_s):
            if time.monotonic() - start > self.limit_s:
                self.close()
                raise SolveTooLong(f"the solve ran past {self.limit_s:.0f} s: its process was killed")
            if tick is not None:
                tick()
        reply = self._recv(f"solving {key}")
        if reply[0] == "ok":
            return reply[1]
        log.error("the evaluation of %s raised in the solver process:\n%s", key, reply[2])
        raise SolverError(reply[1])

    def _recv(self, doing: str) -> tuple[Any, ...]:
        try:
            return self.conn.recv()
        except (EOFError, OSError):
            raise self._died(doing) from None

    def _died(self, doing: str) -> SolverDied:
        code = self._wait(5.0)
        self.close()
        return SolverDied(f"the solver process died ({_ended(code)}) while {doing}")

    def close(self) -> None:
        """End the child (at once: a solve in flight is abandoned)."""
        self.conn.close()
        if self.process.poll() is None:
            self.process.kill()
        self._wait(5.0)

    def _wait(self, timeout_s: float) -> int | None:
        try:
            return self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            return None


def _ended(code: int | None) -> str:
    """How a process ended, from its exit code (a negative one is the signal that killed it)."""
    if code is None:
        return "no exit code"
    if code >= 0:
        return f"exit {code}"
    try:
        return f"signal {signal.Signals(-code).name}"
    except ValueError:
        return f"signal {-code}"


if __name__ == "__main__":
    main(sys.argv[1:])
