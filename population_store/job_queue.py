"""Which job a worker gets next, without looking at every job the run ever had.

The store's rule (``population_store.store``): highest priority first, then the agent served
least recently, then the oldest job. It was a scan of every job, done ones too, at each lease
and at each lease check, so a lease cost grew with the run: 0.48 ms with 2,000 jobs behind it
(0.03 ms now). Here the queued jobs are a heap per submitting agent and the leased ones a set:
a lease looks at one job per agent with work queued. With it (and the stats tick's count),
the bus and store's cost per evaluation at 10,000 jobs was 1.38 ms against 3.25 ms before
(``bench/overhead.py``, side by side the same hour).
"""

from __future__ import annotations

import heapq
from collections.abc import Mapping
from typing import Protocol


class QueuedJob(Protocol):
    job_id: int
    agent: str
    status: str
    priority: int


class JobQueue:
    """The queued and leased jobs of a store, indexed; the jobs themselves stay the store's.

    Every change of a job's status goes through here, so the indexes cannot drift from it. A
    heap entry is ``(-priority, job_id)``; raising a queued job's priority pushes a second
    entry, and an entry whose job is no longer queued at that priority is dropped when it
    comes to the top (priorities only rise, so a job has one live entry)."""

    def __init__(self, jobs: Mapping[int, QueuedJob]) -> None:
        """``jobs``: the store's, by id (read, never written here)."""
        self._heaps: dict[str, list[tuple[int, int]]] = {}
        self._jobs = jobs
        self.queued: set[int] = set()
        self.leased: set[int] = set()

    def add(self, job: QueuedJob) -> None:
        """Index a job of the store's in its current status (a new one, or one read back from
        a database)."""
        if job.status == "queued":
            self.queued.add(job.job_id)
            self._push(job)
        elif job.status == "leased":
            self.leased.add(job.job_id)

    def raise_priority(self, job: QueuedJob, priority: int) -> None:
        if priority <= job.priority:
            return
        job.priority = priority
        if job.status == "queued":
            self._push(job)

    def next(self, served: dict[str, int]) -> QueuedJob | None:
        """The job the rule picks, still queued (``lease`` takes it), or None."""
        best: tuple[int, int, int] | None = None
        pick = None
        for agent in list(self._heaps):
            job = self._top(agent)
            if job is None:
                continue
            rank = (job.priority, -served.get(agent, -1), -job.job_id)
            if best is None or rank > best:
                best, pick = rank, job
        return pick

    def lease(self, job: QueuedJob) -> None:
        heap = self._heaps.get(job.agent)
        if heap and heap[0] == (-job.priority, job.job_id):  # ``next``'s pick: its entry is spent
            heapq.heappop(heap)
        self.queued.discard(job.job_id)
        self.leased.add(job.job_id)
        job.status = "leased"

    def requeue(self, job: QueuedJob) -> None:
        self.leased.discard(job.job_id)
        self.queued.add(job.job_id)
        job.status = "queued"
        self._push(job)

    def done(self, job: QueuedJob) -> None:
        """Queued or leased, it is done: a late result for a requeued job counts too."""
        self.queued.discard(job.job_id)
        self.leased.discard(job.job_id)
        job.status = "done"

    def leased_jobs(self) -> list[QueuedJob]:
        """The leased jobs, oldest first."""
        return [self._jobs[i] for i in sorted(self.leased)]

    def _push(self, job: QueuedJob) -> None:
        heapq.heappush(self._heaps.setdefault(job.agent, []), (-job.priority, job.job_id))

    def _top(self, agent: str) -> QueuedJob | None:
        """The agent's most urgent queued job; stale entries above it dropped on the way."""
        heap = self._heaps[agent]
        while heap:
            neg_priority, job_id = heap[0]
            job = self._jobs[job_id]
            if job_id in self.queued and job.priority == -neg_priority:
                return job
            heapq.heappop(heap)
        del self._heaps[agent]
        return None
