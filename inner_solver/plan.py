"""The canonical 7-parameter UGV plan: validation, projection and rounding.

``(s1x, s1y, s2x, s2y, w1, w2, depot)``. Each stop is projected onto its range's
road section and rounded to 1 m along the branch, waits to the nearest whole minute (a half up), the
depot to an integer. The canonical form is a solution's identity (duplicates,
cache keys), and a canonical plan is always a valid input.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

from scenarios.geometry import RoadPos
from scenarios.model import Scenario

PARAM_NAMES = ("s1x", "s1y", "s2x", "s2y", "w1", "w2", "depot")


class ParamError(ValueError):
    """A plan parameter that is malformed or out of range; one line naming it."""


@dataclass(frozen=True)
class Plan:
    """A canonical plan: the stops as road positions and points, waits in minutes, the depot."""

    stop1: RoadPos
    stop2: RoadPos
    stop1_xy: tuple[float, float]
    stop2_xy: tuple[float, float]
    wait1_min: int
    wait2_min: int
    depot: int

    @property
    def params(self) -> tuple[float, float, float, float, float, float, int]:
        return (*self.stop1_xy, *self.stop2_xy, self.wait1_min, self.wait2_min, self.depot)

    @property
    def key(self) -> str:
        """A canonical identity string: branch and metres for the stops, then waits and depot."""
        s1, s2 = self.stop1, self.stop2
        return (
            f"{s1.branch}@{round(s1.s_km * 1000)},{s2.branch}@{round(s2.s_km * 1000)}"
            f",w{self.wait1_min},w{self.wait2_min},d{self.depot}"
        )


KEY_RE = re.compile(r"(\w+)@(\d+),(\w+)@(\d+),w(\d+),w(\d+),d([123])")


def params_of_key(scenario: Scenario, key: str) -> list[float]:
    """The canonical parameters of a plan's key (the inverse of ``Plan.key``), so a plan
    named in a history or a log can be evaluated again."""
    m = KEY_RE.fullmatch(key)
    if m is None:
        raise ParamError(f"plan key {key!r}: expected BRANCH@M,BRANCH@M,wW1,wW2,dD")
    b1, m1, b2, m2, w1, w2, depot = m.groups()
    for i, (b, rng) in enumerate(((b1, scenario.stop1), (b2, scenario.stop2))):
        if b != rng.branch:
            raise ParamError(f"plan key {key!r}: stop {i + 1} is on {rng.branch}, not {b}")
    net = scenario.network
    x1, y1 = net.xy(RoadPos(b1, int(m1) / 1000))
    x2, y2 = net.xy(RoadPos(b2, int(m2) / 1000))
    return [x1, y1, x2, y2, float(w1), float(w2), float(depot)]


def parse_params(text: str) -> list[float]:
    """Parse ``"4.99,11.65,14.70,4.02,20,20,1"`` into seven numbers."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 7:
        raise ParamError(
            f"params: expected 7 comma-separated numbers {','.join(PARAM_NAMES)}, got {len(parts)}"
        )
    out = []
    for name, p in zip(PARAM_NAMES, parts, strict=True):
        try:
            out.append(float(p))
        except ValueError:
            raise ParamError(f"params: {name} = {p!r} is not a number") from None
    return out


def canonical_plan(scenario: Scenario, params: Sequence[float]) -> Plan:
    """Validate and canonicalise a raw parameter vector; raises ParamError naming the field."""
    if len(params) != 7:
        raise ParamError(f"params: expected 7 values {','.join(PARAM_NAMES)}, got {len(params)}")
    vals = []
    for name, v in zip(PARAM_NAMES, params, strict=True):
        try:
            f = float(v)
        except (TypeError, ValueError):
            raise ParamError(f"params: {name} = {v!r} is not a number") from None
        if not math.isfinite(f):
            raise ParamError(f"params: {name} = {f} is not a finite number")
        vals.append(f)
    s1x, s1y, s2x, s2y, w1, w2, depot = vals
    net = scenario.network
    stops = []
    for i, (rng, x, y) in enumerate(((scenario.stop1, s1x, s1y), (scenario.stop2, s2x, s2y))):
        (xlo, xhi), (ylo, yhi) = net.box(rng)
        for axis, v, lo, hi in (("x", x, xlo, xhi), ("y", y, ylo, yhi)):
            if not lo <= v <= hi:
                raise ParamError(
                    f"params: s{i + 1}{axis} = {v:g} is outside stop {i + 1}'s range "
                    f"[{lo:.3f}, {hi:.3f}] km (road {rng.branch} orders "
                    f"{rng.orders[0]}-{rng.orders[1]})"
                )
        stops.append(_round_on_section(scenario, rng, net.project(rng, x, y)))
    wlo, whi = scenario.wait_min
    waits = []
    for name, w in (("w1", w1), ("w2", w2)):
        wr = math.floor(w + 0.5)  # the nearest minute, a half up (``round`` sends 2.5 to 2, 3.5 to 4)
        if not wlo <= wr <= whi:
            rounded = "" if wr == w else f" (rounds to {wr:g})"
            raise ParamError(
                f"params: {name} = {w:g} min{rounded} is outside the wait range [{wlo:g}, {whi:g}]"
            )
        waits.append(int(wr))
    if depot != int(depot) or int(depot) not in (1, 2, 3):
        raise ParamError(f"params: depot = {depot:g} must be 1, 2 or 3")
    p1, p2 = stops
    return Plan(p1, p2, _xy(scenario, p1), _xy(scenario, p2), waits[0], waits[1], int(depot))


def _round_on_section(scenario: Scenario, rng, pos: RoadPos) -> RoadPos:
    """Round s to whole metres, kept inside the section so re-projection is the identity."""
    s_lo, s_hi = scenario.network.section(rng)
    lo_m, hi_m = math.ceil(s_lo * 1000 - 1e-9), math.floor(s_hi * 1000 + 1e-9)
    m = round(pos.s_km * 1000)
    s = max(lo_m, min(hi_m, m)) / 1000 if lo_m <= hi_m else s_lo
    return RoadPos(pos.branch, s)


def _xy(scenario: Scenario, pos: RoadPos) -> tuple[float, float]:
    x, y = scenario.network.xy(pos)
    return (round(x, 6), round(y, 6))
