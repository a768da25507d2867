"""Shared fixtures: built-in scenarios, small hand-made scenarios, and known plans."""

from __future__ import annotations

import os

import pytest

from scenarios import Scenario, load_scenario
from scenarios.model import SolverSettings

# The fault tests' evaluators (``raise``, ``die``), for this process and every one it starts.
os.environ["ATEAMS_TEST_EVALUATORS"] = "1"

# Plans known to be feasible at the default settings (found with bench/inner_solver.py).
FEASIBLE_PLANS = {
    "scenario1": [4.99, 11.65, 14.70, 4.02, 20, 20, 1],
    "scenario2": [12.715965, 5.974497, 8.628964, 9.70981, 6, 50, 3],
    "scenario3": [9.1, 9.4, 8.61, 9.9, 20, 30, 2],
}

FAST = SolverSettings(budget=10)

YARD_TOML = """
name = "yard"
[roads]
home = [[0.0, 0.0], [1.0, 0.0]]
b1 = [[3.0, 0.0], [5.0, 0.0]]
b2 = [[1.0, -2.0]]
[stop1]
branch = "b1"
orders = [0, 1]
[stop2]
branch = "b2"
orders = [0, 0]
[[targets]]
id = "tower"
x_km = 4.0
y_km = 2.0
"""
"""The README's example scenario file: a tiny user scenario with one off-road target."""


@pytest.fixture(scope="session")
def scenario1() -> Scenario:
    return load_scenario("scenario1")


def small_scenario(
    b1: list[tuple[float, float]],
    b2: list[tuple[float, float]],
    targets: list[dict] | None = None,
    home: list[tuple[float, float]] | None = None,
    stop1: tuple[int, int] = (0, 0),
    stop2: tuple[int, int] = (0, 0),
) -> Scenario:
    """A hand-made scenario: home from Depot 1 (0, 0) to the junction (1, 0) unless given."""
    return Scenario.model_validate(
        {
            "name": "small",
            "roads": {"home": home or [(0.0, 0.0), (1.0, 0.0)], "b1": b1, "b2": b2},
            "targets": targets or [],
            "stop1": {"branch": "b1", "orders": list(stop1)},
            "stop2": {"branch": "b2", "orders": list(stop2)},
        }
    )
