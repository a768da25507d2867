"""``ateams router``: a zenoh router in a Python session (no zenohd binary needed)."""

from __future__ import annotations

import contextlib
import logging
import threading

from agents.cli.errors import USAGE_ERROR
from agents.process import exit_on_sigterm
from population_store.bus import BusOptions, open_session

log = logging.getLogger("ateams.router")


BIND_DEADLINE_S = 2.0  # an endpoint in use is not freed by waiting: say so soon
# An endpoint another process holds, or an address not on this machine: a restart fails the same
# way, so the router exits as with bad input (2; a supervisor does not restart it) and not as a
# crash (1, which ``ateams launch`` restarted with back-off for as long as it ran).
NOT_FREED = ("os error 98", "Address already in use", "os error 99", "Cannot assign requested address")


def run_router(opts: BusOptions) -> int:
    exit_on_sigterm()
    router = BusOptions(opts.connect, opts.listen, opts.config_file, mode="router")
    try:
        session = open_session(router, deadline_s=BIND_DEADLINE_S)
    except ConnectionError as exc:
        where = ", ".join(opts.listen) or "the config's endpoints"
        if any(n in str(exc) for n in NOT_FREED):
            log.error("router cannot listen on %s (not retried: fix the endpoint or free it): %s", where, exc)
            return USAGE_ERROR
        log.error("router cannot listen on %s: %s", where, exc)
        return 1
    with session:
        log.info("router listening on %s", ", ".join(opts.listen) or "the config's endpoints")
        with contextlib.suppress(KeyboardInterrupt):
            threading.Event().wait()
    return 0
