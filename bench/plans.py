"""Seeded random plans inside a scenario's parameter box (for benchmarks)."""

from __future__ import annotations

import random

from scenarios.model import Scenario


def random_plans(scenario: Scenario, n: int, seed: int) -> list[list[float]]:
    rng = random.Random(seed)
    net = scenario.network
    (ax, bx), (ay, by) = net.box(scenario.stop1)
    (cx, dx), (cy, dy) = net.box(scenario.stop2)
    lo, hi = scenario.wait_min
    return [
        [
            rng.uniform(ax, bx),
            rng.uniform(ay, by),
            rng.uniform(cx, dx),
            rng.uniform(cy, dy),
            rng.uniform(lo, hi),
            rng.uniform(lo, hi),
            rng.choice([1, 2, 3]),
        ]
        for _ in range(n)
    ]
