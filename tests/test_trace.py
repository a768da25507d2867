"""bench.trace: a recorded run's evaluations, by the agent that asked for each."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bench.trace import main, state, trace
from population_store.protocol import RunConfig
from population_store.sqlite_store import SqliteStore

# (agent, kind, key, objective, feasible, targets dropped), in the order evaluated
ASKED = [
    ("ga-1", "ga", "b1@8201,b2@10853,w39,w2,d3", 24.76, True, 0),
    ("sweep-1", "sweep", "b1@8201,b2@9206,w2,w18,d3", 2.54, False, 1),
    ("sweep-1", "sweep", "b1@8201,b2@9206,w2,w50,d3", 58.19, True, 0),
    ("ga-1", "ga", "b1@8201,b2@10853,w2,w18,d3", 23.72, True, 0),
    ("sweep-1", "sweep", "b1@8201,b2@8755,w2,w16,d3", 0.39, True, 0),
]


def _recorded(path: Path) -> Path:
    """A store's database holding the ASKED evaluations, made as a run makes them."""
    store = SqliteStore(path, RunConfig(run="r1", scenario={"name": "scenario2"}, population_size=3), now=0.0)
    for n, (agent, kind, key, objective, feasible, dropped) in enumerate(ASKED, 1):
        params = [float(n)] * 6 + [3.0]
        store.submit(agent, kind, [(key, params)])
        job = store.lease("w1", now=float(n))
        evaluation = {
            "key": key,
            "params": params,
            "feasible": feasible,
            "objective_min": objective,
            "total_time_min": 200.0,
            "dropped": ["t"] * dropped,
            "ugv_energy_over_mj": 0.0,
        }
        assert store.complete(job.job_id, key, evaluation, now=float(n)).accepted
    store.close()
    return path


def test_the_trace_lists_each_evaluation_in_order_by_its_agents_kind(tmp_path: Path) -> None:
    rows = trace(_recorded(tmp_path / "store.sqlite"))
    assert [(r.eval_index, r.kind, r.key) for r in rows] == [
        (n, kind, key) for n, (_, kind, key, *_) in enumerate(ASKED, 1)
    ]
    assert [r.state for r in rows] == ["F", "D1", "F", "F", "F"]
    # a new best is feasible and below every feasible plan before it: not the infeasible 2.54
    assert [r.new_best for r in rows] == [True, False, False, True, True]


def test_the_trace_report_lists_a_kind_and_sums_up_every_kind(tmp_path: Path) -> None:
    _recorded(tmp_path / "run" / "store.sqlite")
    out = tmp_path / "trace.md"
    assert main([str(tmp_path / "run"), "--kind", "sweep", "--from", "3", "--out", str(out)]) == 0
    text = out.read_text()
    listed = [line for line in text.splitlines() if line.startswith("| ") and "@" in line]
    assert [line.split(" | ")[0] for line in listed] == ["| 3", "| 5"]  # sweep's, from evaluation 3
    assert "| 0.39 | F * |" in listed[1]
    assert "| ga | 2 | 100% | 2 | 23.72 (evaluation 4) |" in text
    assert "| sweep | 3 | 67% | 1 | 0.39 (evaluation 5) |" in text
    assert len(json.loads(out.with_suffix(".json").read_text())) == len(ASKED)  # every row, not the listed
    assert out.with_suffix(".png").stat().st_size > 0


def test_a_plans_state_says_why_it_is_infeasible() -> None:
    assert [state(True, 0, 0.0), state(False, 2, 0.0), state(False, 0, 0.4), state(False, 0, 0.0)] == [
        "F",
        "D2",
        "E",
        "X",
    ]
    assert state(False, 3, 0.4) == "E"  # over the energy: never solved, whatever it dropped


def test_the_trace_lists_to_an_evaluation_and_refuses_a_kind_the_run_has_not(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _recorded(tmp_path / "store.sqlite")
    out = tmp_path / "trace.md"
    assert main([str(tmp_path / "store.sqlite"), "--to", "2", "--out", str(out)]) == 0
    assert [line.split(" | ")[0] for line in out.read_text().splitlines() if "@" in line] == ["| 1", "| 2"]
    for args, says in [
        (["--kind", "compass"], "--kind compass: no such agent in this run (its kinds: ga, sweep)"),
        (["--from", "4", "--to", "2"], "--to 2 is before --from 4"),
    ]:
        with pytest.raises(SystemExit) as exc:
            main([str(tmp_path / "store.sqlite"), *args, "--out", str(tmp_path / "t.md")])
        assert exc.value.code == 2 and says in capsys.readouterr().err


@pytest.mark.parametrize(
    ("make", "says"),
    [
        (lambda p: p, "no such file"),
        (lambda p: (p.write_text("not a database\n"), p)[1], "not a store's database"),
        (lambda p: (p.mkdir(), p)[1], "no such file"),  # a folder without a store.sqlite
        (
            lambda p: (SqliteStore(p, RunConfig(run="r1", scenario={}, population_size=3)).close(), p)[1],
            "no evaluation recorded",
        ),
    ],
)
def test_the_trace_refuses_what_is_not_a_runs_database(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], make, says: str
) -> None:
    path = make(tmp_path / "x")
    with pytest.raises(SystemExit) as exc:
        main([str(path), "--out", str(tmp_path / "t.md")])
    assert exc.value.code == 2 and says in capsys.readouterr().err
    assert not (tmp_path / "t.md").exists()
