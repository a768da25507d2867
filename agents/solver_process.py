"""A worker's solves, in a child process of their own.

Why: OR-Tools holds the GIL through a solve, so nothing else of a worker that solved in its own
process ran meanwhile: a renewal of its lease asked from a thread during a 2.5-5 s solve was
answered once the solve was over (measured, d29a112, reverted). With the solve in a child the
worker waits on a socket, free to renew its lease between polls (``agents/worker.py``); and a
solve that kills its process (a crash in the solver, the kernel's OOM killer) takes the child,
not the worker, which starts another and says what happened.

The child is a new interpreter (``python -P -c ...``, the worker's ``sys.path`` first, so it runs
the worker's code) talking over a socket pair, in a session of its own (a Ctrl-C at the
terminal is the worker's to handle). Not a fork: the worker's zenoh session has threads by then,
and a fork copies none of them but every lock they hold; nor multiprocessing's spawn, which
imports the parent's main module again in the child and fails in a program without a
``__main__`` guard. It dies with the worker (``PR_SET_PDEATHSIG``, which fires when the thread
that started it ends: start it from the main thread)."""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from typing import Any

from agents.evaluators import EvaluationError, NotEvaluated, make_evaluator
from agents.lifetime import die_with_parent

log = logging.getLogger("ateams.worker")

SOLVE_LIMIT_S = 600.0  # a solve is killed past this (the scenarios' take well under a second)
START_S = 120.0  # the child's imports and scenario: at most this long before it says it is ready
BOOT = "import sys; sys.path[:0] = {path!r}; from agents.solver_process import main; main(sys.argv[1:])"
Tick = Callable[[], bool]  # called between polls of a solve; False cancels it


class SolverStartError(NotEvaluated):
    """The solver process did not start: the worker's fault, not the plan's."""


class SolverRefused(SolverStartError):
    """The solver process refused its evaluator or scenario (its error said): a new one would too."""


class SolveCancelled(NotEvaluated):
    """The solve was given up (its tick said so: the run stopped), its process ended."""


class SolverError(EvaluationError):
    """The evaluator raised in the solver process (the child's traceback logged), or the process
    answered out of step."""


class SolverDied(EvaluationError):
    """The solver process ended while it solved (a crash, a kill): that job's result is lost."""


class SolveTooLong(EvaluationError):
    """A solve ran past the worker's limit and its process was killed."""


def serve(conn: Connection, spec: str) -> None:
    """The child: the scenario first, then answer (key, params) with ("ok", key, result) or
    ("error", message, traceback) until the worker closes its end. The solver's imports come
    before the scenario: the worker starts its solver process first thing, and they overlap
    its joining the run (the first evaluation of a run waited for them)."""
    if spec == "inner":
        import inner_solver  # noqa: F401
    try:
        scenario = conn.recv()
        evaluate = make_evaluator(spec, scenario)
    except (EOFError, OSError):
        return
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
            reply: tuple[Any, ...] = ("ok", key, evaluate(key, params))
        except Exception as exc:
            reply = ("error", f"{type(exc).__name__}: {exc}", traceback.format_exc())
        conn.send(reply)


def main(argv: list[str]) -> None:
    """The child's entry: ``FD PARENT_PID SPEC [TAG...]``, serving over the socket FD (the tag
    names it in ``ps``: the worker's run). It dies with its worker (SIGKILL: nothing of its own
    to clean up; a worker gone before that was set is seen as a new parent)."""
    die_with_parent(signal.SIGKILL)
    if os.getppid() != int(argv[1]):
        return
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    serve(Connection(int(argv[0])), argv[2])


