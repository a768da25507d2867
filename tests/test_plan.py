"""Canonical plans: projection, rounding, identity, and precise errors for bad parameters."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from inner_solver import ParamError, canonical_plan, params_of_key, parse_params
from scenarios import load_scenario

# The paper's Table I corners, rounded to 10 m: accepted thanks to the box margin.
TABLE_I = {
    "scenario1": [(6.02, 16.82), (4.99, 11.65), (14.70, 4.02), (16.96, 1.45)],
    "scenario2": [(11.36, 4.86), (14.34, 7.31), (7.72, 6.13), (9.46, 13.02)],
    "scenario3": [(8.95, 9.48), (9.29, 9.38), (8.61, 9.82), (8.61, 10.07)],
}


@pytest.mark.parametrize("name", list(TABLE_I))
def test_table_i_corners_are_accepted(name: str) -> None:
    """Every corner of the paper's ranges is a valid stop parameter, and projects near itself."""
    s = load_scenario(name)
    c = TABLE_I[name]
    for s1, s2 in ((c[0], c[2]), (c[1], c[3])):
        plan = canonical_plan(s, [*s1, *s2, 2, 50, 1])
        assert abs(plan.stop1_xy[0] - s1[0]) < 0.02 and abs(plan.stop2_xy[1] - s2[1]) < 0.02


def test_rounding_and_key() -> None:
    s = load_scenario("scenario1")
    plan = canonical_plan(s, [4.99, 11.65, 14.70, 4.02, 19.6, 20.4, 1.0])
    assert (plan.wait1_min, plan.wait2_min, plan.depot) == (20, 20, 1)
    assert plan.stop1.s_km * 1000 == pytest.approx(round(plan.stop1.s_km * 1000))
    assert plan.key == "b1@1413,b2@11280,w20,w20,d1"


def test_a_half_minute_of_wait_rounds_up_whatever_its_parity() -> None:
    """Python's ``round`` sends a half to the even minute: 2.5 and 3.5 became 2 and 4."""
    s = load_scenario("scenario1")
    for w, whole in ((2.5, 3), (3.5, 4), (20.5, 21), (2.49, 2)):
        plan = canonical_plan(s, [4.99, 11.65, 14.70, 4.02, w, w, 1.0])
        assert (plan.wait1_min, plan.wait2_min) == (whole, whole)


@settings(max_examples=200, deadline=None)
@given(
    fx=st.floats(0, 1),
    fy=st.floats(0, 1),
    gx=st.floats(0, 1),
    gy=st.floats(0, 1),
    w1=st.floats(2, 50),
    w2=st.floats(2, 50),
    depot=st.sampled_from([1, 2, 3]),
    name=st.sampled_from(["scenario1", "scenario2", "scenario3"]),
)
def test_canonical_plan_is_a_fixed_point(fx, fy, gx, gy, w1, w2, depot, name) -> None:
    """A canonical plan fed back in is accepted and canonicalises to itself."""
    s = load_scenario(name)
    (a, b), (c, d) = s.network.box(s.stop1)
    (e, f), (g, h) = s.network.box(s.stop2)
    raw = [a + fx * (b - a), c + fy * (d - c), e + gx * (f - e), g + gy * (h - g), w1, w2, depot]
    plan = canonical_plan(s, raw)
    assert canonical_plan(s, list(plan.params)) == plan
    assert canonical_plan(s, params_of_key(s, plan.key)).key == plan.key  # a key names its plan


@pytest.mark.parametrize(
    ("key", "message"),
    [
        ("b1@1413,b2@11280,w20,w20", "expected BRANCH@M"),
        ("b1@1413,b2@11280,w20,w20,d4", "expected BRANCH@M"),
        ("b2@1413,b2@11280,w20,w20,d1", "stop 1 is on b1, not b2"),
    ],
)
def test_a_bad_key_is_named(key: str, message: str) -> None:
    with pytest.raises(ParamError, match=message):
        params_of_key(load_scenario("scenario1"), key)


@pytest.mark.parametrize(
    ("params", "message"),
    [
        ([4.99, 11.65, 14.70, 4.02, 1, 20, 1], "w1 = 1 min is outside the wait range [2, 50]"),
        ([4.99, 11.65, 14.70, 4.02, 20, 51, 1], "w2 = 51 min is outside the wait range [2, 50]"),
        ([4.99, 11.65, 14.70, 4.02, 1.4, 20, 1], r"w1 = 1.4 min \(rounds to 1\) is outside the wait range"),
        (
            [4.99, 11.65, 14.70, 4.02, 20, 50.5, 1],
            r"w2 = 50.5 min \(rounds to 51\) is outside the wait range",
        ),
        ([4.99, 11.65, 14.70, 4.02, 20, 20, 0], "depot = 0 must be 1, 2 or 3"),
        ([4.99, 11.65, 14.70, 4.02, 20, 20, 1.5], "depot = 1.5 must be 1, 2 or 3"),
        ([3.0, 11.65, 14.70, 4.02, 20, 20, 1], "s1x = 3 is outside stop 1's range [3.897, 6.037] km"),
        ([4.99, 11.65, 14.70, 9.0, 20, 20, 1], "s2y = 9 is outside stop 2's range"),
        ([float("nan"), 11.65, 14.70, 4.02, 20, 20, 1], "s1x = nan is not a finite number"),
        ([4.99, 11.65, 14.70, 4.02, 20, 20], "expected 7 values"),
    ],
)
def test_bad_params_name_field_value_and_range(params: list, message: str) -> None:
    with pytest.raises(ParamError, match=message.replace("[", r"\[").replace("]", r"\]")):
        canonical_plan(load_scenario("scenario1"), params)


def test_parse_params_text() -> None:
    assert parse_params("4.99, 11.65,14.70,4.02,20,20,1") == [4.99, 11.65, 14.70, 4.02, 20, 20, 1]
    with pytest.raises(ParamError, match="w1 = 'x' is not a number"):
        parse_params("4.99,11.65,14.70,4.02,x,20,1")
    with pytest.raises(ParamError, match="got 3"):
        parse_params("1,2,3")
