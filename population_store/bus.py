"""The one zenoh helper every process uses: flags to config, keys, request/reply, codec.

Loopback and no multicast scouting by default; sessions are always opened with
``with`` (a process with an unclosed callback subscriber hangs at exit).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import zenoh
from pydantic import BaseModel

from population_store.protocol import ProtocolError, decode, encode

M = TypeVar("M", bound=BaseModel)
log = logging.getLogger("ateams.bus")

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
CONNECT_ENV = "ATEAMS_CONNECT_S"  # how long a process retries reaching its router
CONNECT_S = 10.0
# How long a process retries a silent store (a restart, a router reconnecting) before it exits
# saying so; one joining a run waits JOIN_S for its store (a mistyped run id has none).
STORE_OUTAGE_S = 600.0
JOIN_S = 60.0
OUTAGE_SAY_S = 30.0


ENDPOINT = re.compile(r"(tcp|udp|tls|quic|ws|unixsock-stream|unixpipe|serial)/\S+")


class BusConfigError(ConnectionError):
    """A bad bus setting (a missing config file, a malformed endpoint): a ConnectionError, so
    that every command that says why it cannot connect says this too."""


def zenoh_reason(exc: BaseException) -> str:
    """A zenoh error in one line, without the Rust source location it ends with; a json5 parse
    error (a caret drawing over several lines) as its line, column and what was expected."""
    lines = [ln.strip() for ln in str(exc).strip().splitlines() if ln.strip()] or [type(exc).__name__]
    at = re.match(r"-->\s*(\d+):(\d+)", lines[0])
    expected = next((ln[2:] for ln in lines if ln.startswith("= ")), None)
    reason = f"line {at[1]}, column {at[2]}: {expected}" if at and expected else lines[0]
    return re.sub(r"\s+at /\S+\.rs:\d+\.?$", "", reason)


def check_endpoints(endpoints: Iterable[str]) -> None:
    """A BusConfigError for the first endpoint that is not PROTOCOL/ADDRESS:PORT (said at once:
    zenoh retried such an endpoint as an unreachable router, then showed a Rust error)."""
    for ep in endpoints:
        if not ENDPOINT.fullmatch(ep):
            raise BusConfigError(f"endpoint {ep!r}: expected PROTOCOL/ADDRESS:PORT, e.g. {DEFAULT_ROUTER}")


def check_config_file(path: Path | None) -> None:
    """A BusConfigError when a zenoh config file is named but is not there."""
    if path and not Path(path).is_file():
        raise BusConfigError(f"zenoh config {path} does not exist")


PLACEHOLDER_PASSWORD = "CHANGE-ME"  # deploy/tls/client.json5's: a router would refuse it, as if down
NAMED_FILES = (  # the config's keys that name files
    "transport/link/tls/root_ca_certificate",
    "transport/link/tls/listen_private_key",
    "transport/link/tls/listen_certificate",
    "transport/link/tls/connect_private_key",
    "transport/link/tls/connect_certificate",
    "transport/auth/usrpwd/dictionary_file",
)


def check_config_values(conf: zenoh.Config, path: Path | None) -> None:
    """A BusConfigError when a file the config names (a certificate, a key, the passwords) is not
    there, or its password is still the shipped placeholder: zenoh said either only when the
    session opened, as a failure to connect, and a supervisor retried a config that can never
    work (exit 75)."""
    for key in NAMED_FILES:
        try:
            named = json.loads(conf.get_json(key))
        except (zenoh.ZError, ValueError):
            continue
        if isinstance(named, str) and not Path(named).is_file():
            raise BusConfigError(f"zenoh config {path}: {key.replace('/', '.')} {named} does not exist")
    with contextlib.suppress(zenoh.ZError, ValueError):
        if json.loads(conf.get_json("transport/auth/usrpwd/password")) == PLACEHOLDER_PASSWORD:
            raise BusConfigError(
                f"zenoh config {path}: transport.auth.usrpwd.password is still {PLACEHOLDER_PASSWORD}: "
                "set the password `ateams certs` printed"
            )


@dataclass(frozen=True)
class BusOptions:
    """The zenoh flags shared by every command."""

    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: Path | None = None
    mode: str = "client"

    def config(self) -> zenoh.Config:
        """The zenoh config; a BusConfigError names a missing or malformed file or endpoint."""
        check_endpoints((*self.connect, *self.listen))
        check_config_file(self.config_file)
        try:
            conf = zenoh.Config.from_file(str(self.config_file)) if self.config_file else zenoh.Config()
        except zenoh.ZError as exc:
            raise BusConfigError(f"zenoh config {self.config_file}: {zenoh_reason(exc)}") from None
        check_config_values(conf, self.config_file)
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("scouting/multicast/enabled", "false")
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        elif not self.config_file and self.mode == "client":
            conf.insert_json5("connect/endpoints", json.dumps([DEFAULT_ROUTER]))
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        elif not self.config_file or _default_listen(conf):
            # Never zenoh's default (all interfaces), with or without a config file that leaves
            # it out: a client listens nowhere, a router on loopback, unless configured.
            conf.insert_json5(
                "listen/endpoints", json.dumps([DEFAULT_ROUTER] if self.mode == "router" else [])
            )
        return conf


def _default_listen(conf: zenoh.Config) -> bool:
    """Whether a config leaves ``listen/endpoints`` at zenoh's default (every interface)."""
    return conf.get_json("listen/endpoints") == zenoh.Config().get_json("listen/endpoints")


