"""The team in lockstep: the same agents and store rules in one process, taking turns, one
evaluation at a time. The asynchronous team's order of work depends on timing, so two runs
with one seed differ; in lockstep a run with a seed and an evaluation budget repeats itself
exactly (in the inner solver's deterministic mode, and without a wall-time limit), which is
what a test, a bug report or a comparison of two versions of an agent needs."""

from __future__ import annotations

import json
import logging
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from agents.evaluators import evaluate_safely, make_evaluator
from agents.run import AGENT_KINDS, Progress, _interrupt, build_result
from agents.search import Agent, ParamSpace, make_agent
from inner_solver import canonical_plan
from inner_solver.plan import ParamError
from population_store.protocol import Member, RunConfig, Stats
from population_store.ranking import sort_members
from population_store.sqlite_store import SqliteStore
from scenarios import Scenario

log = logging.getLogger(__name__)

WORKER = "lockstep-worker"
STALLED_TURNS = 3  # rounds of turns (a turn each) without a new evaluation or removal: stop


class LocalContext:
    """The Context of one agent over the in-process store: evaluate() solves its candidates
    in order before it returns, as a single worker would."""

    def __init__(
        self,
        store: SqliteStore,
        scenario: Scenario,
        kind: str,
        agent_id: str,
        rng: np.random.Generator,
        evaluate: Callable[[str, list[float]], dict],
    ) -> None:
        self.store, self.scenario, self.kind, self.agent_id = store, scenario, kind, agent_id
        self.space = ParamSpace.of(scenario)
        self.capacity = store.config.population_size
        self.rng = rng
        self.priority = 0  # taking turns, the lockstep has no queue to put a job first in
        self._evaluate = evaluate

    def population(self) -> list[Member]:
        return sort_members(self.store.members())

    def evaluate(self, candidates: list[list[float]]) -> list[Member | None]:
        if self.store.stopped:
            return [None] * len(candidates)
        keys: list[str | None] = []
        plans = []
        for raw in candidates:
            try:
                plan = canonical_plan(self.scenario, raw)
            except ParamError as exc:
                log.warning("%s: rejected %s: %s", self.agent_id, raw, exc)
                keys.append(None)
                continue
            keys.append(plan.key)
            plans.append((plan.key, [float(v) for v in plan.params]))
        self.store.submit(self.agent_id, self.kind, plans)
        while not self.store.stopped and (job := self.store.lease(WORKER, time.time())) is not None:
            result = evaluate_safely(self._evaluate, job.key, job.params)
            self.store.complete(job.job_id, job.key, result, time.time())
            self.store.check_stop(time.time())
        return [self.store.archive.get(k) if k else None for k in keys]

    def remove(self, keys: list[str], reason: str) -> int:
        gone = self.store.remove(keys, agent=self.agent_id)
        if gone:
            log.info("%s removed %d member(s): %s", self.agent_id, len(gone), reason)
        return len(gone)

    def stop(self, reason: str) -> None:
        self.store.stop(reason)

    def wait_for_change(self, timeout_s: float) -> None:
        """Nothing changes while an agent waits its turn: return at once."""


def run_lockstep(
    config: RunConfig,
    out: Path,
    kinds: tuple[str, ...],
    evaluator: str = "inner",
    on_turn: Callable[[SqliteStore], None] | None = None,
) -> Path:
    """Run the agents of ``kinds`` in turns until the store stops the run; returns the database.

    The next turn goes to the agent that has had the fewest evaluations, as workers shared
    among the agents would give them: with a turn each in a fixed order, the polish (40
    evaluations a step) took about 85% of a run's evaluations and the GA (4 a step) under 10%
    (measured on scenario 3), unlike any asynchronous run."""
    out.mkdir(parents=True, exist_ok=True)
    db = out / "store.sqlite"
    store = SqliteStore(db, config)
    try:
        scenario = Scenario.model_validate(config.scenario)
        evaluate = make_evaluator(evaluator, config.scenario)
        team: list[tuple[Agent, LocalContext]] = []
        for i, kind in enumerate(kinds):
            agent, rng = make_agent(kind, config.seed, config)
            ctx = LocalContext(store, scenario, kind, f"{kind}-{i}", rng, evaluate)
            team.append((agent, ctx))
        clock = [0] * len(team)  # evaluations each agent has had, or waited for
        idle = 0
        while not store.stopped:
            i = min(range(len(team)), key=lambda j: (clock[j], j))  # the least served goes next
            agent, ctx = team[i]
            before = (store.evaluated, store.seq)
            agent.step(ctx)
            spent = store.evaluated - before[0]
            # An agent that had nothing to do waits until another has had one evaluation more.
            clock[i] = (
                clock[i] + spent
                if spent
                else min((c for j, c in enumerate(clock) if j != i), default=clock[i]) + 1
            )
            if on_turn is not None:
                on_turn(store)
            idle = idle + 1 if (store.evaluated, store.seq) == before else 0
            if idle >= STALLED_TURNS * len(team):
                store.stop(f"stalled: {STALLED_TURNS} rounds of turns without new work")
    finally:
        store.close()
    return db


def stats_of(store: SqliteStore, started: float) -> Stats:
    elapsed = time.monotonic() - started
    members = store.members()
    return Stats(
        run=store.config.run,
        elapsed_s=elapsed,
        evaluations=store.evaluated,
        queued=0,
        in_flight=0,
        evals_per_s=store.evaluated / elapsed if elapsed > 0 else 0.0,
        population=len(members),
        feasible=sum(m.feasible for m in members),
        best=store.best(),
        stopped=store.stopped,
        stop_reason=store.stop_reason,
    )


def lockstep_team(
    config: RunConfig,
    out: Path,
    kinds: tuple[str, ...] = AGENT_KINDS,
    evaluator: str = "inner",
    progress: bool = True,
) -> dict:
    """``ateams run --lockstep``: as run_team, with the same progress lines and result file;
    Ctrl-C or SIGTERM ends it with the result so far, marked interrupted."""
    started = time.monotonic()
    signal.signal(signal.SIGTERM, _interrupt)
    interrupted = False
    db = out / "store.sqlite"
    with Progress(enabled=progress) as show:
        try:
            run_lockstep(config, out, kinds, evaluator, lambda s: show.update(stats_of(s, started)))
        except KeyboardInterrupt:
            interrupted = True
            print("interrupted: the result so far is kept", file=sys.stderr)
    result = build_result(db, time.monotonic() - started, interrupted)
    (out / "result.json").write_text(json.dumps(result, indent=2) + "\n")
    return result
