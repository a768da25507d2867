"""A run's processes forked from one that has imported the package, not each a new interpreter.

Why: every process of a team spent about 0.4 s of CPU importing (pydantic building its models'
schemas, numpy, typer and rich) before it connected, and an A-Team on one machine is ten of them:
on two cores its first evaluation came about 1.7 s after the GA baseline's, whose team is five
(``bench/startup.py`` measures it). Here one server process (the zygote) imports them once, then
forks each child the team asks for: the child is a process of its own, with its own session, log
and environment, running the same ``ateams`` command it would have run as a new interpreter.

The zygote is a new interpreter itself (not a fork of its parent, whose zenoh sessions have
threads a fork would not copy, with their locks held), started by ``Team`` and talking over a
socket pair: ``("start", argv, log, env, cwd)`` is answered with the child's pid (or why the fork
failed); every child's end with its exit code, as ``subprocess`` gives it (a signal's is
negative). The team holds a pidfd of each child, so its signals never reach a process that took a
dead child's pid, and a child outliving a lost zygote is still waited for and killed. The zygote
refuses to fork when its imports left it with a thread (a BLAS pool an ``OPENBLAS_NUM_THREADS``
of the user's started, say) or without setproctitle's C module, and ``Team`` then starts its
children as new interpreters, as it did before. Linux only (``/proc``, pidfds,
``PR_SET_PDEATHSIG``); elsewhere the same fallback.

Lifetimes: the zygote dies with the process that started it, and its children with it (each
with ``PR_SET_PDEATHSIG``): a team killed -9 leaves nothing behind, as before."""

from __future__ import annotations

import atexit
import contextlib
import gc
import importlib
import logging
import os
import select
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from agents.lifetime import ateams_command, die_with_parent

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
BOOT = "import sys; sys.path[:] = {path!r}; from agents.zygote import serve; serve(int(sys.argv[1]))"
# The zygote's argv is the room its children's titles have (setproctitle writes them over it;
# SPT_NOENV keeps it off the environment, which /proc/PID/environ shows): a long --db path
# would cut the title's end, the --run that pgrep -f looks for.
TITLE_ROOM = "." * 1024
READY_S = 60.0  # the zygote's imports, at most (about 0.4 s of CPU)
STARTED_S = 10.0  # a fork's answer, at most
LOST = 1  # the exit code of a child whose zygote ended first (its own was never told)


class ZygoteError(RuntimeError):
    """The zygote did not start, refused to fork, or ended: start the child another way."""


# -- the zygote ---------------------------------------------------------------------------------
def serve(fd: int) -> None:
    """The zygote's loop: import PRELOAD, say ready (or why not), then fork on each request and
    tell each child's end, until the team closes its end (the zygote then leaves, and its
    children get their SIGTERM, as a dead parent's did)."""
    gc.disable()  # what the imports make is frozen below, not collected (and copied) meanwhile
    conn = Connection(fd)
    with contextlib.suppress(EOFError, OSError):  # the team gone first: nothing to tell
        if (why := _unfit()) is not None:
            conn.send(("refused", why))
            return
        gc.freeze()  # a child's collections leave what the zygote made alone: no page copied
        setproctitle_ = importlib.import_module("setproctitle").setproctitle
        setproctitle_(f"{sys.executable} -m agents.zygote (the fork server of process {os.getppid()})")
        conn.send(("ready", os.getpid()))
        _loop(conn)


def _unfit() -> str | None:
    """Why this process must not fork its team, after importing what they share; None if fit."""
    try:
        for name in PRELOAD:
            importlib.import_module(name)
        importlib.import_module("setproctitle._setproctitle")  # without it, titles do nothing
    except Exception as exc:
        return f"could not import what its children share: {type(exc).__name__}: {exc}"
    if (threads := thread_count()) != 1:
        return (
            f"has {threads} threads after its imports, and a fork copies only its own (numpy's "
            "BLAS pool? OPENBLAS_NUM_THREADS=1 keeps it from starting one)"
        )
    return None


