"""``ateams router``: a zenoh router in a Python session (no zenohd binary needed)."""

from __future__ import annotations

import contextlib
import logging
import threading

from agents.process import exit_on_sigterm
from population_store.bus import BusOptions, open_session

log = logging.getLogger("ateams.router")


def run_router(opts: BusOptions) -> int:
    exit_on_sigterm()
    with open_session(BusOptions(opts.connect, opts.listen, opts.config_file, mode="router")):
        log.info("router listening on %s", ", ".join(opts.listen) or "the config's endpoints")
        with contextlib.suppress(KeyboardInterrupt):
            threading.Event().wait()
    return 0
