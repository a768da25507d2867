"""The agents' search logic: plain objects, testable without a bus. Registered in one place."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from agents.search.base import Agent, Context, penalised
from agents.search.baseline import BaselineGA
from agents.search.compass import CompassImprover
from agents.search.constructor import Constructor
from agents.search.destroyer import Destroyer, to_remove
from agents.search.ga import GAImprover
from agents.search.nelder_mead import NelderMeadImprover
from agents.search.space import ParamSpace
from agents.search.sweep import StopSweepImprover
from population_store.protocol import RunConfig

AGENTS: dict[str, Callable[[int], Agent]] = {
    "constructor": lambda seed: Constructor(seed),
    "ga": lambda seed: GAImprover(),
    "nm": lambda seed: NelderMeadImprover(),
    "compass": lambda seed: CompassImprover(),
    "sweep": lambda seed: StopSweepImprover(),
    "destroyer": lambda seed: Destroyer(),
    "baseline": lambda seed: BaselineGA(seed),
}


def make_agent(
    kind: str, seed: int, config: RunConfig, instance: int = 0
) -> tuple[Agent, np.random.Generator]:
    """An agent of ``kind`` set up for the run, and the random generator its context gets:
    one recipe for the bus process and the lockstep team, so both draw the same numbers.
    ``instance`` tells apart agents of one kind in one run: instance 0 draws the seed's own
    numbers, another one numbers of its own. Why: two NMs of one seed built the same simplex
    from the same start, every plan of the second a duplicate (a review's finding)."""
    if instance:
        seed = int(np.random.SeedSequence([seed, instance]).generate_state(1)[0])
    agent = AGENTS[kind](seed)
    if hasattr(agent, "configure"):
        agent.configure(config)
    return agent, np.random.default_rng([seed, sum(map(ord, kind))])


__all__ = ["AGENTS", "Agent", "Context", "ParamSpace", "make_agent", "penalised", "to_remove"]