def _loop(conn: Connection) -> None:
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_r, False)
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)  # its wake-up byte ends the select below
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the team's to handle, not ours
    ours = os.getpid()
    while True:
        readable, _, _ = select.select([conn.fileno(), wake_r], [], [])
        if wake_r in readable:
            _drain(wake_r)
        _reap(conn)
        if conn.fileno() not in readable:
            continue
        request = conn.recv()
        if request[0] != "start":
            continue
        for stream in (sys.stdout, sys.stderr):  # nothing of ours copied into a child's log
            with contextlib.suppress(OSError, ValueError):
                stream.flush()
        try:
            pid = os.fork()
        except OSError as exc:  # out of processes or memory: that child fails, as a Popen would
            conn.send(("failed", f"could not fork: {exc}"))
            continue
        if pid == 0:
            _child(ours, (conn.fileno(), wake_r, wake_w), *request[1:])
        conn.send(("started", pid))


def thread_count() -> int:
    """This process's threads, the C library's too (``threading`` knows only Python's)."""
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:
        return threading.active_count()


def _set_comm(name: str) -> None:
    """The name ``top`` and ``pgrep`` without -f show (setproctitle sets it to the title's start)."""
    import ctypes

    ctypes.CDLL(None).prctl(15, name.encode()[:15])  # PR_SET_NAME


def _drain(fd: int) -> None:
    with contextlib.suppress(BlockingIOError):
        while os.read(fd, 512):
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
    zygote: int, fds: tuple[int, ...], argv: list[str], log_path: str | None, env: dict, cwd: str | None
):
    """In the fork: become what ``python -m agents.cli.main ARGV`` started by ``start_child``
    was (its title, session, log on stdout and stderr, environment and folder, Python's own
    signal handlers and garbage collection), run the command, and exit with its code. A setup
    that fails says why on stderr (the log, once it is open) and exits 1."""
    code = 1
    try:
        from setproctitle import setproctitle

        # Before the environment is touched: setproctitle reads the process's first memory of it.
        setproctitle(shlex.join(ateams_command(argv)))
        _set_comm(Path(sys.executable).name)
        signal.set_wakeup_fd(-1)
        for fd in fds:
            os.close(fd)
        for sig, handler in ((signal.SIGCHLD, signal.SIG_DFL), (signal.SIGINT, signal.default_int_handler)):
            signal.signal(sig, handler)
        os.setsid()
        die_with_parent()  # the zygote's end is the team's: it dies with the team's parent
        if os.getppid() != zygote:  # it died before that was set: nobody would end this one
            os._exit(1)
        null = os.open(os.devnull, os.O_RDWR)
        out = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o666) if log_path else null
        for target, fd in ((0, null), (1, out), (2, out)):
            os.dup2(fd, target)
        for fd in {null, out}:
            os.close(fd)
        os.environ.clear()
        os.environ.update(env)
        if cwd is not None:
            os.chdir(cwd)
        sys.argv = ["ateams", *argv]
        gc.enable()
        # ``random`` draws afresh after a fork by itself; numpy's legacy global generator and
        # the hash seed are the zygote's, which nothing here relies on (every generator of the
        # search is seeded explicitly, ids come from uuid4).
        from agents.cli.main import main
    except BaseException:
        traceback.print_exc()
        os._exit(1)
    try:
        main()
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        if not isinstance(exc.code, int | None):
            print(exc.code, file=sys.stderr)
    except BaseException:
        traceback.print_exc()
    finally:
        _end(code)


def _end(code: int) -> None:
    """What an interpreter does at its end, as multiprocessing's children do: wait for the
    threads that are not daemons, run the exit handlers, flush; then exit with ``code``."""
    for step in (threading._shutdown, atexit._run_exitfuncs):  # type: ignore[attr-defined]
        with contextlib.suppress(BaseException):  # a late SIGTERM's SystemExit among them
            step()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(BaseException):
            stream.flush()
    os._exit(code)


