"""The lockstep team: the real agents, store rules and inner solver in one process; a run with
a seed and an evaluation budget repeats itself exactly, and another seed gives another run."""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
from collections import Counter
from pathlib import Path

from agents.lockstep import lockstep_team
from agents.run import AGENT_KINDS, run_config
from tests.helpers import ATEAMS


def _run(tmp: Path, name: str, seed: int, kinds: tuple[str, ...] = AGENT_KINDS, **kw: object) -> dict:
    cfg = run_config(
        f"lock-{name}",
        "scenario3",
        {"mode": "deterministic", "budget": 5},
        seed=seed,
        population_size=6,
        max_evals=100,
        **{"rounds": 50, **kw},  # by default the evaluation budget, not convergence, ends the run
    )
    return lockstep_team(cfg, tmp / name, kinds, progress=False)


def _trace(result: dict) -> list[tuple]:
    """What must repeat: every improvement (plan, objective, count, agent) and the final pool."""
    hist = [(h["key"], round(h["objective_min"], 9), h["evaluations"], h["agent"]) for h in result["history"]]
    pool = [(m["key"], round(m["objective_min"], 9)) for m in result["population"]]
    return [*hist, *pool]


def _evaluated_by_kind(db: Path) -> Counter:
    """Distinct evaluations each agent kind caused (the archive credits the first asker)."""
    with sqlite3.connect(db) as con:
        return Counter(
            json.loads(m)["agent"].split("-")[0] for (m,) in con.execute("SELECT member FROM archive")
        )


def test_a_seeded_lockstep_run_repeats_itself_and_uses_every_agent(tmp_path: Path) -> None:
    a = _run(tmp_path, "a", seed=4)
    # The same run from the CLI, in another interpreter with another hash seed: nothing may
    # depend on set or dict order that varies between processes.
    args = [
        "--scenario",
        "scenario3",
        "--seed",
        "4",
        "--budget",
        "5",
        "--population-size",
        "6",
        "--rounds",
        "50",
    ]
    cli = subprocess.run(
        [*ATEAMS, "run", "--lockstep", *args, "--max-evals", "100", "--out", str(tmp_path / "b")],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "PYTHONHASHSEED": "12345"},
    )
    assert cli.returncode == 0, cli.stderr
    b = json.loads((tmp_path / "b" / "result.json").read_text())
    c = _run(tmp_path, "c", seed=5)
    assert a["stop_reason"].startswith("max_evals") and a["evaluations"] == 100
    assert _trace(a) == _trace(b)
    assert _trace(a) != _trace(c)
    by_kind = _evaluated_by_kind(tmp_path / "a" / "store.sqlite")
    assert sum(by_kind.values()) == 100
    assert all(
        by_kind[k] > 0 for k in ("constructor", "ga", "nm", "compass", "sweep")
    )  # the improvers evaluated too
    assert len(a["population"]) < a["evaluations"]  # the destroyer removed members
    assert (tmp_path / "a" / "result.json").exists()


def test_the_lockstep_baseline_runs_its_generations_and_stops(tmp_path: Path) -> None:
    r = _run(tmp_path, "ga", seed=1, kinds=("baseline",), generations=2, rounds=10**6)
    assert r["stop_reason"].startswith("baseline: 2 generations of 6")
    assert r["evaluations"] <= 12


def test_lockstep_turns_share_the_evaluations_as_workers_would(tmp_path: Path) -> None:
    # The scheduling is under test, not the solver: the stand-in evaluator is enough. With a
    # turn each in a fixed order the polish (40 evaluations a step) took about 85%.
    cfg = run_config("share", "scenario3", seed=1, population_size=30, max_evals=400, rounds=10**6)
    lockstep_team(cfg, tmp_path / "a", evaluator="sleep:0", progress=False)
    by_kind = _evaluated_by_kind(tmp_path / "a" / "store.sqlite")
    assert sum(by_kind.values()) == 400
    # Four improvers at work (every plan of the stand-in is feasible: the sweep dials each depot's
    # first one, and sweeps once the run stalls): none far from a quarter.
    improvers = ("nm", "ga", "compass", "sweep")
    shares = {k: by_kind[k] / 400 for k in improvers}
    assert all(0.15 <= v <= 0.4 for v in shares.values()), (shares, by_kind)
