"""A run's processes forked from one that has imported the package, not each a new interpreter.

Why: every process of a team spent about 0.4 s of CPU importing (pydantic building its models'
schemas, numpy, typer and rich) before it connected, and an A-Team on one machine is ten of them:
on two cores its first evaluation came about 1.5 s after the GA baseline's, whose team is five
(``bench/startup.py`` measures it). Here one server process (the zygote) imports them once, then
forks each child the team asks for: the child is a process of its own, with its own session, log
and environment, running the same ``ateams`` command it would have run as a new interpreter.

The zygote is a new interpreter itself (not a fork of its parent, whose zenoh sessions have
threads a fork would not copy, with their locks held), started by ``Team`` and talking over a
socket pair: ``("start", argv, log, env, cwd)`` is answered with the child's pid; every child's
end with its exit code, as ``subprocess`` gives it (a signal's is negative). It refuses to fork
when its imports left it with a thread (a BLAS pool an ``OPENBLAS_NUM_THREADS`` of the user's
started, say), and ``Team`` then starts its children as new interpreters, as it did before.
Linux only (``/proc``, ``PR_SET_PDEATHSIG``); elsewhere the same fallback.

Lifetimes: the zygote dies with the process that started it, and its children with it (each
with ``PR_SET_PDEATHSIG``): a team killed -9 leaves nothing behind, as before."""

from __future__ import annotations

import atexit
import contextlib
import gc
import importlib
import logging
import os
import random
import select
import signal
import socket
import subprocess
import sys
import threading
import time
import traceback
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from setproctitle import setproctitle

from agents.lifetime import die_with_parent

log = logging.getLogger("ateams.zygote")

# What a team's processes import between them (the commands import the rest lazily, inside):
# loaded once in the zygote, shared by its children page by page until one writes to it.
PRELOAD = (
    "agents.cli.main",
    "agents.process",
    "agents.search",
    "agents.worker",
    "agents.solver_process",
    "agents.router",
    "population_store.service",
)
BOOT = "import sys; sys.path[:0] = {path!r}; from agents.zygote import serve; serve(int(sys.argv[1]))"
READY_S = 60.0  # the zygote's imports, at most (about 0.4 s of CPU)
STARTED_S = 10.0  # a fork's answer, at most
LOST = 1  # the exit code of a child whose zygote ended first (its own code was never told)


class ZygoteError(RuntimeError):
    """The zygote did not start, refused to fork, or ended: start the child another way."""


# -- the zygote ---------------------------------------------------------------------------------
def serve(fd: int) -> None:
    """The zygote's loop: import PRELOAD, say ready (or why not), then fork on each request and
    tell each child's end, until the parent closes its end (the zygote then leaves, and its
    children get their SIGTERM, as a parent's did)."""
    conn = Connection(fd)
    try:
        for name in PRELOAD:
            importlib.import_module(name)
    except Exception as exc:
        conn.send(("refused", f"its imports failed: {type(exc).__name__}: {exc}"))
        return
    if (threads := thread_count()) != 1:
        conn.send(("refused", f"{threads} threads after its imports (a fork copies only its own)"))
        return
    gc.freeze()  # what the imports made is never collected: a child's collections copy none of it
    conn.send(("ready", os.getpid()))
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_r, False)
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)  # its wake-up byte ends the select below
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the team's to handle, not ours
    try:
        while True:
            readable, _, _ = select.select([conn.fileno(), wake_r], [], [])
            if wake_r in readable:
                _drain(wake_r)
            _reap(conn)
            if conn.fileno() not in readable:
                continue
            request = conn.recv()
            if request[0] == "start":
                pid = os.fork()
                if pid == 0:
                    _child(conn, (wake_r, wake_w), *request[1:])
                conn.send(("started", pid))
    except (EOFError, OSError):  # the team's end closed (or gone): leave
        return


def thread_count() -> int:
    """This process's threads, the C library's too (``threading`` knows only Python's)."""
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:
        return threading.active_count()


def _set_comm(name: str) -> None:
    """The name ``top`` and ``pgrep`` without -f show (setproctitle's is the title's start)."""
    import ctypes

    ctypes.CDLL(None).prctl(15, name.encode()[:15])  # PR_SET_NAME


def _drain(fd: int) -> None:
    try:
        while os.read(fd, 512):
            pass
    except BlockingIOError:
        pass


def _reap(conn: Connection) -> None:
    while True:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        conn.send(("exit", pid, os.waitstatus_to_exitcode(status)))