def connect_deadline_s() -> float:
    """How long a process retries reaching its router: CONNECT_S, or $ATEAMS_CONNECT_S seconds.
    ``ateams run`` starts its children beside the router, so it gives them as long as it waits
    for the router itself: a router slow to start must not leave them out of retries."""
    raw = os.environ.get(CONNECT_ENV)
    if raw is None:
        return CONNECT_S
    try:
        value = float(raw)
    except ValueError:
        value = -1.0
    if not value > 0:
        raise BusConfigError(f"{CONNECT_ENV}={raw!r}: expected a number of seconds above 0")
    return value


def open_session(
    opts: BusOptions, deadline_s: float | None = None, gone: Callable[[], str | None] | None = None
) -> zenoh.Session:
    """Open a session, retrying until the router answers or the deadline passes (by default
    ``connect_deadline_s()``); ``gone``, if given, says why there is no point in waiting (the
    router it started has exited)."""
    end = time.monotonic() + (connect_deadline_s() if deadline_s is None else deadline_s)
    config = opts.config()
    while True:
        try:
            return open_hearing_signals(config)
        except zenoh.ZError as exc:
            why = gone() if gone is not None else None
            if why:
                raise ConnectionError(why) from None
            if time.monotonic() >= end:
                if opts.mode == "router":
                    raise ConnectionError(zenoh_reason(exc)) from None
                where = (
                    str(list(opts.connect))
                    if opts.connect
                    else f"the endpoints of {opts.config_file} (a TLS router also refuses a wrong "
                    "certificate, user or password)"
                    if opts.config_file
                    else str([DEFAULT_ROUTER])
                )
                raise ConnectionError(
                    f"cannot reach a zenoh router at {where}: {zenoh_reason(exc)}"
                ) from None
            time.sleep(0.2)
            config = opts.config()  # a zenoh Config is consumed by open


def open_hearing_signals(config: zenoh.Config) -> zenoh.Session:
    """``zenoh.open`` in a thread of its own, the caller waiting on it in short joins. Why: a
    signal's Python handler runs only between the main thread's bytecodes, and open blocks in
    native code for up to its handshake timeout (10 s) against a port where another program
    listens: a SIGTERM or Ctrl-C waited that long (measured). A session the caller left
    before it opened (the handler's exit) is closed by the thread, not left unowned."""
    box: list[zenoh.Session | BaseException] = []
    lock, abandoned = threading.Lock(), threading.Event()

    def opener() -> None:
        try:
            session = zenoh.open(config)
        except BaseException as exc:  # handed to the caller
            box.append(exc)
            return
        with lock:
            if not abandoned.is_set():
                box.append(session)
                return
        session.close()

    thread = threading.Thread(target=opener, name="zenoh-open", daemon=True)
    thread.start()
    try:
        while thread.is_alive():
            thread.join(0.1)
    except BaseException:  # a signal's handler left: the session, if any, is nobody's
        with lock:
            abandoned.set()
            if box and isinstance(box[0], zenoh.Session):
                box[0].close()
        raise
    if isinstance(box[0], BaseException):
        raise box[0]
    return box[0]


