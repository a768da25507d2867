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

STALE_SLACK = 64  # stale entries an agent's heap may hold beyond its live ones before it is rebuilt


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
    comes to the top (priorities only rise, so a job has one live entry), or when the stale
    entries of the agent's heap outnumber its live ones by more than STALE_SLACK (``_push``)."""

    def __init__(self, jobs: Mapping[int, QueuedJob]) -> None:
        """``jobs``: the store's, by id (read, never written here)."""
        self._heaps: dict[str, list[tuple[int, int]]] = {}
        self._jobs = jobs
        self.queued: set[int] = set()
        self.leased: set[int] = set()
        self._live: dict[str, int] = {}  # each agent's queued jobs: its heap's live entries

    def add(self, job: QueuedJob) -> None:
        """Index a job of the store's in its current status (a new one, or one read back from
        a database)."""
        if job.status == "queued":
            self._queue(job)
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
        self._unqueue(job)
        self.leased.add(job.job_id)
        job.status = "leased"

    def requeue(self, job: QueuedJob) -> None:
        self.leased.discard(job.job_id)
        self._queue(job)

    def done(self, job: QueuedJob) -> None:
        """Queued or leased, it is done: a late result for a requeued job counts too."""
        self._unqueue(job)
        self.leased.discard(job.job_id)
        job.status = "done"

    def entries(self) -> int:
        """The heap entries held, live and stale: at most twice the queued jobs and STALE_SLACK
        an agent, as of each agent's last push."""
        return sum(len(h) for h in self._heaps.values())

    def leased_jobs(self) -> list[QueuedJob]:
        """The leased jobs, oldest first."""
        return [self._jobs[i] for i in sorted(self.leased)]

    def _queue(self, job: QueuedJob) -> None:
        if job.job_id not in self.queued:
            self.queued.add(job.job_id)
            self._live[job.agent] = self._live.get(job.agent, 0) + 1
        job.status = "queued"
        self._push(job)

    def _unqueue(self, job: QueuedJob) -> None:
        if job.job_id in self.queued:
            self.queued.remove(job.job_id)
            self._live[job.agent] -= 1

    def _push(self, job: QueuedJob) -> None:
        heap = self._heaps.setdefault(job.agent, [])
        heapq.heappush(heap, (-job.priority, job.job_id))
        if len(heap) > 2 * self._live[job.agent] + STALE_SLACK:
            # Mostly stale (raised priorities, jobs done from the queue, entries under an agent's
            # top that ``_top`` never reaches): its live entries alone, so the heap stays in
            # proportion to the agent's queued jobs, not to all it ever asked.
            heap[:] = [e for e in heap if self._live_entry(e)]
            heapq.heapify(heap)

    def _live_entry(self, entry: tuple[int, int]) -> bool:
        neg_priority, job_id = entry
        return job_id in self.queued and self._jobs[job_id].priority == -neg_priority

    def _top(self, agent: str) -> QueuedJob | None:
        """The agent's most urgent queued job; stale entries above it dropped on the way."""
        heap = self._heaps[agent]
        while heap:
            if self._live_entry(heap[0]):
                return self._jobs[heap[0][1]]
            heapq.heappop(heap)
        del self._heaps[agent]
        return None
