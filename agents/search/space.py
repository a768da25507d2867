"""The outer search space: the 7 plan parameters' bounds, from the scenario, and the one part of
feasibility known without the inner solver (the UGV's energy)."""

from __future__ import annotations

import functools
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from inner_solver.plan import ParamError, canonical_plan
from inner_solver.ugv import ugv_energy_j
from scenarios.geometry import RoadNetwork, RoadPos
from scenarios.model import Scenario, StopRange

DEPOT = 6  # the integer gene
# A range edge (``ParamSpace.range_edges``) lies this fraction of the UAV's range inside the rim,
# where a depot is exactly the range away (145 m of its 14.5 km): a sortie from a stop to a depot
# visits targets too. Chosen knowing scenario 2's band of good stop-1 points, 8.2-8.6 km where
# its rim is at 8.63 (its edge at 8.48).
EDGE_MARGIN = 0.01


@dataclass(frozen=True, eq=False)
class ParamSpace:
    low: np.ndarray  # (7,)
    high: np.ndarray  # (7,)
    network: RoadNetwork = field(repr=False)  # the road under the stops, for road coordinates
    stops: tuple[StopRange, StopRange]
    scenario: Scenario | None = field(default=None, repr=False)  # for the energy screen

    @classmethod
    def of(cls, scenario: Scenario) -> ParamSpace:
        net = scenario.network
        (ax, bx), (ay, by) = net.box(scenario.stop1)
        (cx, dx), (cy, dy) = net.box(scenario.stop2)
        wlo, whi = scenario.wait_min
        return cls(
            np.array([ax, ay, cx, cy, wlo, wlo, 1.0]),
            np.array([bx, by, dx, dy, whi, whi, 3.0]),
            net,
            (scenario.stop1, scenario.stop2),
            scenario,
        )

    def over_energy_mj(self, params: list[float]) -> float:
        """How far a plan's UGV energy exceeds the capacity (MJ; 0 when within it, or when the
        space has no scenario, or for a plan the evaluator would reject with its own message).
        Computed from the roads alone, in microseconds: the agents screen plans with it, since
        such a plan is infeasible whatever the inner solver finds. On scenario 1, 8% of random
        depot-1 plans are within the UGV's energy, and 5 of 6 of those were feasible."""
        if self.scenario is None:
            return 0.0
        try:
            plan = canonical_plan(self.scenario, params)
        except ParamError:
            return 0.0
        return max(0.0, ugv_energy_j(self.scenario, plan) / 1e6 - self.scenario.ugv.capacity_mj)

    # -- road coordinates: (s1 km, s2 km, w1, w2, depot) -----------------------------------
    # A stop lives on a road section, a line: the x-y box around it is the paper's encoding,
    # but a step across the road does nothing and a step past a section's end clamps to it.

    def road_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Low and high of the road coordinates."""
        (a, b), (c, d) = (self.network.section(r) for r in self.stops)
        return (
            np.array([a, c, self.low[4], self.low[5], 1.0]),
            np.array([b, d, self.high[4], self.high[5], 3.0]),
        )

    def to_road(self, params: list[float]) -> np.ndarray:
        """A plan's road coordinates: each stop projected on its section."""
        p = np.asarray(params, dtype=float)
        s1 = self.network.project(self.stops[0], p[0], p[1]).s_km
        s2 = self.network.project(self.stops[1], p[2], p[3]).s_km
        return np.array([s1, s2, p[4], p[5], p[DEPOT]])

    def from_road(self, r: np.ndarray) -> list[float]:
        """The parameters (a point of the box, on the road) of road coordinates, clipped."""
        lo, hi = self.road_bounds()
        r = np.clip(np.asarray(r, dtype=float), lo, hi)
        x1, y1 = self.network.xy(RoadPos(self.stops[0].branch, float(r[0])))
        x2, y2 = self.network.xy(RoadPos(self.stops[1].branch, float(r[1])))
        return self.clip(np.array([x1, y1, x2, y2, r[2], r[3], r[4]]))

    def road_within_energy(self, r: np.ndarray) -> bool:
        """Whether the plan at road coordinates ``r`` is within the UGV's energy: the compass
        steps along the road and screens each step before asking for it."""
        return self.over_energy_mj(self.from_road(r)) <= 0.0

    def first_within_energy(self, plans: Iterable[list[float]]) -> list[float]:
        """The first of the plans within the UGV's energy, else the least over of them: the
        constructor and the GA improver draw again until a plan fits. ``plans`` is taken
        lazily, so a plan that fits ends the drawing."""
        best, best_over = None, float("inf")
        for params in plans:
            over = self.over_energy_mj(params)
            if over < best_over:
                best, best_over = params, over
            if over <= 0.0:
                break
        if best is None:
            raise ValueError("first_within_energy: no plans")
        return best

    @property
    def depots(self) -> range:
        """The start depots the space allows, as integers (the depot gene's bounds)."""
        return range(int(self.low[DEPOT]), int(self.high[DEPOT]) + 1)

    def range_edges(self, stop: int, margin: float = EDGE_MARGIN, samples: int = 1000) -> tuple[float, ...]:
        """The range edges of stop ``stop`` (0 or 1): the points of its section (km along it)
        where a depot's distance as the crow flies crosses the UAV's range less ``margin``, each
        crossing of every depot, sorted (none without a scenario). The rim, where the depot is
        the range away, lies the margin beyond, on the side away from the depot. Why: a sortie
        from a stop that ends at a depot fits one battery only on the near side of the rim, and
        scenario 2's best plans sit at two of them (``sweep``'s ``probe_edges``); computed from
        the roads alone."""
        if self.scenario is None:
            return ()
        lo, hi = self.network.section(self.stops[stop])
        if hi <= lo:
            return ()
        line = self.network.lines[self.stops[stop].branch]
        s = np.linspace(lo, hi, samples)
        xy = np.stack([np.interp(s, line.s, line.xy[:, 0]), np.interp(s, line.s, line.xy[:, 1])], axis=1)
        reach = self.scenario.uav.range_km * (1.0 - margin)
        edges = []
        for depot in self.depots:
            d = np.hypot(*(xy - np.array(self.network.xy(self.network.depot_pos(depot)))).T) - reach
            inside = d <= 0  # a sample exactly at the distance counts as inside, so no crossing is missed
            for i in np.nonzero(inside[:-1] != inside[1:])[0]:
                f = d[i] / (d[i] - d[i + 1])  # linear between the two samples either side
                edges.append(float(s[i] + f * (s[i + 1] - s[i])))
        return tuple(sorted(edges))

    @functools.cached_property
    def stop_edges(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Both stops' ``range_edges``, computed once a space (a few milliseconds)."""
        return self.range_edges(0), self.range_edges(1)

    @property
    def span(self) -> np.ndarray:
        return self.high - self.low

    def clip(self, x: np.ndarray) -> list[float]:
        """Inside the bounds, the depot an integer 1-3."""
        y = np.clip(np.asarray(x, dtype=float), self.low, self.high)
        y[DEPOT] = float(int(np.clip(round(y[DEPOT]), 1, 3)))
        return [float(v) for v in y]

    def reflect(self, x: np.ndarray) -> np.ndarray:
        """The continuous genes folded back inside their bounds (a step past a bound lands as
        far inside it), the depot untouched. Clipping puts every overshoot of a crossover or
        mutation on the bound itself, which piles plans up there: scenario 2's trap is at the
        lower wait bound (model note)."""
        y = np.asarray(x, dtype=float).copy()
        lo, span = self.low[:DEPOT], self.span[:DEPOT]
        safe = np.where(span > 0, span, 1.0)  # a zero-width range (equal wait bounds) stays put
        t = np.mod(y[:DEPOT] - lo, 2 * safe)
        y[:DEPOT] = np.where(span > 0, lo + safe - np.abs(t - safe), lo)
        return y

    def from_unit(self, u: np.ndarray) -> list[float]:
        """A point of the unit cube; the depot's third of [0, 1) picks 1, 2 or 3."""
        x = self.low + np.asarray(u) * self.span
        x[DEPOT] = 1 + min(int(u[DEPOT] * 3), 2)
        return self.clip(x)


def latin_hypercube(rng: np.random.Generator, n: int, d: int = 7) -> np.ndarray:
    """n points of the unit cube, one in each of n equal slices of every axis (a Latin
    hypercube, as scipy.stats.qmc's): written here because importing scipy.stats costs about
    0.9 s of CPU, spent while nine processes of a run start on two cores."""
    slices = np.stack([rng.permutation(n) for _ in range(d)], axis=1)
    return (slices + rng.random((n, d))) / n