def _child(
    conn: Connection, fds: tuple[int, int], argv: list[str], log_path: str | None, env: dict, cwd: str
):
    """In the fork: become what ``python -m agents.cli.main ARGV`` started by ``start_child``
    was (its session, its log on stdout and stderr, its environment and folder, Python's own
    signal handlers, fresh random numbers), run the command, and exit with its code."""
    code = 1
    try:
        # What ps showed (before the environment is touched: setproctitle finds the room for
        # its title in the memory of argv and the environment the process started with).
        setproctitle(" ".join([sys.executable, "-m", "agents.cli.main", *argv]))
        _set_comm(Path(sys.executable).name)
        conn.close()
        for fd in fds:
            os.close(fd)
        signal.set_wakeup_fd(-1)
        for sig, handler in ((signal.SIGCHLD, signal.SIG_DFL), (signal.SIGINT, signal.default_int_handler)):
            signal.signal(sig, handler)
        os.setsid()
        die_with_parent()  # the zygote's end is the team's: it dies with the team's parent
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        out = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644) if log_path else null
        os.dup2(out, 1)
        os.dup2(out, 2)
        for fd in {null, out}:
            os.close(fd)
        os.environ.clear()
        os.environ.update(env)
        os.chdir(cwd)
        random.seed()  # the zygote's state was every child's: none shares another's draws
        sys.argv = ["ateams", *argv]
        from agents.cli.main import main

        try:
            main()
            code = 0
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
            if not isinstance(exc.code, int | None):
                print(exc.code, file=sys.stderr)
        except BaseException:
            traceback.print_exc()
        # What an interpreter does at its end, as multiprocessing's children do: wait for the
        # threads that are not daemons, run the exit handlers, flush.
        threading._shutdown()  # type: ignore[attr-defined]
        atexit._run_exitfuncs()
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(OSError, ValueError):
                stream.flush()
    finally:
        os._exit(code)


# -- the team's side ------------------------------------------------------------------------------
class Zygote:
    """A team's zygote, started now and ready by the first ``start`` (its imports overlap the
    team's other start-up work). Not thread-safe beyond its lock: a team is one thread's."""

    def __init__(self, env: dict[str, str]) -> None:
        ours, theirs = socket.socketpair()
        with ours, theirs:
            fd = theirs.fileno()
            try:
                self.process = subprocess.Popen(
                    [sys.executable, "-P", "-c", BOOT.format(path=sys.path), str(fd)],
                    pass_fds=(fd,),
                    stdin=subprocess.DEVNULL,
                    stdout=subprocess.DEVNULL,  # its children have their logs; its own crash: stderr
                    start_new_session=True,
                    preexec_fn=die_with_parent,
                    env=env,
                )
            except OSError as exc:
                raise ZygoteError(f"could not start: {exc}") from None
            self.conn = Connection(ours.detach())
        self.ready = False
        self.codes: dict[int, int] = {}  # pid -> exit code, once told
        self.children: set[int] = set()
        self.lock = threading.Lock()

    def start(self, argv: list[str], log_path: Path | None, env: dict[str, str]) -> Forked:
        """Fork a child running ``ateams ARGV``; a ZygoteError if the zygote cannot."""
        with self.lock:
            if not self.ready:
                reply = self._next(READY_S, "during its start")
                if reply[0] != "ready":
                    self.close()
                    raise ZygoteError(f"refused to fork: {reply[1]}")
                self.ready = True
            try:
                self.conn.send(("start", argv, str(log_path) if log_path else None, env, os.getcwd()))
            except OSError as exc:
                self._lost()
                raise ZygoteError(f"ended: {exc}") from None
            while (reply := self._next(STARTED_S, "during a fork"))[0] != "started":
                pass
            self.children.add(reply[1])
            return Forked(self, reply[1], argv)

    def _next(self, timeout_s: float, what: str) -> tuple[Any, ...]:
        """The next message that is not an exit (those are recorded), within ``timeout_s``."""
        while True:
            try:
                if not self.conn.poll(timeout_s):
                    self.close()
                    raise ZygoteError(f"did not answer within {timeout_s:.0f} s {what}")
                msg = self.conn.recv()
            except (EOFError, OSError):
                self._lost()
                try:
                    code = self.process.wait(5)
                except subprocess.TimeoutExpired:
                    code = None
                raise ZygoteError(f"ended (exit code {code}) {what}") from None
            if msg[0] != "exit":
                return msg
            self.codes[msg[1]] = msg[2]

    def code(self, pid: int, timeout_s: float = 0.0) -> int | None:
        """``pid``'s exit code, waiting up to ``timeout_s`` for it; None while it runs."""
        with self.lock:
            deadline = time.monotonic() + timeout_s
            while pid not in self.codes and not self.conn.closed:
                try:
                    if not self.conn.poll(max(0.0, deadline - time.monotonic())):
                        break
                    msg = self.conn.recv()
                except (EOFError, OSError):
                    self._lost()
                    break
                if msg[0] == "exit":
                    self.codes[msg[1]] = msg[2]
            return self.codes.get(pid)

    def _lost(self) -> None:
        """The zygote ended: its children died with it (PR_SET_PDEATHSIG), their codes untold."""
        if not self.conn.closed:
            self.conn.close()
        for pid in self.children - self.codes.keys():
            log.warning("the fork server ended before child %d did: its exit code is lost", pid)
            self.codes[pid] = LOST

    def close(self) -> None:
        """End the zygote (its end of the socket closed, it leaves) and wait for it."""
        if not self.conn.closed:
            self.conn.close()
        try:
            self.process.wait(5)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()


class Forked:
    """A child the zygote forked, used as a ``subprocess.Popen`` is: poll, wait, signals."""

    def __init__(self, zygote: Zygote, pid: int, args: list[str]) -> None:
        self.zygote, self.pid, self.args = zygote, pid, args
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            self.returncode = self.zygote.code(self.pid)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            left = 1.0 if deadline is None else deadline - time.monotonic()
            if left <= 0:
                raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
            self.returncode = self.zygote.code(self.pid, min(left, 1.0))
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:  # not a pid the system may have given another process since
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)
