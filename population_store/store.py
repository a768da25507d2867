"""The population store: the run's shared state, with its rules.

Rules (both backends keep them):
- Every canonical plan is evaluated at most once per run: a candidate already in the
  archive is answered from it; one already queued or leased gets the same job.
- Jobs are leased highest priority first, then by turns among the agents that asked
  (the agent served least recently first), then in submission order; a job asked for
  again at a higher priority is raised to it. Turns keep the workers shared among the
  agents as a lockstep run shares them: in submission order alone an agent that asks 10
  at a time gets 10 evaluations for the GA's 4. Priorities are recorded with their jobs;
  turns live in memory only: a resumed run starts them afresh.
- A leased job goes back to the queue when its lease runs out or its worker is gone;
  a late result for a job that is not done yet is still accepted (idempotent), and
  only the first result of a key is recorded: later ones are acknowledged as duplicates.
- Every evaluated plan enters the archive and, as a candidate, the population. The
  store never removes a member by itself: only ``remove`` (the destroyer's) does.
- The persistent backend commits before a method returns, so an acknowledged
  result survives a crash; reopened on the same database, it resumes the run.
- Convergence: a round is ``population_size`` completed evaluations (first asked by an
  agent of a kind not in ``patient_kinds``; PATIENCE_BOUND times as many of all evaluations
  also stop it); the run stops
  after ``rounds`` rounds in which no depot's best feasible objective improved by more
  than 0.01 min, or at the evaluation or time limit (minutes on the store's clock, which
  counts the time a store served the run: a pause or a store's outage is not counted).
  Each depot has its own basin (model note): on scenario 2 the improvers walked d2's best
  down to a 28.07 corner while d3's, polished later, ends at 24.7; counting the overall
  best alone stopped two of three asynchronous dev runs (seeds 100-102) before d3 got there.
Not thread-safe: the service serialises calls with a lock.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from population_store.job_queue import JobQueue
from population_store.protocol import Job, Member, RunConfig, SubmitItem
from population_store.ranking import (
    IMPROVEMENT_MIN,
    improves,
    member_from_evaluation,
    member_rank,
    sort_members,
)

PATIENCE_BOUND = 5  # rounds of every evaluation, per round of the counted ones, that end a run too:
# a team of patient agents alone would otherwise never converge. Not measured in a comparison:
# there two scenario 3 runs went 790 and 800 evaluations past their last new best (the others at
# most 527), so it would have ended those sooner, after their final best
LEASE_MARGIN_S = 30.0  # a wall-time solve's lease: its limit and this (model building, a busy machine)
CLOCK_SAVE_S = 1.0  # the store's clock is saved at least this often while it runs (check_stop)


@dataclass
class JobState:
    job_id: int
    key: str
    params: list[float]
    agent: str
    status: str = "queued"  # queued | leased | done
    worker: str | None = None
    lease_until: float = 0.0
    attempt: int = 0
    waiters: set[str] = field(default_factory=set)
    priority: int = 0


@dataclass
class AgentStats:
    kind: str
    asked: int = 0
    improvements: int = 0


@dataclass
class Completion:
    accepted: bool
    duplicate: bool
    member: Member | None = None
    waiters: tuple[str, ...] = ()
    new_best: bool = False
    refused: str = ""  # why a result was not accepted (said in the store's log)


def record_depot_best(member: Member, depot_best: dict[float, float]) -> bool:
    """Record a feasible member in its depot's best; whether it beat it by more than the
    improvement threshold (a depot's first feasible plan does)."""
    if not member.feasible:
        return False
    depot = member.params[-1]
    prev = depot_best.get(depot)
    depot_best[depot] = member.objective_min if prev is None else min(prev, member.objective_min)
    return prev is None or member.objective_min < prev - IMPROVEMENT_MIN


class MemoryStore:
    """The store's logic with its state in memory; the base of the SQLite backend."""

    def __init__(self, config: RunConfig, now: float | None = None) -> None:
        self.config = config
        self.started_at = time.time() if now is None else now
        self.clock = self.started_at  # the latest time a command was given: what the run has used
        self.saved_clock = self.clock  # when check_stop last saved it
        self.jobs: dict[int, JobState] = {}
        self.queue = JobQueue(self.jobs)  # the queued and leased ones; their status changes there
        self.job_of_key: dict[str, int] = {}
        self.archive: dict[str, Member] = {}
        self.evaluations: dict[str, dict] = {}
        self.population: set[str] = set()
        self.feasible_members = 0  # of the population, kept as it changes: the stats' count every tick
        self.agents: dict[str, AgentStats] = {}
        self.history: list[dict] = []
        self.best_key: str | None = None
        self.last_improvement_eval = 0  # the last evaluation that improved a depot's best
        self.counted = 0  # the evaluations that fill convergence rounds (``patient_kinds``)
        self.counted_at_improvement = 0  # ``counted`` at the last improvement
        self.depot_best: dict[float, float] = {}  # depot -> its best feasible objective
        self.seq = 0
        self.next_job_id = 1
        self.stop_reason: str | None = None
        self.leases = 0
        self.served: dict[str, int] = {}  # agent -> the lease count at its last lease

    # -- persistence hooks (no-ops in memory) --------------------------------------------
    def _save_job(self, job: JobState) -> None: ...
    def _save_result(self, member: Member, evaluation: dict) -> None: ...
    def _save_population(self, added: list[str], removed: list[str]) -> None: ...
    def _save_agent(self, agent: str) -> None: ...
    def _save_meta(self) -> None: ...
    def _save_history(self, entry: dict) -> None: ...
    def _commit(self) -> None: ...

    # -- queries ---------------------------------------------------------------------
    @property
    def lease_s(self) -> float:
        """How long a worker holds a job: the run's ``lease_s``, or, where the inner solver runs
        to a wall-time limit, that limit and LEASE_MARGIN_S more if longer. Why: with a 45 s
        limit every job's 30 s lease ran out while its worker, alive, was still solving, and a
        second worker solved it again (a review's finding). A deterministic solve is bounded by
        its budget, not a time, and takes well under a second at the scenarios' budgets; a
        longer one is held by its worker's renewals (``renew``)."""
        solver = self.config.scenario.get("solver", {})
        if solver.get("mode") == "wall_time":
            return max(self.config.lease_s, float(solver.get("time_limit_s", 0.0)) + LEASE_MARGIN_S)
        return self.config.lease_s

    @property
    def evaluated(self) -> int:
        return len(self.archive)

    @property
    def stopped(self) -> bool:
        return self.stop_reason is not None

    def best(self) -> Member | None:
        return self.archive.get(self.best_key) if self.best_key else None

    def last_progress(self) -> Member | None:
        """The plan of the last entry in the history of the best: progress is a gain of more than
        IMPROVEMENT_MIN over it, not over the best, which also moves by smaller steps (three
        gains of 0.005 are progress at the third)."""
        return self.archive.get(self.history[-1]["key"]) if self.history else None

    def members(self) -> list[Member]:
        """The population, sorted best first."""
        return sort_members([self.archive[k] for k in self.population])

    def counts(self) -> tuple[int, int]:
        return len(self.queue.queued), len(self.queue.leased)

    def elapsed(self, now: float | None = None) -> float:
        return (time.time() if now is None else now) - self.started_at

    def _seen(self, now: float) -> None:
        self.clock = max(self.clock, now)

    # -- commands --------------------------------------------------------------------
    def submit(
        self, agent: str, kind: str, plans: list[tuple[str, list[float]]], priority: int = 0
    ) -> list[SubmitItem]:
        """Queue canonical plans (key, params); answer known ones from the archive."""
        stats = self.agents.setdefault(agent, AgentStats(kind))
        out = []
        for key, params in plans:
            stats.asked += 1
            if key in self.archive:
                out.append(SubmitItem(key=key, member=self.archive[key]))
                continue
            job_id = self.job_of_key.get(key)
            if job_id is None:
                job = JobState(self.next_job_id, key, list(params), agent, priority=priority)
                self.next_job_id += 1
                self.jobs[job.job_id] = job
                self.job_of_key[key] = job.job_id
                self.queue.add(job)
            else:
                job = self.jobs[job_id]
            self.queue.raise_priority(job, priority)
            job.waiters.add(agent)
            self._save_job(job)
            out.append(SubmitItem(key=key))
        self._save_agent(agent)
        self._save_meta()
        self._commit()
        return out

    def lease(self, worker: str, now: float) -> Job | None:
        """The most urgent queued job (priority, then the agent served least recently, then
        the oldest), leased to ``worker`` for the run's lease time."""
        if self.stopped:
            return None
        self.expire_leases(now)
        if not self.queue.queued:
            return None
        budget = self.config.max_evals
        if budget is not None and self.evaluated + len(self.queue.leased) >= budget:
            return None  # the budget is out once these are in: a run ends at max_evals, not past it
        job = self.queue.next(self.served)
        assert job is not None  # a queued job is in its agent's heap
        self.served[job.agent] = self.leases
        self.leases += 1
        self.queue.lease(job)
        job.worker = worker
        job.lease_until = now + self.lease_s
        job.attempt += 1
        self._save_job(job)
        self._commit()
        return Job(job_id=job.job_id, key=job.key, params=job.params, attempt=job.attempt)

    def relet(self, workers: set[str], now: float) -> int:
        """A lease from ``now`` for every job leased to one of ``workers``: a restarted store's
        online workers, whose leases may have run out while it was away; each is still solving
        its job or offering the result, and would otherwise see it solved again elsewhere."""

        def let(job: JobState) -> None:
            job.lease_until = now + self.lease_s
            self._save_job(job)

        return self._each_leased(lambda j: j.worker in workers, let)

    def renew(self, job_id: int, worker: str, now: float) -> bool:
        """Job ``job_id`` held by ``worker`` a lease longer from ``now``; False if it is not
        leased to that worker (done, or requeued: its lease ran out and another worker may hold
        it). A lease run out but not yet requeued is renewed: no one else holds the job."""
        self._seen(now)
        job = self.jobs.get(job_id)
        if job is None or job.status != "leased" or job.worker != worker:
            return False
        job.lease_until = now + self.lease_s
        self._save_job(job)
        self._commit()
        return True

    def expire_leases(self, now: float) -> int:
        self._seen(now)
        return self._each_leased(lambda j: j.lease_until < now, self._requeue)

    def release_worker(self, worker: str) -> int:
        """Requeue every job leased to a worker that is gone."""
        return self._each_leased(lambda j: j.worker == worker, self._requeue)

    def _each_leased(self, where: Callable[[JobState], bool], do: Callable[[JobState], None]) -> int:
        """``do`` to every leased job ``where`` holds for, committed once: how many."""
        jobs = [j for j in self.queue.leased_jobs() if where(j)]
        for job in jobs:
            do(job)
        if jobs:
            self._commit()
        return len(jobs)

    def _requeue(self, job: JobState) -> None:
        self.queue.requeue(job)
        job.worker, job.lease_until = None, 0.0
        self._save_job(job)

    def complete(self, job_id: int, key: str, evaluation: dict, now: float) -> Completion:
        """Record a job's result once; a repeat or a stray is acknowledged and ignored."""
        self._seen(now)
        job = self.jobs.get(job_id)
        if job is None or job.key != key or evaluation.get("key") != key:
            why = (
                f"no job {job_id}"
                if job is None
                else f"job {job_id} is of {job.key}"
                if job.key != key
                else f"the evaluation is of {evaluation.get('key')!r}"
            )
            return Completion(accepted=False, duplicate=False, refused=f"a result for {key}: {why}")
        if job.status == "done" or key in self.archive:
            return Completion(accepted=True, duplicate=True)
        member = member_from_evaluation(evaluation, job.agent, self.elapsed(now), self.evaluated + 1)
        self.queue.done(job)
        job.worker = None
        self.archive[key] = member
        self.evaluations[key] = evaluation
        self.population.add(key)
        self.feasible_members += member.feasible
        self.job_of_key.pop(key, None)
        self.counted += self._counts(member)
        if record_depot_best(member, self.depot_best):
            self.last_improvement_eval = self.evaluated
            self.counted_at_improvement = self.counted
        # The best follows the ranking (0.01 min steps, then the tie-break), so the result's best
        # is the sorted population's first; progress is a new best more than IMPROVEMENT_MIN
        # better than the last recorded progress.
        becomes_best = self.best_key is None or self._ranks_before_best(member)
        if becomes_best:
            self.best_key = key
        new_best = becomes_best and improves(member, self.last_progress())
        if new_best:
            self.agents.setdefault(job.agent, AgentStats("unknown")).improvements += 1
            entry = {
                "t_s": member.created_s,
                "evaluations": self.evaluated,
                "objective_min": member.objective_min,
                "agent": job.agent,
                "key": key,
            }
            self.history.append(entry)
            self._save_history(entry)
            self._save_agent(job.agent)
        self.seq += 1
        self._save_job(job)
        self._save_result(member, evaluation)
        self._save_population([key], [])
        self._save_meta()
        self._commit()
        return Completion(True, False, member, tuple(sorted(job.waiters)), new_best)

    def _counts(self, member: Member) -> int:
        """1 if ``member``'s evaluation fills a convergence round, 0 if its agent is patient."""
        stats = self.agents.get(member.agent)
        return int(stats is None or stats.kind not in self.config.patient_kinds)

    def _ranks_before_best(self, member: Member) -> bool:
        return member_rank(member) < member_rank(self.best())

    def remove(self, keys: list[str], agent: str | None = None, kind: str = "destroyer") -> list[str]:
        if agent is not None and agent not in self.agents:
            self.agents[agent] = AgentStats(kind)
            self._save_agent(agent)
        gone = list(dict.fromkeys(k for k in keys if k in self.population))  # a key named twice, once
        if not gone:
            return []
        self.population.difference_update(gone)
        self.feasible_members -= sum(self.archive[k].feasible for k in gone)
        self.seq += 1
        self._save_population([], gone)
        self._save_meta()
        self._commit()
        return gone

    def check_stop(self, now: float) -> str | None:
        """Stop the run at convergence or a limit; returns the reason once stopped."""
        self._seen(now)
        if self.clock - self.saved_clock >= CLOCK_SAVE_S:  # a resume loses at most this of it
            self.saved_clock = self.clock
            self._save_meta()
            self._commit()
        if self.stop_reason is None:
            c = self.config
            best = self.best()
            if c.max_evals is not None and self.evaluated >= c.max_evals:
                self.stop("max_evals reached")
            elif c.max_minutes is not None and self.elapsed(now) >= c.max_minutes * 60:
                self.stop(f"max_minutes reached ({c.max_minutes:g} min)")
            elif best is not None and best.feasible and (why := self._converged()):
                self.stop(f"converged: no improvement in {why}")
        return self.stop_reason

    def _converged(self) -> str | None:
        """The rounds without improvement that end the run, said as its stop reason (None
        while there are fewer): ``rounds`` of the evaluations the patient kinds did not ask,
        or PATIENCE_BOUND times as many of all of them."""
        c, n = self.config, self.config.population_size
        if self.counted - self.counted_at_improvement >= c.rounds * n:
            uncounted = "/".join(c.patient_kinds)
            return f"{c.rounds} rounds of {n} evaluations" + (
                f" (not counting the {uncounted} agents')" if uncounted else ""
            )
        if self.evaluated - self.last_improvement_eval >= PATIENCE_BOUND * c.rounds * n:
            return f"{PATIENCE_BOUND * c.rounds} rounds of {n} evaluations (every agent's)"
        return None

    def stop(self, reason: str) -> None:
        if self.stop_reason is None:
            self.stop_reason = reason
            self._save_meta()
            self._commit()
