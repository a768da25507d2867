"""The targets of a scenario: every road point but Depot 1 and the junction, plus off-road ones."""

from __future__ import annotations

from dataclasses import dataclass

from scenarios.geometry import RoadPos
from scenarios.model import Scenario


@dataclass(frozen=True)
class TargetSpec:
    """A target: its id (``branch:order`` for road points), position, and road position if any."""

    id: str
    x_km: float
    y_km: float
    road: RoadPos | None


def scenario_targets(scenario: Scenario) -> list[TargetSpec]:
    net = scenario.network
    out: list[TargetSpec] = []
    roads = scenario.roads
    for order, (x, y) in enumerate(roads.home):
        if 0 < order < len(roads.home) - 1:
            out.append(TargetSpec(f"home:{order}", x, y, net.order_pos("home", order)))
    for branch in ("b1", "b2"):
        for order, (x, y) in enumerate(getattr(roads, branch)):
            out.append(TargetSpec(f"{branch}:{order}", x, y, net.order_pos(branch, order)))
    out.extend(TargetSpec(t.id, t.x_km, t.y_km, None) for t in scenario.targets)
    return out