class SolverProcess:
    """The evaluator ``spec`` in a child process, for ``scenario`` once given (``load``): called
    like an evaluator, with ``tick`` called every ``every_s`` of a solve (the worker's lease
    renewal; False cancels the solve) and a solve past ``limit_s`` killed (SolveTooLong). A
    child that died is started again on the next call; one that cannot start raises
    SolverStartError."""

    def __init__(self, spec: str, tag: Sequence[str] = (), limit_s: float = SOLVE_LIMIT_S) -> None:
        self.spec, self.tag, self.limit_s = spec, list(tag), limit_s
        self.scenario: dict | None = None
        self.starts = 0
        self._spawn()

    def load(self, scenario: dict, limit_s: float | None = None, tick: Tick | None = None) -> None:
        """The scenario to solve (and the limit of a solve): the process ready for it, or a
        SolverStartError saying why it is not."""
        if self.scenario is not None:  # the child reads a scenario once: a new one, a new child
            self.close()
            self._spawn()
        self.scenario = scenario
        self.limit_s = limit_s or self.limit_s
        self._handshake(tick)

    def _spawn(self) -> None:
        ours, theirs = socket.socketpair()
        with ours, theirs:
            fd = theirs.fileno()
            command = [sys.executable, "-P", "-c", BOOT.format(path=sys.path), str(fd), str(os.getpid())]
            try:
                self.process = subprocess.Popen(
                    [*command, self.spec, *self.tag],
                    pass_fds=(fd,),
                    stdin=subprocess.DEVNULL,
                    start_new_session=True,
                )
            except OSError as exc:  # out of processes or files, say
                raise SolverStartError(f"the solver process could not be started: {exc}") from None
            # the child's end lives in the child only (closed here by the with): its death is
            # an EOF on ours
            self.conn = Connection(ours.detach())
        self.starts += 1

    def _handshake(self, tick: Tick | None, every_s: float = 1.0) -> None:
        try:
            self.conn.send(self.scenario)
            start = time.monotonic()
            while not self.conn.poll(every_s):
                if time.monotonic() - start > START_S:
                    raise SolverStartError(f"the solver process did not start within {START_S:.0f} s")
                if tick is not None and not tick():
                    raise SolveCancelled("given up while the solver process started")
            reply = self.conn.recv()
        except (EOFError, OSError):
            self.close()
            raise SolverStartError(
                f"the solver process died ({_ended(self.process.returncode)}) while starting"
            ) from None
        except BaseException:
            self.close()
            raise
        if reply[0] != "ready":
            self.close()
            log.error("the solver process could not start:\n%s", reply[2])
            raise SolverRefused(f"the solver process could not start: {reply[1]}")

    def alive(self) -> bool:
        return not self.conn.closed and self.process.poll() is None

    def __call__(
        self, key: str, params: list[float], tick: Tick | None = None, every_s: float = 10.0
    ) -> dict:
        if self.scenario is None:
            raise SolverStartError("the solver process has no scenario (load one first)")
        if not self.alive():
            self.close()
            self._spawn()
            self._handshake(tick, min(every_s, 1.0))
        try:
            reply = self._solve(key, params, tick, every_s)
        except BaseException:  # a solve left in flight would answer the next call
            self.close()
            raise
        if reply[0] == "ok":
            return reply[2]
        log.error("the evaluation of %s raised in the solver process:\n%s", key, reply[2])
        raise SolverError(reply[1])

    def _solve(self, key: str, params: list[float], tick: Tick | None, every_s: float) -> tuple[Any, ...]:
        try:
            self.conn.send((key, params))
            end = time.monotonic() + self.limit_s
            while not self.conn.poll(max(0.0, min(every_s, end - time.monotonic()))):
                if time.monotonic() >= end:
                    raise SolveTooLong(f"the solve ran past {self.limit_s:.0f} s: its process was killed")
                if tick is not None and not tick():
                    raise SolveCancelled(f"the solve of {key} was given up")
            reply = self.conn.recv()
        except (EOFError, OSError):
            code = self._wait(5.0)
            raise SolverDied(f"the solver process died ({_ended(code)}) while solving {key}") from None
        if reply[0] == "ok" and reply[1] != key:
            raise SolverError(f"the solver process answered for {reply[1]}, not {key}")
        return reply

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
