"""The outer search space: the 7 plan parameters' bounds, from the scenario."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scenarios.model import Scenario

DEPOT = 6  # the integer gene


@dataclass(frozen=True)
class ParamSpace:
    low: np.ndarray  # (7,)
    high: np.ndarray  # (7,)

    @classmethod
    def of(cls, scenario: Scenario) -> ParamSpace:
        net = scenario.network
        (ax, bx), (ay, by) = net.box(scenario.stop1)
        (cx, dx), (cy, dy) = net.box(scenario.stop2)
        wlo, whi = scenario.wait_min
        return cls(np.array([ax, ay, cx, cy, wlo, wlo, 1.0]), np.array([bx, by, dx, dy, whi, whi, 3.0]))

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
