"""Pydantic models of a scenario: roads, targets, vehicles, stop ranges, solver defaults.

A scenario is validated once, at load time, into a frozen object; everything
downstream takes that object, never a path or a dict.
"""

from __future__ import annotations

from functools import cached_property
from typing import TYPE_CHECKING, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

if TYPE_CHECKING:
    from scenarios.geometry import RoadNetwork

Branch = Literal["home", "b1", "b2"]
BRANCHES: tuple[Branch, ...] = ("home", "b1", "b2")


class _Frozen(BaseModel):
    # NaN and infinity pass every bound (a comparison with NaN is false): refused at load,
    # with the field named, rather than evaluated into a "feasible" plan of nan kJ.
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class UAVSettings(_Frozen):
    """The UAV's physics (the paper's defaults)."""

    speed_mps: float = Field(10.0, gt=0)
    capacity_kj: float = Field(287.7, gt=0)
    power_coeffs: tuple[float, float, float, float] = (0.0461, -0.5834, -1.8761, 229.6)
    """P(v) = c0 v^3 + c1 v^2 + c2 v + c3, in W."""
    recharge_power_w: float = Field(311.0, gt=0)

    @property
    def power_w(self) -> float:
        c0, c1, c2, c3 = self.power_coeffs
        v = self.speed_mps
        return c0 * v**3 + c1 * v**2 + c2 * v + c3

    @property
    def energy_kj_per_km(self) -> float:
        return self.power_w / self.speed_mps  # W / (m/s) = J/m = kJ/km

    @property
    def recharge_time_s(self) -> float:
        """A recharge is a fixed service time that refills fully."""
        return self.capacity_kj * 1000.0 / self.recharge_power_w

    @property
    def range_km(self) -> float:
        return self.capacity_kj / self.energy_kj_per_km

    @model_validator(mode="after")
    def _positive_power(self) -> UAVSettings:
        if self.power_w <= 0:
            raise ValueError(f"uav.power_coeffs give P({self.speed_mps}) = {self.power_w} W; need > 0")
        return self


class UGVSettings(_Frozen):
    """The UGV's physics (the paper's defaults)."""

    speed_mps: float = Field(4.0, gt=0)
    capacity_mj: float = Field(25.01, gt=0)
    drive_power_coeffs: tuple[float, float] = (464.8, 356.3)
    """P(v) = c0 v + c1, in W."""
    parked_power_w: float = Field(200.0, ge=0)

    @property
    def drive_power_w(self) -> float:
        return self.drive_power_coeffs[0] * self.speed_mps + self.drive_power_coeffs[1]


class StopRange(_Frozen):
    """A UGV stop's range: the road section between two road points of one branch."""

    branch: Branch
    orders: tuple[int, int]

    @field_validator("orders")
    @classmethod
    def _ordered(cls, v: tuple[int, int]) -> tuple[int, int]:
        if v[0] < 0 or v[1] < v[0]:
            raise ValueError(f"orders must be 0 <= first <= last, got {list(v)}")
        return v


class OffRoadTarget(_Frozen):
    """A target away from the roads: only the UAV can cover it."""

    id: str = Field(min_length=1)
    x_km: float
    y_km: float


class SolverSettings(_Frozen):
    """How the inner (UAV routing) problem is solved.

    ``mode = "deterministic"`` bounds the guided local search by a number of
    solutions (``budget``) instead of wall time, so the same input gives the same
    answer; ``"wall_time"`` runs it for ``time_limit_s``.
    """

    mode: Literal["deterministic", "wall_time"] = "deterministic"
    budget: int = Field(30, ge=1, le=1_000_000)
    time_limit_s: float = Field(0.5, gt=0, le=3600)
    copies: int = Field(6, ge=1, le=20)
    first_solution: str = "PARALLEL_CHEAPEST_INSERTION"
    metaheuristic: str = "GUIDED_LOCAL_SEARCH"
    objective: Literal["gap", "mission_time"] = "gap"
    warm_start: bool = True
    """Start the search from the recharge-skeleton construction (see inner_solver.construct)."""

    @field_validator("first_solution")
    @classmethod
    def _known_first_solution(cls, v: str) -> str:
        from ortools.constraint_solver import routing_enums_pb2 as enums

        if v not in enums.FirstSolutionStrategy.Value.keys():  # noqa: SIM118
            raise ValueError(f"unknown first-solution strategy {v!r}")
        return v

    @field_validator("metaheuristic")
    @classmethod
    def _known_metaheuristic(cls, v: str) -> str:
        from ortools.constraint_solver import routing_enums_pb2 as enums

        if v not in enums.LocalSearchMetaheuristic.Value.keys():  # noqa: SIM118
            raise ValueError(f"unknown metaheuristic {v!r}")
        return v


class Roads(_Frozen):
    """Three branches meeting at a junction, each a list of (x_km, y_km) points.

    ``home`` runs from Depot 1 (its first point) to the junction (its last point);
    ``b1`` and ``b2`` run outward from the junction, junction excluded; their last
    points are Depots 2 and 3.
    """

    home: list[tuple[float, float]] = Field(min_length=2)
    b1: list[tuple[float, float]] = Field(min_length=1)
    b2: list[tuple[float, float]] = Field(min_length=1)


class Scenario(_Frozen):
    """One scenario: the road network, the targets, the vehicles and the search box."""

    name: str = Field(min_length=1)
    description: str = ""
    roads: Roads
    targets: list[OffRoadTarget] = []
    stop1: StopRange
    stop2: StopRange
    wait_min: tuple[float, float] = (2.0, 50.0)
    uav: UAVSettings = UAVSettings()
    ugv: UGVSettings = UGVSettings()
    solver: SolverSettings = SolverSettings()

    @field_validator("wait_min")
    @classmethod
    def _wait_range(cls, v: tuple[float, float]) -> tuple[float, float]:
        if v[0] < 0 or v[1] < v[0]:
            raise ValueError(f"wait_min must be 0 <= low <= high, got {list(v)}")
        if any(w != int(w) for w in v):
            raise ValueError(f"wait_min must be whole minutes (a plan's waits are), got {list(v)}")
        return v

    @model_validator(mode="after")
    def _consistent(self) -> Scenario:
        for label, rng in (("stop1", self.stop1), ("stop2", self.stop2)):
            n = len(getattr(self.roads, rng.branch))
            if rng.orders[1] >= n:
                raise ValueError(
                    f"{label}.orders {list(rng.orders)}: branch {rng.branch} has orders 0..{n - 1}"
                )
        ids = [t.id for t in self.targets]
        if len(set(ids)) != len(ids):
            raise ValueError(f"targets: duplicate ids in {ids}")
        clash = [i for i in ids if ":" in i and i.split(":")[0] in BRANCHES]
        if clash:
            raise ValueError(f"targets: ids {clash} collide with road-target ids (branch:order)")
        return self

    @cached_property
    def network(self) -> RoadNetwork:
        from scenarios.geometry import RoadNetwork

        return RoadNetwork.from_roads(self.roads)
