"""``ateams router``: a zenoh router in a Python session (no zenohd binary needed)."""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import threading

import zenoh

from agents.cli.errors import USAGE_ERROR
from agents.process import exit_on_sigterm
from population_store.bus import DEFAULT_ROUTER, BusOptions, open_session

log = logging.getLogger("ateams.router")


BIND_DEADLINE_S = 2.0  # an endpoint in use is not freed by waiting: say so soon
# An endpoint another process holds fails the same way on every restart, so the router exits as
# with bad input (2; a supervisor does not restart it), not as a crash (1, which ``ateams launch``
# restarted with back-off for as long as it ran). A crashed router's own port is free at once
# (measured: one killed with -9 under a connected client, a new one bound it straight away). An
# address not (yet) on this machine, "Cannot assign requested address", stays 1: at boot a
# hub's address may come after the router's start.
IN_USE = "Address already in use"  # Linux's os error 98, macOS's 48


# zenoh's own log lines the router prints (to stdout, its log under a launcher): the warnings,
# each link it accepts with the peer's address, and the handshakes it refuses (a wrong
# password is a debug line of the accept step; a TLS client that does not trust the
# certificate, a warning). RUST_LOG, where set, replaces it.
ZENOH_LOG = (
    "warn,zenoh_link_tcp::unicast=debug,zenoh_link_tls::unicast=debug,"
    "zenoh_transport::unicast::establishment::accept=debug"
)


def run_router(opts: BusOptions) -> int:
    exit_on_sigterm()
    if not sys.stdout.isatty():
        os.environ.setdefault("NO_COLOR", "1")  # zenoh colours its lines, also into a log file
    zenoh.init_log_from_env_or(ZENOH_LOG)
    router = BusOptions(opts.connect, opts.listen, opts.config_file, mode="router")
    where = ", ".join(opts.listen) or ("the config's endpoints" if opts.config_file else DEFAULT_ROUTER)
    try:
        session = open_session(router, deadline_s=BIND_DEADLINE_S)
    except ConnectionError as exc:
        if IN_USE in str(exc):
            log.error("router cannot listen on %s (not retried: another process holds it): %s", where, exc)
            return USAGE_ERROR
        log.error("router cannot listen on %s: %s", where, exc)
        return 1
    with session:
        log.info("router listening on %s", where)
        with contextlib.suppress(KeyboardInterrupt):
            threading.Event().wait()
    return 0
