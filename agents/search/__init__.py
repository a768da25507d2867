"""The agents' search logic: plain objects, testable without a bus. Registered in one place."""

from __future__ import annotations

from collections.abc import Callable

from agents.search.base import Agent, Context, penalised
from agents.search.baseline import BaselineGA
from agents.search.constructor import Constructor
from agents.search.destroyer import Destroyer, to_remove
from agents.search.ga import GAImprover
from agents.search.nelder_mead import NelderMeadImprover
from agents.search.space import ParamSpace

AGENTS: dict[str, Callable[[int], Agent]] = {
    "constructor": lambda seed: Constructor(seed),
    "ga": lambda seed: GAImprover(),
    "nm": lambda seed: NelderMeadImprover(),
    "destroyer": lambda seed: Destroyer(),
    "baseline": lambda seed: BaselineGA(seed),
}

__all__ = ["AGENTS", "Agent", "Context", "ParamSpace", "penalised", "to_remove"]