# -- the team's side ------------------------------------------------------------------------------
@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """SIGINT and SIGTERM held off while a message is read or written: their handler's
    KeyboardInterrupt (``ateams run``'s) between a message's header and its body would leave
    the stream out of step for ever."""
    held = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, held)


class Zygote:
    """A team's zygote, started now and ready by the first ``start`` (its imports overlap the
    team's other start-up work). Its children are forked with the environment it was started
    with (``env``: what they import reads it). Used from one thread, the team's."""

    def __init__(self, env: dict[str, str]) -> None:
        self.env = env
        try:
            ours, theirs = socket.socketpair()
        except OSError as exc:
            raise ZygoteError(f"could not start: {exc}") from None
        with ours, theirs:
            fd = theirs.fileno()
            try:
                self.process = subprocess.Popen(
                    [sys.executable, "-P", "-c", BOOT.format(path=sys.path), str(fd), TITLE_ROOM],
                    pass_fds=(fd,),
                    stdin=subprocess.DEVNULL,
                    stdout=subprocess.DEVNULL,  # its children have their logs; its own crash: stderr
                    start_new_session=True,
                    preexec_fn=die_with_parent,
                    env={**env, "SPT_NOENV": "1"},
                )
            except (OSError, subprocess.SubprocessError) as exc:
                raise ZygoteError(f"could not start: {exc}") from None
            self.conn = Connection(ours.detach())
        self.ready = False
        self.codes: dict[int, int] = {}  # pid -> exit code, once told
        self.children: set[int] = set()

    def start(self, argv: list[str], log_path: Path | None, env: dict[str, str]) -> Forked:
        """Fork a child running ``ateams ARGV``: a ZygoteError if the zygote cannot, an OSError
        if the child cannot be started at all (its log cannot be opened, no process to be had),
        as ``start_child`` raises."""
        if log_path is not None:  # its error here, as a Popen's was, not a silent exit 1
            log_path = log_path.absolute()
            log_path.open("ab").close()
        if not self.ready:
            reply = self._next(READY_S, "during its start")
            if reply[0] != "ready":
                self.close()
                raise ZygoteError(f"refused to fork: it {reply[1]}")
            self.ready = True
        try:
            cwd: str | None = os.getcwd()
        except OSError:  # our folder deleted (or unreadable): not the zygote lost, which an OSError
            cwd = None  # below is; the child keeps the zygote's folder, where the team started
        try:
            with _signals_held():
                self.conn.send(("start", argv, str(log_path) if log_path else None, env, cwd))
        except OSError as exc:
            self._lost()
            raise ZygoteError(f"ended: {exc}") from None
        reply = self._next(STARTED_S, "during a fork")
        if reply[0] == "failed":
            raise OSError(f"{shlex.join(argv)}: {reply[1]}")
        pid = reply[1]
        self.codes.pop(pid, None)  # a pid this team had before, reused: not its old code
        self.children.add(pid)
        return Forked(self, pid, ateams_command(argv), _pidfd(pid))

    def _next(self, timeout_s: float, what: str) -> tuple[Any, ...]:
        """The next message that is not an exit (those are recorded), within ``timeout_s``."""
        msg = self._pump(timeout_s)
        if msg is None:
            self.close()
            raise ZygoteError(f"did not answer within {timeout_s:.0f} s {what}")
        if msg[0] == "lost":
            code = self.process.poll()
            ended = f"exit code {code}" if code is not None else "its end not seen yet"
            raise ZygoteError(f"ended ({ended}) {what}")
        return msg

    def _pump(self, timeout_s: float, until: Callable[[], bool] = lambda: False) -> tuple[Any, ...] | None:
        """Messages for up to ``timeout_s``, each exit recorded, until ``until()`` holds (None),
        the deadline passes (None) or another message comes (that one; ``("lost",)`` if the
        zygote has ended)."""
        deadline = time.monotonic() + timeout_s
        while not until():
            msg = self._recv(max(0.0, deadline - time.monotonic()))
            if msg is None or msg[0] != "exit":
                return msg
            self.codes[msg[1]] = msg[2]
        return None

    def _recv(self, timeout_s: float) -> tuple[Any, ...] | None:
        """One message within ``timeout_s`` (None if none came), ``("lost",)`` if the zygote
        has ended (its children's codes then lost)."""
        if self.conn.closed:
            return ("lost",)
        try:
            if not self.conn.poll(timeout_s):
                return None
            with _signals_held():
                return self.conn.recv()
        except (EOFError, OSError):
            self._lost()
            return ("lost",)

    def code(self, pid: int, timeout_s: float = 0.0) -> int | None:
        """``pid``'s exit code, waiting up to ``timeout_s`` for it; None while it runs."""
        deadline = time.monotonic() + timeout_s
        while (msg := self._pump(max(0.0, deadline - time.monotonic()), lambda: pid in self.codes)) and (
            msg[0] != "lost"
        ):
            pass  # an answer to a start whose wait was interrupted (Ctrl-C): nobody waits for it
        return self.codes.get(pid)

    def _lost(self) -> None:
        """The zygote ended, or is ended: its end of the socket closed. Its children die with
        it (PR_SET_PDEATHSIG); ``Forked`` waits for them by their pidfds."""
        if not self.conn.closed:
            self.conn.close()

    def close(self) -> None:
        """End the zygote (its end of the socket closed, it leaves) and wait for it."""
        self._lost()
        try:
            self.process.wait(5)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()


