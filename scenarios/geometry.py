"""Road geometry: positions along branches, road distances, stop projection.

A road position is (branch, s): the distance in km from the junction along the
branch. Every branch is stored as a polyline that starts at the junction, so
``home`` is its points reversed. Two positions on different branches are joined
through the junction.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from scenarios.model import BRANCHES, Branch, Roads, StopRange

MARGIN_KM = 0.020
"""A stop range's parameter box is its section's bounding box plus this margin."""


@dataclass(frozen=True, order=True)
class RoadPos:
    """A point on the road network: the branch and the distance from the junction (km)."""

    branch: Branch
    s_km: float


@dataclass(frozen=True)
class Polyline:
    """One branch from the junction outward: its points and their distance from the junction."""

    xy: np.ndarray  # (n, 2) km, row 0 is the junction
    s: np.ndarray  # (n,) km, s[0] == 0

    @property
    def length_km(self) -> float:
        return float(self.s[-1])

    def point_at(self, s_km: float) -> tuple[float, float]:
        s_km = min(max(s_km, 0.0), self.length_km)
        i = int(np.searchsorted(self.s, s_km, side="right")) - 1
        i = min(max(i, 0), len(self.s) - 2)  # every line has the junction and one more point
        seg = self.s[i + 1] - self.s[i]
        f = 0.0 if seg <= 0 else (s_km - self.s[i]) / seg
        p = self.xy[i] + f * (self.xy[i + 1] - self.xy[i])
        return float(p[0]), float(p[1])

    def project(self, x: float, y: float, s_lo: float, s_hi: float) -> float:
        """The s of the Euclidean nearest point to (x, y) on the section [s_lo, s_hi]."""
        a_s, b_s = self.s[:-1], self.s[1:]
        lo, hi = np.maximum(a_s, s_lo), np.minimum(b_s, s_hi)
        ok = (hi >= lo) & (b_s > a_s)
        if not ok.any():  # zero-length section
            return s_lo
        a, ab = self.xy[:-1][ok], (self.xy[1:] - self.xy[:-1])[ok]
        seg = (b_s - a_s)[ok]
        t = np.einsum("ij,ij->i", np.array([x, y]) - a, ab) / np.einsum("ij,ij->i", ab, ab)
        t = np.clip(t, (lo[ok] - a_s[ok]) / seg, (hi[ok] - a_s[ok]) / seg)
        d = np.hypot(*(np.array([x, y]) - (a + t[:, None] * ab)).T)
        i = int(np.argmin(d))  # the first of equally near points, as a scan would pick
        return float(a_s[ok][i] + t[i] * seg[i])


@dataclass(frozen=True)
class RoadNetwork:
    """The three branches, indexed by name, each from the junction outward."""

    lines: dict[str, Polyline]
    home_points: int  # number of listed points on `home` (Depot 1 ... junction)
    _memo: dict = field(default_factory=dict, compare=False, repr=False)

    @classmethod
    def from_roads(cls, roads: Roads) -> RoadNetwork:
        home = np.asarray(roads.home, dtype=float)[::-1]  # junction first
        junction = home[0]
        lines = {"home": _polyline(home)}
        for br in ("b1", "b2"):
            pts = np.vstack([junction, np.asarray(getattr(roads, br), dtype=float)])
            lines[br] = _polyline(pts)
        return cls(lines=lines, home_points=len(roads.home))

    @property
    def junction(self) -> tuple[float, float]:
        return float(self.lines["home"].xy[0, 0]), float(self.lines["home"].xy[0, 1])

    def length_km(self, branch: str) -> float:
        return self.lines[branch].length_km

    def order_pos(self, branch: str, order: int) -> RoadPos:
        """The position of a listed road point (orders as in the scenario file)."""
        line = self.lines[branch]
        idx = (self.home_points - 1 - order) if branch == "home" else order + 1
        if not 0 <= idx < len(line.s):
            raise IndexError(f"{branch} has no point of order {order}")
        return RoadPos(branch, float(line.s[idx]))  # type: ignore[arg-type]

    def xy(self, pos: RoadPos) -> tuple[float, float]:
        return self.lines[pos.branch].point_at(pos.s_km)

    def depot_pos(self, depot: int) -> RoadPos:
        """Depot 1 at the far end of home, Depot 2 of b1, Depot 3 of b2."""
        branch = ("home", "b1", "b2")[depot - 1]
        return RoadPos(branch, self.length_km(branch))  # type: ignore[arg-type]

    def section(self, rng: StopRange) -> tuple[float, float]:
        """The [s_lo, s_hi] of a stop range's road section."""
        key = ("section", rng.branch, rng.orders)
        if key not in self._memo:
            self._memo[key] = self._section(rng)
        return self._memo[key]

    def _section(self, rng: StopRange) -> tuple[float, float]:
        a = self.order_pos(rng.branch, rng.orders[0]).s_km
        b = self.order_pos(rng.branch, rng.orders[1]).s_km
        return (min(a, b), max(a, b))

    def box(self, rng: StopRange) -> tuple[tuple[float, float], tuple[float, float]]:
        """((x_lo, x_hi), (y_lo, y_hi)) of the section's bounding box plus the margin."""
        key = ("box", rng.branch, rng.orders)
        if key not in self._memo:
            self._memo[key] = self._box(rng)
        return self._memo[key]

    def _box(self, rng: StopRange) -> tuple[tuple[float, float], tuple[float, float]]:
        line = self.lines[rng.branch]
        s_lo, s_hi = self.section(rng)
        inner = [line.point_at(s_lo), line.point_at(s_hi)]
        inner += [tuple(p) for p, s in zip(line.xy, line.s, strict=True) if s_lo <= s <= s_hi]
        xs = [float(p[0]) for p in inner]
        ys = [float(p[1]) for p in inner]
        return (
            (min(xs) - MARGIN_KM, max(xs) + MARGIN_KM),
            (min(ys) - MARGIN_KM, max(ys) + MARGIN_KM),
        )

    def project(self, rng: StopRange, x: float, y: float) -> RoadPos:
        s_lo, s_hi = self.section(rng)
        return RoadPos(rng.branch, self.lines[rng.branch].project(x, y, s_lo, s_hi))

    def distance_km(self, a: RoadPos, b: RoadPos) -> float:
        """Road distance: along the branch, or through the junction when the branch changes."""
        if a.branch == b.branch:
            return abs(a.s_km - b.s_km)
        return a.s_km + b.s_km

    def path_xy(self, a: RoadPos, b: RoadPos) -> np.ndarray:
        """The points of the road path from a to b (through the junction when the branch changes)."""
        if a.branch == b.branch:
            return self._stretch(a.branch, a.s_km, b.s_km)
        return np.vstack([self._stretch(a.branch, a.s_km, 0.0), self._stretch(b.branch, 0.0, b.s_km)])

    def _stretch(self, branch: str, s_from: float, s_to: float) -> np.ndarray:
        line = self.lines[branch]
        lo, hi = sorted((s_from, s_to))
        inner = [tuple(p) for p, s in zip(line.xy, line.s, strict=True) if lo < s < hi]
        pts = [line.point_at(lo), *inner, line.point_at(hi)]
        return np.array(pts if s_from <= s_to else pts[::-1])

    def on_path(self, a: RoadPos, b: RoadPos, p: RoadPos, tol_km: float = 1e-6) -> bool:
        """Whether p lies on the road path from a to b."""
        if a.branch == b.branch:
            return p.branch == a.branch and (
                min(a.s_km, b.s_km) - tol_km <= p.s_km <= max(a.s_km, b.s_km) + tol_km
            )
        for end in (a, b):
            if p.branch == end.branch and p.s_km <= end.s_km + tol_km:
                return True
        return p.s_km <= tol_km  # the junction itself


def _polyline(xy: np.ndarray) -> Polyline:
    seg = np.hypot(*np.diff(xy, axis=0).T) if len(xy) > 1 else np.zeros(0)
    return Polyline(xy=xy, s=np.concatenate([[0.0], np.cumsum(seg)]))


__all__ = ["BRANCHES", "MARGIN_KM", "Polyline", "RoadNetwork", "RoadPos"]
