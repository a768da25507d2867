"""The benchmarks' shared command line, and the landscape map (bench.landscape)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from bench.landscape import Vary, grid, main
from bench.machine import add_out_argument


def _out(args: list[str]) -> Path:
    ap = argparse.ArgumentParser()
    add_out_argument(ap, "search_quality.md")
    return ap.parse_args(args).out


def test_out_is_a_file_or_a_directory_for_the_report(tmp_path: Path) -> None:
    assert _out([]) == Path("bench/results/search_quality.md")
    assert _out(["--out", str(tmp_path / "sq.md")]) == tmp_path / "sq.md"
    # An existing directory, or a path ending in a slash, gets the report inside it: given as
    # the file, a directory failed the write after every run was done.
    assert _out(["--out", str(tmp_path)]) == tmp_path / "search_quality.md"
    assert _out(["--out", f"{tmp_path}/new/"]) == tmp_path / "new" / "search_quality.md"


def test_landscape_vary_spec_and_grid() -> None:
    v = Vary.parse("w2=2:6:2")
    assert v == Vary("w2", (2.0, 4.0, 6.0))
    assert Vary.parse("s2=9.0:9.02:0.01").values == (9.0, 9.01, 9.02)  # HI included despite float steps
    for bad in ("w3=2:6:2", "w2=2:6", "w2=6:2:1", "w2=2:6:0", "s1"):
        with pytest.raises(argparse.ArgumentTypeError, match="--vary"):
            Vary.parse(bad)
    base = np.array([1.0, 2.0, 10.0, 20.0, 3.0])
    pts = grid(base, [Vary("s1", (1.5, 1.6)), Vary("w2", (5.0, 6.0, 7.0))])
    assert [(p[0], p[3]) for p in pts] == [
        (1.5, 5.0),
        (1.5, 6.0),
        (1.5, 7.0),
        (1.6, 5.0),
        (1.6, 6.0),
        (1.6, 7.0),
    ]
    assert all(p[1] == 2.0 and p[2] == 10.0 and p[4] == 3.0 for p in pts)  # the other genes held


def test_landscape_maps_a_real_plan(tmp_path: Path) -> None:
    """Two waits of a scenario-3 plan, solved: the report's rows and the JSON's keys follow them."""
    out = tmp_path / "land.md"
    args = ["--scenario", "scenario3", "--plan", "b1@519,b2@383,w14,w31,d3", "--vary", "w2=30:31:1"]
    assert main([*args, "--budget", "5", "--processes", "1", "--out", str(out)]) == 0
    rows = json.loads(out.with_suffix(".json").read_text())
    assert [r["key"].split(",")[3] for r in rows] == ["w30", "w31"]
    assert out.read_text().count("\n| 3") == 2  # one table row per w2 value
    assert out.with_suffix(".png").read_bytes()[:4] == b"\x89PNG"


def test_landscape_refuses_a_range_past_a_genes_bounds(capsys: pytest.CaptureFixture[str]) -> None:
    """Past a bound every value would clip to the same plan: said before anything is solved."""
    args = ["--scenario", "scenario3", "--plan", "b1@519,b2@383,w14,w31,d3"]
    with pytest.raises(SystemExit) as exc:
        main([*args, "--vary", "w2=40:60:5"])
    assert exc.value.code == 2 and "--vary w2: 40-60 leaves its range 2.000-50.000" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*args, "--vary", "w2=2:6:2", "--vary", "w2=8:9:1"])
    assert "two different genes" in capsys.readouterr().err


def _run(history: list[tuple[float, int, float]], last_s: float = 10.0) -> dict:
    """A compare result of a run whose best went through (t_s, evaluations, objective)."""
    hist = [{"t_s": t, "evaluations": e, "objective_min": o, "key": f"k{e}"} for t, e, o in history]
    return {
        "history": hist,
        "best": {"objective_min": history[-1][2], "feasible": True},
        "last_evaluation_s": last_s,
    }


def test_compare_bars_judge_only_what_the_methods_run_can_tell() -> None:
    from bench.compare import bars

    # The GA ends at 20.0 at 10 s; A-Teams is within its tolerance (21.0) at 4 s: bar 1 met.
    results = {
        ("scenario1", "baseline", 0): _run([(2.0, 10, 30.0), (10.0, 300, 20.0)]),
        ("scenario1", "ateams", 0): _run([(2.0, 10, 25.0), (4.0, 80, 20.5), (20.0, 600, 19.0)]),
    }
    text = "\n".join(bars(results, ["scenario1"], [0]))
    assert "| scenario1 | 20.00 | 19.00 | 0.40 (1/1) | - | 1/1 |" in text
    assert "**met**" in text.split("Bar 1")[1].splitlines()[0]
    assert "not judged (needs ateams, cmaes and tpe)" in text
    assert "the target is the best of ateams, baseline only" in text
    # Slower than half the GA's time: not met.
    results[("scenario1", "ateams", 0)] = _run([(2.0, 10, 25.0), (6.0, 120, 20.5)])
    assert "**not met**" in "\n".join(bars(results, ["scenario1"], [0])).split("Bar 1")[1].splitlines()[0]


def test_compare_methods_refuses_optuna_without_the_baseline(capsys: pytest.CaptureFixture[str]) -> None:
    from bench.compare import main as compare

    with pytest.raises(SystemExit) as exc:
        compare(["--methods", "ateams", "cmaes"])
    assert exc.value.code == 2
    assert "add baseline" in capsys.readouterr().err
