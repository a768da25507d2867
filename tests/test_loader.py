"""Loading scenarios: built-ins, user TOML/JSON with off-road targets, and precise errors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from inner_solver import evaluate
from scenarios import ScenarioError, load_scenario, scenario_targets
from tests.conftest import FAST, YARD_TOML

SCENARIO2 = load_scenario("scenario2").model_dump(mode="json")
USER_TOML = YARD_TOML + "[uav]\ncapacity_kj = 300.0\n[solver]\nbudget = 5\n"


def test_user_toml_with_off_road_targets(tmp_path: Path) -> None:
    p = tmp_path / "yard.toml"
    p.write_text(USER_TOML)
    s = load_scenario(p)
    assert s.name == "yard" and s.uav.capacity_kj == 300.0 and s.uav.speed_mps == 10.0
    assert s.solver.budget == 5
    ids = [t.id for t in scenario_targets(s)]
    assert ids == ["b1:0", "b1:1", "b2:0", "tower"]
    ev = evaluate(s, [3.0, 0.0, 1.0, -2.0, 10, 2, 1], FAST)
    assert "tower" in ev.uav.targets and ev.feasible


def test_json_dump_loads_back(tmp_path: Path) -> None:
    """`scenarios show --json` output is itself a valid scenario file."""
    s = load_scenario("scenario2")
    p = tmp_path / "s2.json"
    p.write_text(json.dumps(s.model_dump(mode="json")))
    assert load_scenario(p) == s


@pytest.mark.parametrize(
    ("text", "suffix", "message"),
    [
        ("name = [", ".toml", "not valid TOML"),
        ("{", ".json", "not valid JSON"),
        ("[1, 2]", ".json", "expected a table of scenario fields, got list"),
        (
            USER_TOML.replace("orders = [0, 1]", "orders = [0, 7]"),
            ".toml",
            "stop1.orders [0, 7]: branch b1 has orders 0..1",
        ),
        (USER_TOML.replace("orders = [0, 1]", "orders = [1, 0]"), ".toml", "field stop1.orders"),
        (USER_TOML.replace('branch = "b1"', 'branch = "b9"'), ".toml", "field stop1.branch"),
        (
            USER_TOML.replace("capacity_kj = 300.0", "capacity_kj = -1"),
            ".toml",
            "field uav.capacity_kj: Input should be greater than 0 (got -1)",
        ),
        (USER_TOML.replace('id = "tower"', 'id = "b1:0"'), ".toml", "collide with road-target ids"),
        (USER_TOML.replace("budget = 5", "budget = 5\nbogus = 1"), ".toml", "field solver.bogus"),
        (USER_TOML.replace('name = "yard"', ""), ".toml", "field name: Field required"),
        # NaN and infinity pass every bound unless refused (a plan once came out "feasible",
        # with nan kJ of UAV energy, on an infinite UAV speed).
        (USER_TOML.replace("capacity_kj = 300.0", "capacity_kj = inf"), ".toml", "field uav.capacity_kj"),
        (USER_TOML.replace("capacity_kj = 300.0", "speed_mps = inf"), ".toml", "field uav.speed_mps"),
        (json.dumps({**SCENARIO2, "ugv": {"capacity_mj": math.inf}}), ".json", "field ugv.capacity_mj"),
        (USER_TOML.replace("b2 = [[1.0, -2.0]]", "b2 = [[nan, -2.0]]"), ".toml", "field roads.b2.0.0"),
        (USER_TOML.replace("x_km = 4.0", "x_km = nan"), ".toml", "field targets.0.x_km"),
        (
            USER_TOML.replace('name = "yard"', 'name = "yard"\nwait_min = [2.5, 50]'),
            ".toml",
            "wait_min must be whole minutes",
        ),
        (
            'name = "x"\n[roads]\nhome = [[0, 0], [1, 0]]\nb1 = [[3, 0]]\nb2 = [[1, -2]]\n',
            ".toml",
            "fields required: stop1, stop2",
        ),
    ],
)
def test_bad_scenario_files_get_one_precise_line(
    tmp_path: Path, text: str, suffix: str, message: str
) -> None:
    p = tmp_path / f"bad{suffix}"
    p.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(p)
    assert message in str(info.value)
    assert "\n" not in str(info.value)


def test_unknown_names_and_formats(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="unknown scenario 'scenario9': built-ins are scenario1"):
        load_scenario("scenario9")
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario(tmp_path / "missing.toml")
    p = tmp_path / "s.yaml"
    p.write_text("name: x")
    with pytest.raises(ScenarioError, match=r"unknown scenario format '\.yaml'"):
        load_scenario(p)