class Keys:
    """The key space of one run, under ``ateams/<run>/`` (documented in the README)."""

    def __init__(self, run: str) -> None:
        self.run = run
        self.root = root = f"ateams/{run}"
        self.population = f"{root}/population"
        self.submit = f"{root}/submit"
        self.jobs = f"{root}/jobs"
        self.complete = f"{root}/complete"
        self.renew = f"{root}/renew"
        self.results = f"{root}/results"
        self.remove = f"{root}/remove"
        self.config = f"{root}/config"
        self.control = f"{root}/control"
        self.stats = f"{root}/stats"
        self.queued = f"{root}/queued"
        self.stop = f"{root}/stop"
        self.alive_all = f"{root}/alive/**"

    def evaluated(self, agent: str) -> str:
        return f"{self.root}/evaluated/{agent}"

    def alive(self, role: str, ident: str) -> str:
        return f"{self.root}/alive/{role}/{ident}"


def request(
    session: zenoh.Session, key: str, msg: BaseModel, reply_type: type[M], timeout_s: float = 5.0
) -> M:
    """One query, one decoded reply (``first_answer``); raises ProtocolError or TimeoutError."""
    reply = first_answer(list(session.get(key, payload=encode(msg), timeout=timeout_s)))
    if reply is None:
        raise TimeoutError(f"{key}: nobody answers (is the store running, and is the run id right?)")
    return decoded_reply(reply, key, reply_type, timeout_s)


def first_answer(replies: list[zenoh.Reply]) -> zenoh.Reply | None:
    """A query's reply: its first ok one, an error only where none came (None for none). Why: a
    store stopped (or slow) between its answer and the query's final leaves the query open, and
    at its timeout zenoh adds a ``Timeout`` error to the answer, before or after it: taken for
    the reply, it said a renewal that was made failed (a CI run's fault test, twice), and a
    request raised TimeoutError for an answered query."""
    return next((r for r in replies if r.ok is not None), replies[0] if replies else None)


def decoded_reply(
    reply: zenoh.Reply, key: str, reply_type: type[M], timeout_s: float, run: str | None = None
) -> M:
    """A query's reply decoded (of ``run``, if given); raises ProtocolError for an error reply
    or one that is not ours, TimeoutError for zenoh's timeout. ``request`` reads its reply with
    it, and so does a worker's renewal, whose replies come to a callback."""
    if reply.ok is not None:
        return decode(reply.ok.payload.to_bytes(), reply_type, run=run)
    err = reply.err.payload.to_bytes().decode("utf-8", "replace") if reply.err else "unknown error"
    if err == "Timeout":
        raise TimeoutError(f"{key}: no answer within {timeout_s} s")
    raise ProtocolError(f"{key}: {err}")


def request_retry(
    session: zenoh.Session,
    key: str,
    msg: BaseModel,
    reply_type: type[M],
    deadline_s: float = STORE_OUTAGE_S,
    stop: threading.Event | None = None,
) -> M:
    """``request`` until it is answered: the store may be restarting, the router reconnecting.
    A TimeoutError at the deadline, or at the first silence once ``stop`` is set (a run that has
    stopped: its store leaves, nobody will answer); a warning every OUTAGE_SAY_S meanwhile."""
    start = time.monotonic()
    end, say = start + deadline_s, start + OUTAGE_SAY_S
    delay = 0.05
    while True:
        try:
            return request(session, key, msg, reply_type)
        except TimeoutError as exc:
            now = time.monotonic()
            if stop is not None and stop.is_set():
                raise
            if now >= end:
                raise TimeoutError(f"{exc}; gave up after {deadline_s:g} s") from None
            if now >= say:
                say = now + OUTAGE_SAY_S
                log.warning(
                    "%s: no answer for %.0f s; still trying (is the store up, and is the run id right?)",
                    key,
                    now - start,
                )
            if stop is not None:
                stop.wait(delay)
            else:
                time.sleep(delay)
            delay = min(1.0, delay * 2)
