"""A resumed run's recorded settings against a command line's: which it ignores.

Why: a store resuming a run keeps the settings recorded when the run was created; one
restarted with a changed command line (a team file edited under a running hub) ran the old run
without a word.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from typing import Any

from population_store.protocol import RunConfig

LIMITS = ("max_evals", "max_minutes")
_SOLVER_OPTIONS = {"time_limit": ("mode", "time_limit_s"), "budget": ("mode", "budget")}


def _recorded_text(cfg: RunConfig, name: str) -> str:
    if name == "scenario":
        return str(cfg.scenario.get("name"))
    if name in _SOLVER_OPTIONS:
        s = cfg.scenario.get("solver", {})
        wall = s.get("mode") == "wall_time"
        return f"a {s.get('time_limit_s')} s time limit" if wall else f"budget {s.get('budget')}"
    value = getattr(cfg, name)
    if name == "patient_kinds":
        return ",".join(value) or "none"
    return "unset" if value is None else str(value)


def _setting_value(cfg: RunConfig, name: str, named: Collection[str]) -> Any:
    """What a setting decides, to compare: a solver option's mode and its figure; the scenario
    whole, less the solver keys a --time-limit or --budget beside it decides; the kinds as a set
    (the store asks only whether a kind is one)."""
    solver = cfg.scenario.get("solver", {})
    if name in _SOLVER_OPTIONS:
        return tuple(solver.get(k) for k in _SOLVER_OPTIONS[name])
    if name == "scenario":
        return _less_solver_keys(cfg.scenario, [o for o in _SOLVER_OPTIONS if o in named])
    if name == "patient_kinds":
        return set(cfg.patient_kinds)
    return getattr(cfg, name)


def _less_solver_keys(scenario: dict[str, Any], options: Collection[str]) -> dict[str, Any]:
    """A scenario less the solver keys the solver ``options`` (--budget, --time-limit) decide."""
    decided = {k for o in options for k in _SOLVER_OPTIONS[o]}
    solver = {k: v for k, v in scenario.get("solver", {}).items() if k not in decided}
    return {**scenario, "solver": solver}


def changed_settings(given: RunConfig, recorded: RunConfig, named: Mapping[str, str]) -> list[str]:
    """The settings ``named`` (RunConfig's by option name, each with its text as given on a
    command line) whose value in ``given`` is not the recorded run's, each as ``--option text
    (recorded: value)``."""
    out = []
    for name, text in named.items():
        if _setting_value(given, name, named) == _setting_value(recorded, name, named):
            continue
        was = _recorded_text(recorded, name)
        if name == "scenario" and given.scenario.get("name") == was:
            # the same scenario but for its budget or time limit (a run created with a --budget
            # or --time-limit not given again): say the recorded one; else the contents changed
            same = _less_solver_keys(given.scenario, _SOLVER_OPTIONS) == _less_solver_keys(
                recorded.scenario, _SOLVER_OPTIONS
            )
            was += f" with {_recorded_text(recorded, 'budget')}" if same else ", its contents differ"
        out.append(f"--{name.replace('_', '-')} {text} (recorded: {was})")
    return out


def kept_limits(recorded: RunConfig, named: Collection[str]) -> list[str]:
    """The recorded run's limits that a command line resuming it does not give, each as
    ``--option value``: kept, and to be said. Why: a team file whose ``max_evals`` was removed
    resumed its run with the recorded limit without a word (the launcher passes only the limits
    it has, so the store could not tell a limit removed from one never set)."""
    return [
        f"--{n.replace('_', '-')} {getattr(recorded, n)}"
        for n in LIMITS
        if getattr(recorded, n) is not None and n not in named
    ]