def _pidfd(pid: int) -> int | None:
    """A pidfd of ``pid``, taken as soon as the zygote says it forked it; None where the system
    has none, or for a child that ended and was reaped in between (its code comes all the same)."""
    try:
        return os.pidfd_open(pid)
    except (AttributeError, OSError):  # an old kernel; or the child already gone and reaped
        return None


class Forked:
    """A child the zygote forked, used as a ``subprocess.Popen`` is: poll, wait, signals. Its
    exit code comes from the zygote; its signals go by its pidfd (never to a process that took
    its pid), which also tells its end when the zygote, and with it the code, was lost."""

    def __init__(self, zygote: Zygote, pid: int, args: list[str], pidfd: int | None) -> None:
        self.zygote, self.pid, self.args, self.pidfd = zygote, pid, args, pidfd
        self.returncode: int | None = None

    def poll(self) -> int | None:
        return self._check(0.0)

    def _check(self, timeout_s: float) -> int | None:
        if self.returncode is not None:
            return self.returncode
        code = self.zygote.code(self.pid, timeout_s)
        if code is None and self.zygote.conn.closed and self._ended(timeout_s):
            log.warning("%s ended after its fork server: its exit code is lost", shlex.join(self.args[3:]))
            code = LOST
        if code is not None:
            self.returncode = code
            if self.pidfd is not None:
                os.close(self.pidfd)
                self.pidfd = None
        return self.returncode

    def _ended(self, timeout_s: float) -> bool:
        """The process is gone (its pidfd readable within ``timeout_s``; without one, at once)."""
        if self.pidfd is None:
            return True
        return bool(select.select([self.pidfd], [], [], timeout_s)[0])

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = 1.0 if deadline is None else deadline - time.monotonic()
            if (code := self._check(max(0.0, min(left, 1.0)))) is not None:
                return code
            if left <= 0:
                raise subprocess.TimeoutExpired(self.args, timeout or 0.0)

    def send_signal(self, sig: int) -> None:
        if self.poll() is not None:
            return
        with contextlib.suppress(ProcessLookupError):
            if self.pidfd is not None:
                signal.pidfd_send_signal(self.pidfd, sig)
            else:
                os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)
