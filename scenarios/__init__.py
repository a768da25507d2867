"""Scenarios: the road network, targets, vehicles and stop ranges, and their geometry."""

from scenarios.geometry import RoadNetwork, RoadPos
from scenarios.loader import ScenarioError, builtin_names, load_scenario, parse_scenario
from scenarios.model import Scenario, SolverSettings, StopRange, UAVSettings, UGVSettings
from scenarios.targets import TargetSpec, scenario_targets

__all__ = [
    "RoadNetwork",
    "RoadPos",
    "Scenario",
    "ScenarioError",
    "SolverSettings",
    "StopRange",
    "TargetSpec",
    "UAVSettings",
    "UGVSettings",
    "builtin_names",
    "load_scenario",
    "parse_scenario",
    "scenario_targets",
]
