"""Road geometry: branch lengths, road distances, projection onto stop sections, boxes."""

from __future__ import annotations

import math

import pytest

from scenarios import RoadPos, load_scenario, scenario_targets
from scenarios.geometry import MARGIN_KM
from tests.conftest import small_scenario


@pytest.mark.parametrize(
    ("name", "lengths", "n_targets"),
    [
        ("scenario1", (6.90, 9.09, 15.99), 44),
        ("scenario2", (6.44, 10.28, 12.61), 46),
        ("scenario3", (12.87, 5.54, 4.08), 46),
    ],
)
def test_builtin_branch_lengths_and_targets(name: str, lengths: tuple, n_targets: int) -> None:
    """Branch lengths match the data notes; targets are all road points but Depot 1 and the junction."""
    s = load_scenario(name)
    got = tuple(round(s.network.length_km(b), 2) for b in ("home", "b1", "b2"))
    assert got == lengths
    targets = scenario_targets(s)
    assert len(targets) == n_targets
    ids = {t.id for t in targets}
    assert "home:0" not in ids and f"home:{len(s.roads.home) - 1}" not in ids
    assert f"b1:{len(s.roads.b1) - 1}" in ids  # Depot 2 is a target


def test_road_distance_same_branch_and_through_junction() -> None:
    """Along one branch it is the difference of s; across branches it runs through the junction."""
    s = small_scenario(b1=[(4.0, 0.0), (4.0, 3.0)], b2=[(1.0, -2.0)])
    net = s.network
    assert net.length_km("b1") == pytest.approx(3.0 + 3.0)
    a, b = RoadPos("b1", 1.0), RoadPos("b1", 5.0)
    assert net.distance_km(a, b) == pytest.approx(4.0)
    assert net.distance_km(RoadPos("b1", 5.0), RoadPos("b2", 1.5)) == pytest.approx(6.5)
    assert net.distance_km(net.depot_pos(1), net.depot_pos(2)) == pytest.approx(1.0 + 6.0)
    assert net.xy(RoadPos("b1", 4.5)) == pytest.approx((4.0, 1.5))
    assert net.xy(net.depot_pos(1)) == pytest.approx((0.0, 0.0))


def test_projection_is_euclidean_nearest_point_of_the_section() -> None:
    """An off-road stop parameter lands on the nearest point of its section, clamped to its ends."""
    s = small_scenario(b1=[(4.0, 0.0), (4.0, 3.0), (8.0, 3.0)], b2=[(1.0, -2.0)], stop1=(0, 1))
    net = s.network
    assert net.section(s.stop1) == pytest.approx((3.0, 6.0))
    p = net.project(s.stop1, 4.3, 1.0)  # beside the vertical segment
    assert p.s_km == pytest.approx(4.0) and net.xy(p) == pytest.approx((4.0, 1.0))
    q = net.project(s.stop1, 7.0, 3.1)  # nearest is past the section's end: clamped
    assert q.s_km == pytest.approx(6.0)
    r = net.project(s.stop1, 2.0, -0.1)  # before the start: clamped
    assert r.s_km == pytest.approx(3.0)


def test_box_is_section_bbox_plus_margin() -> None:
    s = load_scenario("scenario1")
    (xlo, _xhi), (_ylo, yhi) = s.network.box(s.stop1)
    pts = s.roads.b1[1:10]
    assert xlo == pytest.approx(min(p[0] for p in pts) - MARGIN_KM)
    assert yhi == pytest.approx(max(p[1] for p in pts) + MARGIN_KM)


def test_on_path_covers_both_branches_through_junction() -> None:
    s = small_scenario(b1=[(4.0, 0.0), (4.0, 3.0)], b2=[(1.0, -2.0)])
    net = s.network
    a, b = RoadPos("b1", 2.0), RoadPos("b2", 1.0)
    assert net.on_path(a, b, RoadPos("b1", 1.0))
    assert not net.on_path(a, b, RoadPos("b1", 2.5))
    assert net.on_path(a, b, RoadPos("home", 0.0))  # the junction
    assert not net.on_path(a, b, RoadPos("home", 0.5))
    assert math.isclose(net.order_pos("b1", 1).s_km, 6.0)
