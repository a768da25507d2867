"""What an agent's search logic sees: a small context, so it runs with or without a bus."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from agents.search.space import ParamSpace
from population_store.protocol import Member


class Context(Protocol):
    """The capabilities the process wrapper (or a test) gives an agent."""

    space: ParamSpace
    capacity: int
    rng: np.random.Generator
    priority: int  # of the jobs evaluate() asks for (higher is leased first); an agent may set it

    def population(self) -> list[Member]:
        """The current population, sorted best first."""
        ...

    def evaluate(self, candidates: list[list[float]]) -> list[Member | None]:
        """Submit and wait; None for a candidate that was rejected (or when the run stopped)."""
        ...

    def remove(self, keys: list[str], reason: str) -> int: ...

    def stop(self, reason: str) -> None:
        """End the run (the GA baseline does, after its last generation)."""
        ...

    def wait_for_change(self, timeout_s: float) -> None:
        """Block until the population changes or the timeout passes."""
        ...


class Agent(Protocol):
    """An agent's search logic: one step of work per call."""

    kind: str
    # Optional: ``priority`` (int, default 0): the store leases higher-priority jobs first. The
    # process wrapper sets ctx.priority from it; an agent may change ctx.priority per step.

    def step(self, ctx: Context) -> None: ...


def penalised(m: Member | None) -> float:
    """A scalar to minimise: feasible objective, or infeasible plans far behind."""
    if m is None:
        return 1e9
    if m.feasible:
        return m.objective_min
    return 1e4 + 1e3 * m.dropped + 1e2 * m.ugv_over_mj + m.objective_min


def screened(over_mj: float) -> float:
    """``penalised`` of a plan the energy screen refused without evaluating it: the least an
    evaluation could give it (nothing dropped, a zero objective). It ranks after every feasible
    plan, and by how far over the energy it is among the infeasible ones."""
    return 1e4 + 1e2 * over_mj


WARMUP_EVALS = 12  # the constructor's first batch (8) and the GA's first children (4)


def warmed_up(pop: list[Member]) -> bool:
    """Whether the run has had WARMUP_EVALS evaluations (the latest member's index tells; a
    resumed run or an agent attached late has). A local search whose jobs go first and that
    started sooner would walk from the first feasible plan, whatever its depot, ahead of the
    constructor's first plans; in lockstep the NM's first turn comes after these twelve."""
    return any(m.eval_index >= WARMUP_EVALS for m in pop)
