"""``ateams router``: a zenoh router in a Python session (no zenohd binary needed)."""

from __future__ import annotations

import contextlib
import logging
import threading

from agents.process import exit_on_sigterm
from population_store.bus import BusOptions, open_session

log = logging.getLogger("ateams.router")


BIND_DEADLINE_S = 2.0  # an endpoint in use is not freed by waiting: say so soon


def run_router(opts: BusOptions) -> int:
    exit_on_sigterm()
    router = BusOptions(opts.connect, opts.listen, opts.config_file, mode="router")
    try:
        session = open_session(router, deadline_s=BIND_DEADLINE_S)
    except ConnectionError as exc:
        log.error("router cannot listen on %s: %s", ", ".join(opts.listen) or "the config's endpoints", exc)
        return 1
    with session:
        log.info("router listening on %s", ", ".join(opts.listen) or "the config's endpoints")
        with contextlib.suppress(KeyboardInterrupt):
            threading.Event().wait()
    return 0
