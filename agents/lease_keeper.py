"""A worker's lease keeper: while a job is being solved, its lease is renewed every third of it.

Why: a job whose lease runs out goes back to the queue and a second worker solves it again,
though the first, alive, is still solving (a deterministic solve is bounded by a budget, not a
time: a large budget, or a slow or busy machine, takes it past the run's 30 s). A hung worker
must still lose its job, so a job is renewed for at most MAX_HOLD_S of solving, and not at all
while the process is stopped (SIGSTOP stops this thread too). The solve holds the GIL only
between OR-Tools' callbacks into Python, so this thread gets its turn (measured: a 10 ms tick
came at most 0.24 s late during scenario 3 solves).
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable, Iterator

log = logging.getLogger("ateams.worker")

MAX_HOLD_S = 600.0  # a job is renewed for at most this long (solves take well under a second)


class LeaseKeeper:
    """Renews the lease of the job held (``holding``) every ``every_s`` through ``renew``
    (job id -> whether the store renewed it), on a thread of its own."""

    def __init__(self, renew: Callable[[int], bool], every_s: float) -> None:
        self._renew, self.every_s = renew, every_s
        self._cond = threading.Condition()
        self._job: int | None = None
        self._leased = self._since = 0.0  # when the job was leased, last renewed (monotonic)
        self._given_up = False
        self._closed = False
        self._thread = threading.Thread(target=self._loop, name="lease-keeper", daemon=True)
        self._thread.start()

    @contextlib.contextmanager
    def holding(self, job_id: int) -> Iterator[None]:
        """Job ``job_id``'s lease kept while the body runs (it was leased just now)."""
        with self._cond:
            self._job, self._given_up = job_id, False
            self._leased = self._since = time.monotonic()
            self._cond.notify()
        try:
            yield
        finally:
            with self._cond:
                self._job = None

    def close(self) -> None:
        """Stop renewing (before the session closes: a renewal in flight is waited for)."""
        with self._cond:
            self._closed = True
            self._cond.notify()
        self._thread.join(timeout=10.0)

    def _loop(self) -> None:
        with self._cond:
            while not self._closed:
                if self._job is None or self._given_up:
                    self._cond.wait()
                    continue
                due = self._since + self.every_s - time.monotonic()
                if due > 0:
                    self._cond.wait(due)
                    continue
                job, self._since = self._job, time.monotonic()
                if self._since - self._leased > MAX_HOLD_S:
                    log.warning("job %d held for %.0f s: its lease is left to run out", job, MAX_HOLD_S)
                    self._given_up = True
                    continue
                self._cond.release()
                try:
                    renewed = self._renew(job)
                except Exception as exc:  # the store away, say: the lease may run out, no harm
                    log.warning("could not renew the lease of job %d: %s", job, exc)
                    renewed = True
                finally:
                    self._cond.acquire()
                if not renewed and self._job == job:
                    log.warning("the store did not renew job %d: it is done or leased again", job)
                    self._given_up = True  # no more asking for it
