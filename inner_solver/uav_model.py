"""The UAV routing problem of one plan, as nodes and integer matrices.

Node 0 is the start depot, node 1 the end (the start depot again). Then the
UAV's targets, the two ride nodes (the UAV aboard the UGV at stop 1 / stop 2,
reached by riding), and ``copies`` optional recharge copies of each depot and
stop. Times are in deciseconds and energies in joules, rounded up so that a
route feasible in integers is feasible in exact arithmetic too.

Energy is a dimension of energy used since the last recharge: the transit of
an arc is its flight energy, minus the capacity when it leaves a recharge node;
slack 0..capacity everywhere; the cumul at every recharge node fixed to the
capacity. (The obvious pattern, slack only at recharge nodes, lets the solver
skip a full recharge and still get credit.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from functools import cached_property

import numpy as np

from inner_solver.plan import Plan
from inner_solver.ugv import UGVTimeline
from scenarios.model import Scenario
from scenarios.targets import TargetSpec

TIME_SCALE = 10  # deciseconds
START, END = 0, 1


class Kind(IntEnum):
    START = 0
    END = 1
    TARGET = 2
    RIDE = 3  # aboard the UGV at a stop, reached by riding: no landing, no service
    DEPOT = 4  # a recharge landing at a depot
    STOP = 5  # a recharge landing on the UGV at a stop


# Stations are where a recharge can happen: depots 1-3, stops 1-2.
STATIONS = ("depot1", "depot2", "depot3", "stop1", "stop2")


@dataclass(frozen=True)
class ModelLists:
    kind: list[int]
    recharge: list[bool]
    lo: list[int]
    hi: list[int]
    tmat: list[list[int]]
    fe: list[list[int]]
    ride: list[list[bool]]
    allowed: list[list[bool]]


@dataclass(frozen=True)
class UAVModel:
    """Everything the construction, the solver and the replay share about one plan."""

    kind: np.ndarray  # (n,) Kind
    station: np.ndarray  # (n,) index into STATIONS, -1 for targets and start/end
    xy: np.ndarray  # (n, 2) km
    target_ids: tuple[str, ...]  # the UAV's targets, nodes 2 .. 2+len-1
    lo: np.ndarray  # (n,) time window, deciseconds
    hi: np.ndarray
    service: np.ndarray  # (n,) deciseconds
    fly_time: np.ndarray  # (n, n) flight time, deciseconds, rounded up
    fly_energy: np.ndarray  # (n, n) flight energy, J, rounded up
    ride: np.ndarray  # (n, n) bool: the arc is a ride on the UGV
    allowed: np.ndarray  # (n, n) bool
    capacity: int  # J
    horizon: int  # T_UGV, deciseconds
    copies: int

    @property
    def n(self) -> int:
        return len(self.kind)

    @cached_property
    def recharge(self) -> np.ndarray:
        return self.kind >= int(Kind.RIDE)

    @cached_property
    def tmat(self) -> np.ndarray:
        return self.time_matrix()

    @cached_property
    def lists(self) -> ModelLists:
        """Plain-list copies for the Python loops of the construction (numpy scalars are slow)."""
        return ModelLists(
            kind=self.kind.tolist(),
            recharge=self.recharge.tolist(),
            lo=self.lo.tolist(),
            hi=self.hi.tolist(),
            tmat=self.tmat.tolist(),
            fe=self.fly_energy.tolist(),
            ride=self.ride.tolist(),
            allowed=self.allowed.tolist(),
        )

    def time_matrix(self) -> np.ndarray:
        """Transit times for the solver: service at the from-node plus flight; rides as below.

        A ride from the start or into a ride node is 0 (the ride node's window makes the UAV
        wait for the UGV); the ride home is 0, so the end node's time is the last landing.
        """
        t = self.service[:, None] + self.fly_time
        t = np.where(self.ride, 0, t)
        from_stop = self.kind == Kind.STOP
        t[np.ix_(from_stop, self.kind == Kind.RIDE)] = self.service[from_stop][:, None]
        return np.where(self.allowed, t, 10 * self.horizon + 1)

    def energy_matrix(self) -> np.ndarray:
        e = np.where(self.ride, 0, self.fly_energy)
        e = e - np.where(self.recharge, self.capacity, 0)[:, None]
        return np.where(self.allowed, e, 10 * self.capacity + 1)


def build_model(
    scenario: Scenario,
    plan: Plan,
    ugv: UGVTimeline,
    targets: list[TargetSpec],
    copies: int,
) -> UAVModel:
    covered = set(ugv.covered)
    mine = [t for t in targets if t.id not in covered]
    net = scenario.network
    start_xy = net.xy(ugv.start)
    station_xy = [net.xy(net.depot_pos(d)) for d in (1, 2, 3)] + [plan.stop1_xy, plan.stop2_xy]
    t_rech = math.ceil(scenario.uav.recharge_time_s * TIME_SCALE)
    horizon = math.floor(ugv.end_s * TIME_SCALE)
    win = {
        "depot": (0, horizon),
        3: (math.ceil(ugv.arrive1_s * TIME_SCALE), math.floor(ugv.window_end1_s * TIME_SCALE)),
        4: (math.ceil(ugv.arrive2_s * TIME_SCALE), math.floor(ugv.window_end2_s * TIME_SCALE)),
    }
    ride_win = {
        3: (math.ceil(ugv.arrive1_s * TIME_SCALE), math.floor(ugv.leave1_s * TIME_SCALE)),
        4: (math.ceil(ugv.arrive2_s * TIME_SCALE), math.floor(ugv.leave2_s * TIME_SCALE)),
    }
    kind = [Kind.START, Kind.END] + [Kind.TARGET] * len(mine) + [Kind.RIDE, Kind.RIDE]
    station = [-1, -1] + [-1] * len(mine) + [3, 4]
    xy = [start_xy, start_xy] + [(t.x_km, t.y_km) for t in mine] + station_xy[3:]
    lo = [0, 0] + [0] * len(mine) + [ride_win[3][0], ride_win[4][0]]
    hi = [0, horizon] + [horizon] * len(mine) + [ride_win[3][1], ride_win[4][1]]
    service = [0, 0] + [0] * len(mine) + [0, 0]
    for s in range(5):
        for _ in range(copies):
            kind.append(Kind.DEPOT if s < 3 else Kind.STOP)
            station.append(s)
            xy.append(station_xy[s])
            w = win["depot"] if s < 3 else win[s]
            lo.append(w[0])
            hi.append(w[1])
            service.append(t_rech)
    kind_a = np.array(kind, dtype=np.int64)
    station_a = np.array(station, dtype=np.int64)
    xy_a = np.array(xy, dtype=float)
    dist_m = np.hypot(*(xy_a[:, None, :] - xy_a[None, :, :]).transpose(2, 0, 1)) * 1000.0
    uav = scenario.uav
    fly_time = np.ceil(dist_m / uav.speed_mps * TIME_SCALE - 1e-9).astype(np.int64)
    fly_energy = np.ceil(dist_m * uav.energy_kj_per_km - 1e-9).astype(np.int64)  # J/m == kJ/km
    ride, allowed = _arcs(kind_a, station_a)
    return UAVModel(
        kind=kind_a,
        station=station_a,
        xy=xy_a,
        target_ids=tuple(t.id for t in mine),
        lo=np.array(lo, dtype=np.int64),
        hi=np.array(hi, dtype=np.int64),
        service=np.array(service, dtype=np.int64),
        fly_time=fly_time,
        fly_energy=fly_energy,
        ride=ride,
        allowed=allowed,
        capacity=math.floor(uav.capacity_kj * 1000),
        horizon=horizon,
        copies=copies,
    )


def _arcs(kind: np.ndarray, station: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which arcs are rides, and which arcs exist at all.

    Rides: start -> ride node 1 or 2; a stop-1 landing -> ride node 2; a stop landing -> end
    (the ride home). Every other arc is a flight, except into the start, out of the end,
    into a ride node other than by riding, and from a ride node straight to the end.
    """
    n = len(kind)
    is_ride_node = kind == Kind.RIDE
    ride = np.zeros((n, n), dtype=bool)
    ride[START, is_ride_node] = True
    stop1_land = (kind == Kind.STOP) & (station == 3)
    ride2 = is_ride_node & (station == 4)
    ride[np.ix_(stop1_land, ride2)] = True
    ride[kind == Kind.STOP, END] = True
    allowed = np.ones((n, n), dtype=bool)
    allowed[:, START] = False
    allowed[END, :] = False
    allowed[:, is_ride_node] = ride[:, is_ride_node]
    allowed[is_ride_node, END] = False
    np.fill_diagonal(allowed, False)
    allowed[START, END] = True  # nothing for the UAV to do
    return ride, allowed
