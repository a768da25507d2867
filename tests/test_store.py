"""One suite, run against both store backends: dedupe, leases, once-only results, convergence."""

from __future__ import annotations

import json
import sqlite3
from collections import Counter
from pathlib import Path

import pytest

from population_store.protocol import RunConfig
from population_store.sqlite_store import SqliteStore
from population_store.store import PATIENCE_BOUND, MemoryStore


def _config(**kw) -> RunConfig:
    return RunConfig(run="r1", scenario={"name": "x"}, population_size=kw.pop("n", 3), **kw)


def _ev(key: str, obj: float, feasible: bool = True, dropped: int = 0, depot: float = 1.0) -> dict:
    return {
        "key": key,
        "params": [0.0] * 6 + [depot],
        "feasible": feasible,
        "objective_min": obj,
        "total_time_min": 100.0,
        "dropped": ["t"] * dropped,
        "ugv_energy_over_mj": 0.0,
    }


@pytest.fixture(params=["memory", "sqlite"])
def make(request, tmp_path: Path):
    made = []

    def factory(**kw) -> MemoryStore:
        cfg = _config(**kw)
        made.append(cfg)
        if request.param == "memory":
            return MemoryStore(cfg, now=0.0)
        return SqliteStore(tmp_path / f"s{len(made)}.db", cfg, now=0.0)

    return factory


def test_submit_dedupes_queued_and_archived(make) -> None:
    s = make()
    s.submit("a", "ga", [("k1", [1.0]), ("k1", [1.0])])
    s.submit("b", "nm", [("k1", [1.0])])
    assert len(s.jobs) == 1 and s.jobs[1].waiters == {"a", "b"}
    job = s.lease("w1", now=1.0)
    s.complete(job.job_id, "k1", _ev("k1", 5.0), now=2.0)
    (item,) = s.submit("c", "ga", [("k1", [1.0])])
    assert item.member is not None and item.member.objective_min == 5.0
    assert len(s.jobs) == 1 and s.agents["c"].asked == 1


def test_leases_are_exclusive_and_expire(make) -> None:
    s = make(lease_s=10.0)
    s.submit("a", "ga", [("k1", [1.0]), ("k2", [2.0])])
    j1 = s.lease("w1", now=0.0)
    j2 = s.lease("w2", now=0.0)
    assert {j1.key, j2.key} == {"k1", "k2"} and s.lease("w3", now=1.0) is None
    again = s.lease("w3", now=11.0)  # both leases ran out
    assert again is not None and again.key == "k1" and again.attempt == 2


def test_a_restarted_stores_online_workers_keep_their_jobs_a_lease_from_now(make) -> None:
    """Leases that ran out while the store was away: those of workers online are let again from
    the restart (each worker still solves or offers its result), the others' left to run out."""
    s = make(lease_s=10.0)
    s.submit("a", "ga", [("k1", [1.0]), ("k2", [2.0])])
    j1, j2 = s.lease("w1", now=0.0), s.lease("w2", now=0.0)
    assert s.relet({"w1"}, now=50.0) == 1
    again = s.lease("w3", now=55.0)  # w2's ran out at 10 s; w1's runs to 60 s
    assert again is not None and again.job_id == j2.job_id and s.lease("w4", now=55.0) is None
    later = s.lease("w4", now=60.5)
    assert later is not None and later.job_id == j1.job_id and later.attempt == 2


def test_a_renewed_lease_holds_its_job_for_its_worker_only(make) -> None:
    """A worker still solving renews its lease (``agents/worker.py``, between polls of its solver
    process): the job stays its own a lease from the renewal; another worker, or a job done, is
    refused."""
    s = make(lease_s=10.0)
    s.submit("a", "ga", [("k1", [1.0])])
    job = s.lease("w1", now=0.0)
    assert not s.renew(job.job_id, "w2", now=8.0) and not s.renew(99, "w1", now=8.0)
    assert s.renew(job.job_id, "w1", now=8.0)
    assert s.lease("w2", now=15.0) is None  # held to 18 s, not 10
    again = s.lease("w2", now=18.5)
    assert again is not None and again.attempt == 2
    assert not s.renew(job.job_id, "w1", now=19.0)  # leased again: w1's lease is gone
    s.complete(job.job_id, "k1", _ev("k1", 5.0), now=20.0)
    assert not s.renew(job.job_id, "w2", now=21.0)


def test_a_wall_time_solve_longer_than_the_lease_keeps_its_job(make) -> None:
    """With a 45 s inner time limit a job's 30 s lease ran out while its worker, alive, was still
    solving, and a second worker solved it again: the lease is the limit and a margin where that
    is longer; a deterministic run (its solve bounded by a budget) keeps the run's lease."""
    from population_store.store import LEASE_MARGIN_S

    s = make(lease_s=30.0)
    s.config = s.config.model_copy(
        update={"scenario": {"solver": {"mode": "wall_time", "time_limit_s": 45.0}}}
    )
    s.submit("a", "ga", [("k1", [1.0])])
    assert s.lease("w1", now=0.0) is not None
    assert s.lease("w2", now=31.0) is None  # w1 still holds it: 45 s of solving
    again = s.lease("w2", now=45.0 + LEASE_MARGIN_S + 0.1)
    assert again is not None and again.attempt == 2  # a hung worker's job still goes round
    assert make(lease_s=2.0).lease_s == 2.0  # deterministic: the run's own


def test_urgent_jobs_are_leased_first_then_in_submission_order(make) -> None:
    s = make()
    s.submit("g", "ga", [("k1", [1.0]), ("k2", [2.0]), ("k3", [3.0])])
    s.submit("n", "nm", [("k4", [4.0])], priority=1)
    s.submit("n", "nm", [("k3", [3.0])], priority=1)  # asked again, urgently: raised
    keys = [s.lease("w", now=0.0).key for _ in range(4)]
    assert keys == ["k3", "k4", "k1", "k2"]


def test_released_worker_jobs_return_and_late_result_counts_once(make) -> None:
    s = make()
    s.submit("a", "ga", [("k1", [1.0])])
    j = s.lease("w1", now=0.0)
    assert s.release_worker("w1") == 1
    j2 = s.lease("w2", now=1.0)
    assert j2.job_id == j.job_id
    first = s.complete(j.job_id, "k1", _ev("k1", 3.0), now=2.0)  # the presumed-dead worker's late result
    second = s.complete(j2.job_id, "k1", _ev("k1", 4.0), now=3.0)
    assert first.accepted and not first.duplicate and second.duplicate
    assert s.evaluated == 1 and s.archive["k1"].objective_min == 3.0


def test_stray_results_are_refused(make) -> None:
    s = make()
    s.submit("a", "ga", [("k1", [1.0])])
    j = s.lease("w1", now=0.0)
    c = s.complete(999, "k1", _ev("k1", 1.0), now=1.0)
    assert not c.accepted and c.refused == "a result for k1: no job 999"
    c = s.complete(j.job_id, "k2", _ev("k2", 1.0), now=1.0)
    assert not c.accepted and c.refused == f"a result for k2: job {j.job_id} is of k1"
    c = s.complete(j.job_id, "k1", _ev("other", 1.0), now=1.0)
    assert not c.accepted and c.refused == "a result for k1: the evaluation is of 'other'"
    assert s.evaluated == 0


def _evaluate(
    s: MemoryStore,
    key: str,
    obj: float,
    feasible: bool = True,
    t: float = 1.0,
    depot: float = 1.0,
    kind: str = "ga",
) -> None:
    s.submit(f"{kind}-1", kind, [(key, [0.0] * 6 + [depot])])
    j = s.lease("w", now=t)
    s.complete(j.job_id, key, _ev(key, obj, feasible, dropped=0 if feasible else 2, depot=depot), now=t)


def test_population_sorted_best_tracked_and_remove(make) -> None:
    s = make()
    for k, obj, feas in [("a", 10.0, True), ("b", 1.0, False), ("c", 3.0, True), ("d", 3.004, True)]:
        _evaluate(s, k, obj, feas)
    assert [m.key for m in s.members()] == ["c", "d", "a", "b"]
    assert s.best().key == "c" and [h["key"] for h in s.history] == ["a", "c"]
    assert s.agents["ga-1"].improvements == 2
    assert s.remove(["b", "zz"]) == ["b"]
    assert [m.key for m in s.members()] == ["c", "d", "a"] and "b" in s.archive


def test_the_best_is_the_populations_first_even_below_the_improvement_step(make) -> None:
    """9.991 rounds to 9.99, ahead of 10.00: it leads the population and so is the best (the
    result's), though a gain under 0.01 min is not progress (no history entry, no credit)."""
    s = make()
    _evaluate(s, "a", 10.0)
    _evaluate(s, "b", 9.991)
    assert s.members()[0].key == "b" and s.best().key == "b"
    assert [h["key"] for h in s.history] == ["a"] and s.agents["ga-1"].improvements == 1
    _evaluate(s, "c", 9.994)  # the same 0.01 step: the earlier evaluation keeps its place
    assert s.members()[0].key == "b" and s.best().key == "b"
    _evaluate(s, "d", 9.985)  # 0.015 below the last progress (10.0), 0.006 below the best
    assert s.best().key == "d" and [h["key"] for h in s.history] == ["a", "d"]
    assert s.agents["ga-1"].improvements == 2


def test_a_gain_that_does_not_lead_the_ranking_is_not_progress(make) -> None:
    """10.0 is progress; 9.9946 leads (bucket 9.99) but is under the step; 9.9899 is 0.01 below
    10.0 but in the same bucket with a longer T_UGV, so it ranks after 9.9946: the best stays
    the population's first, and only a best can be progress."""
    s = make()
    for key, obj, total in [("L", 10.0, 100.0), ("B", 9.9946, 100.0), ("N", 9.9899, 120.0)]:
        s.submit("ga-1", "ga", [(key, [1.0])])
        job = s.lease("w", now=1.0)
        s.complete(job.job_id, key, {**_ev(key, obj), "total_time_min": total}, now=1.0)
    assert s.members()[0].key == "B" and s.best().key == "B"
    assert [h["key"] for h in s.history] == ["L"]


def test_ties_break_by_t_ugv_under_gap_and_by_gap_under_mission_time(make) -> None:
    """The model's rule: equal objectives (to 0.01 min) rank the shorter T_UGV first under the
    gap objective; under mission_time, whose objective is T_UGV, the smaller gap."""
    s = make()
    for key, total, gap in [("g-long", 120.0, 5.0), ("g-short", 110.0, 5.0)]:
        s.submit("ga-1", "ga", [(key, [1.0])])
        job = s.lease("w", now=1.0)
        ev = {**_ev(key, 5.0), "total_time_min": total, "gap_min": gap}
        s.complete(job.job_id, key, ev, now=1.0)
    assert [m.key for m in s.members()] == ["g-short", "g-long"]
    t = make()
    for key, gap in [("m-wide", 9.0), ("m-close", 2.0)]:
        t.submit("ga-1", "ga", [(key, [1.0])])
        job = t.lease("w", now=1.0)
        ev = {**_ev(key, 100.0), "gap_min": gap, "objective": "mission_time"}
        t.complete(job.job_id, key, ev, now=1.0)
    assert [m.key for m in t.members()] == ["m-close", "m-wide"] and t.best().key == "m-close"


def test_convergence_after_rounds_without_improvement(make) -> None:
    s = make(n=2, rounds=2)
    _evaluate(s, "a", 5.0)
    for i in range(3):
        _evaluate(s, f"x{i}", 6.0 + i)
        assert s.check_stop(now=1.0) is None
    _evaluate(s, "x9", 9.0)
    assert s.check_stop(now=1.0).startswith("converged")
    assert s.lease("w", now=2.0) is None


def test_the_sweeps_evaluations_do_not_fill_the_convergence_rounds(make) -> None:
    """A sweep's passes are not cut off by the rounds their own evaluations fill: only the
    other agents' evaluations count, and an improvement the sweep finds restarts the count."""
    s = make(n=2, rounds=2)
    _evaluate(s, "a", 5.0)
    for i in range(10):
        _evaluate(s, f"sweep{i}", 30.0, kind="sweep")
        assert s.check_stop(now=1.0) is None, i
    for i in range(3):
        _evaluate(s, f"x{i}", 6.0 + i)
        assert s.check_stop(now=1.0) is None
    _evaluate(s, "found", 4.0, kind="sweep")  # progress, whoever finds it
    for i in range(3):
        _evaluate(s, f"y{i}", 6.0 + i)
        assert s.check_stop(now=1.0) is None
    _evaluate(s, "y9", 9.0)
    assert s.check_stop(now=1.0) == (
        "converged: no improvement in 2 rounds of 2 evaluations (not counting the sweep agents')"
    )


def test_with_no_patient_kind_every_evaluation_fills_the_rounds(make) -> None:
    s = make(n=2, rounds=2, patient_kinds=[])
    _evaluate(s, "a", 5.0)
    for i in range(3):
        _evaluate(s, f"sweep{i}", 30.0, kind="sweep")
        assert s.check_stop(now=1.0) is None
    _evaluate(s, "sweep9", 30.0, kind="sweep")
    assert s.check_stop(now=1.0) == "converged: no improvement in 2 rounds of 2 evaluations"


def test_a_plan_counts_as_its_first_askers(make) -> None:
    """A plan the sweep asked first and the GA joined is the sweep's evaluation, and the
    other way round the GA's (as the member records its agent)."""
    s = make(n=2, rounds=2)
    _evaluate(s, "a", 5.0)
    s.submit("sweep-1", "sweep", [("p", [0.0] * 6 + [1.0])])
    s.submit("ga-1", "ga", [("p", [0.0] * 6 + [1.0])])
    s.submit("ga-1", "ga", [("q", [0.0] * 6 + [1.0])])
    s.submit("sweep-1", "sweep", [("q", [0.0] * 6 + [1.0])])
    for _ in range(2):
        job = s.lease("w", now=1.0)
        s.complete(job.job_id, job.key, _ev(job.key, 30.0), now=1.0)
    assert {k: s.archive[k].agent for k in "pq"} == {"p": "sweep-1", "q": "ga-1"}
    assert s.counted - s.counted_at_improvement == 1  # q's, not p's


def test_patient_agents_alone_still_end_a_run(make) -> None:
    """A team of sweep agents alone converges too, after PATIENCE_BOUND times the rounds."""
    s = make(n=2, rounds=2)
    _evaluate(s, "a", 5.0, kind="sweep")
    for i in range(PATIENCE_BOUND * 4 - 1):
        _evaluate(s, f"sweep{i}", 30.0, kind="sweep")
        assert s.check_stop(now=1.0) is None, i
    _evaluate(s, "sweep-last", 30.0, kind="sweep")
    assert s.check_stop(now=1.0) == (
        f"converged: no improvement in {PATIENCE_BOUND * 2} rounds of 2 evaluations (every agent's)"
    )


def test_the_uncounted_evaluations_stay_uncounted_after_a_reopen(tmp_path: Path) -> None:
    db = tmp_path / "s.db"
    s = SqliteStore(db, _config(n=2, rounds=2), now=0.0)
    _evaluate(s, "a", 5.0)
    _evaluate(s, "x0", 6.0)
    for i in range(5):
        _evaluate(s, f"sweep{i}", 30.0, kind="sweep")
    _evaluate(s, "found", 4.0, kind="sweep")  # the last progress, the sweep's, among its own
    _evaluate(s, "sweep9", 30.0, kind="sweep")
    _evaluate(s, "x1", 6.0)
    live = (s.counted, s.counted_at_improvement)
    s.close()
    s = SqliteStore.create_or_open(db, _config(n=2, rounds=2))
    assert (s.counted, s.counted_at_improvement) == live == (3, 2)  # a, x0, x1; at "found": a, x0
    _evaluate(s, "x2", 6.0)
    _evaluate(s, "x3", 6.0)
    assert s.check_stop(now=1.0) is None  # three of the four a convergence needs
    _evaluate(s, "x4", 6.0)
    assert s.check_stop(now=1.0).startswith("converged")


def test_a_run_recorded_before_patient_kinds_counts_every_evaluation_on_resume(tmp_path: Path) -> None:
    """Its recorded settings win: it converged counting the sweep's evaluations, and goes on."""
    db = tmp_path / "s.db"
    s = SqliteStore(db, _config(n=2, rounds=2), now=0.0)
    _evaluate(s, "a", 5.0)
    s.close()
    con = sqlite3.connect(db)
    (raw,) = con.execute("SELECT v FROM meta WHERE k = 'config'").fetchone()
    old = {k: v for k, v in json.loads(raw).items() if k != "patient_kinds"}
    con.execute("UPDATE meta SET v = ? WHERE k = 'config'", (json.dumps(old),))
    con.commit()
    con.close()
    s = SqliteStore.create_or_open(db, None)
    assert s.config.patient_kinds == []
    for i in range(3):
        _evaluate(s, f"sweep{i}", 30.0, kind="sweep")
        assert s.check_stop(now=1.0) is None
    _evaluate(s, "sweep9", 30.0, kind="sweep")
    assert s.check_stop(now=1.0) == "converged: no improvement in 2 rounds of 2 evaluations"


def test_a_depot_best_improving_counts_as_progress_and_survives_a_reopen(tmp_path: Path) -> None:
    """The overall best stays at 5.0 while depot 3's best walks down: the run goes on."""
    db = tmp_path / "s.db"
    s = SqliteStore(db, _config(n=2, rounds=2), now=0.0)
    _evaluate(s, "a", 5.0, depot=2.0)
    for i in range(6):
        _evaluate(s, f"d3-{i}", 20.0 - i, depot=3.0)
        assert s.check_stop(now=1.0) is None, i
    s.close()
    s = SqliteStore.create_or_open(db, _config(n=2, rounds=2))
    assert s.depot_best == {2.0: 5.0, 3.0: 15.0}
    for i in range(3):
        _evaluate(s, f"late-{i}", 15.0, depot=3.0)  # no better than depot 3's best: not progress
        assert s.check_stop(now=1.0) is None
    _evaluate(s, "late-9", 16.0, depot=3.0)
    assert s.check_stop(now=1.0).startswith("converged") and s.best().key == "a"


def test_limits(make) -> None:
    s = make(max_evals=2, max_minutes=1.0)
    _evaluate(s, "a", 5.0)
    assert s.check_stop(now=30.0) is None
    assert s.check_stop(now=61.0).startswith("max_minutes")
    t = make(max_evals=2)
    _evaluate(t, "a", 5.0)
    _evaluate(t, "b", 4.0)
    assert t.check_stop(now=1.0).startswith("max_evals")


def test_no_job_is_leased_past_the_evaluation_budget(make) -> None:
    """With 2 evaluations left, two leases are the budget: a run ends at max_evals, not at
    max_evals plus what was in flight when it was reached. A lease that runs out frees its
    share again (its late result would be a duplicate)."""
    s = make(max_evals=3, lease_s=10.0)
    s.submit("a", "ga", [(f"k{i}", [float(i)]) for i in range(5)])
    _ = s.lease("w1", now=0.0)
    s.complete(1, "k0", _ev("k0", 5.0), now=0.0)
    j2, j3 = s.lease("w1", now=0.0), s.lease("w2", now=0.0)
    assert j2 is not None and j3 is not None and s.lease("w3", now=0.0) is None
    s.complete(j2.job_id, j2.key, _ev(j2.key, 4.0), now=1.0)
    assert s.lease("w3", now=1.0) is None  # 2 evaluated + 1 in flight
    again = s.lease("w3", now=20.0)  # j3's lease ran out: its share is free
    assert again is not None and again.key == j3.key
    s.complete(again.job_id, again.key, _ev(again.key, 3.0), now=21.0)
    assert s.check_stop(now=21.0) == "max_evals reached" and s.evaluated == 3


def test_sqlite_resumes_the_run(tmp_path: Path) -> None:
    db = tmp_path / "run.db"
    s = SqliteStore(db, _config(), now=0.0)
    _evaluate(s, "a", 5.0)
    _evaluate(s, "b", 2.0)
    s.submit("nm-1", "nm", [("c", [1.0] * 7), ("d", [2.0] * 7)])
    leased = s.lease("w9", now=3.0)
    s.remove(["a"])
    before = (s.members(), dict(s.archive), s.history, s.seq, s.next_job_id, s.best_key, s.counts())
    assert s.feasible_members == 1  # "a" removed
    s.close()  # as if killed: every command already committed
    r = SqliteStore.create_or_open(db, None)
    assert (r.members(), dict(r.archive), r.history, r.seq, r.next_job_id, r.best_key, r.counts()) == before
    assert r.feasible_members == 1
    assert r.jobs[leased.job_id].status == "leased" and r.jobs[leased.job_id].worker == "w9"
    assert r.release_worker("w9") == 1
    assert r.lease("w1", now=4.0).key == leased.key
    assert r.agents["nm-1"].asked == 2 and r.evaluations["b"]["objective_min"] == 2.0


def test_a_resumed_runs_clock_goes_on_from_its_recorded_time_not_its_creation(tmp_path: Path) -> None:
    """A run stopped at 40 s of search and resumed an hour later is at 40 s, not 3640 s: its
    history's times and --max-minutes count the time a store served it. A run no store has
    served yet keeps its creation time (``ateams run`` creates it before its store starts)."""
    fresh = tmp_path / "fresh.db"
    SqliteStore(fresh, _config(), now=1000.0).close()
    assert SqliteStore.create_or_open(fresh, None, now=1002.0).elapsed(1002.0) == pytest.approx(2.0)
    db = tmp_path / "run.db"
    s = SqliteStore(db, _config(max_minutes=1.0), now=1000.0)
    s.submit("nm-1", "nm", [("a", [1.0] * 7)])
    job = s.lease("w1", now=1030.0)
    s.complete(job.job_id, "a", _ev("a", 5.0), now=1040.0)
    s.close()
    r = SqliteStore.create_or_open(db, None, now=4640.0)
    assert r.elapsed(4640.0) == pytest.approx(40.0)
    assert r.check_stop(4650.0) is None  # 50 s of search: under the minute
    assert r.check_stop(4661.0) == "max_minutes reached (1 min)"


def test_the_time_served_after_the_last_result_survives_a_resume(tmp_path: Path) -> None:
    """The store's housekeeping (check_stop, four times a second) saves its clock: a store
    stopped 19 s after its last result resumes at 59 s, not at that result's 40 s. A run
    created at a fake time and opened at another keeps to the fake clock (2 s from creation to
    its first command; the pause before the reopening not counted)."""
    db = tmp_path / "run.db"
    s = SqliteStore(db, _config(), now=1000.0)
    s.submit("nm-1", "nm", [("a", [1.0] * 7)])
    s.complete(s.lease("w1", now=1030.0).job_id, "a", _ev("a", 5.0), now=1040.0)
    for t in range(1041, 1060):
        s.check_stop(float(t))
    s.close()
    r = SqliteStore.create_or_open(db, None, now=9000.0)
    assert r.elapsed(9000.0) == pytest.approx(59.0)
    r.close()
    fresh = tmp_path / "fresh.db"
    SqliteStore(fresh, _config(), now=1000.0).close()
    f = SqliteStore.create_or_open(fresh, None, now=1002.0)
    f.submit("nm-1", "nm", [("a", [1.0] * 7)])
    f.close()
    assert SqliteStore.create_or_open(fresh, None, now=1003.0).elapsed(1003.0) == pytest.approx(2.0)


def test_sqlite_open_without_a_run_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no run recorded"):
        SqliteStore.create_or_open(tmp_path / "none.db", None)


def test_sqlite_never_overwrites_a_recorded_run(tmp_path: Path) -> None:
    db = tmp_path / "run.db"
    SqliteStore(db, _config()).close()
    with pytest.raises(FileExistsError, match="already holds run 'r1'"):
        SqliteStore(db, _config())


def test_a_job_asked_for_urgently_while_leased_goes_back_urgent(make) -> None:
    s = make()
    s.submit("g", "ga", [("a", [1.0])])
    assert s.lease("w1", now=0.0).key == "a"
    s.submit("n", "nm", [("a", [1.0])], priority=2)  # its worker still solving it
    s.submit("n", "nm", [("c", [3.0])], priority=1)
    assert s.release_worker("w1") == 1
    assert s.lease("w2", now=1.0).key == "a"


def test_agents_take_turns_for_the_workers(make) -> None:
    """A big batch does not hold the workers while another agent waits: one job each in turn."""
    s = make()
    s.submit("compass-1", "compass", [(f"c{i}", [float(i)]) for i in range(6)])
    s.submit("ga-1", "ga", [("g0", [0.0]), ("g1", [1.0])])
    keys = [s.lease("w", now=0.0).key for _ in range(5)]
    assert keys == ["c0", "g0", "c1", "g1", "c2"]
    s.submit("nm-1", "nm", [("n0", [0.0])])  # a newcomer goes next, then the turns go on
    assert [s.lease("w", now=0.0).key for _ in range(2)] == ["n0", "c3"]


def test_a_resumed_run_leases_its_urgent_jobs_first(tmp_path: Path) -> None:
    """Priorities are recorded with their jobs: a resumed run leased every queued job in
    submission order, its urgent ones (a raised one, one asked again while leased) too."""
    db = tmp_path / "run.db"
    s = SqliteStore(db, _config(), now=0.0)
    s.submit("ga-1", "ga", [("a", [1.0]), ("b", [2.0]), ("c", [3.0])])
    s.submit("nm-1", "nm", [("c", [3.0])], priority=2)  # c raised
    held = s.lease("w1", now=1.0)
    assert held.key == "c"
    s.submit("sweep-1", "sweep", [("c", [3.0])], priority=5)  # asked for again while leased
    s.submit("sweep-1", "sweep", [("d", [4.0])], priority=3)  # c leads it at 5 only, not at 2
    s.close()
    r = SqliteStore.create_or_open(db, None)
    assert r.release_worker("w1") == 1
    assert [r.lease("w2", now=2.0).key for _ in range(4)] == ["c", "d", "a", "b"]


OLD_JOBS = """CREATE TABLE jobs (
  job_id INTEGER PRIMARY KEY, key TEXT NOT NULL, params TEXT NOT NULL, agent TEXT NOT NULL,
  status TEXT NOT NULL, worker TEXT, lease_until REAL NOT NULL, attempt INTEGER NOT NULL,
  waiters TEXT NOT NULL)"""  # the jobs table before it kept their priority


def _with_old_jobs_table(db: Path, keep_config: bool = True) -> None:
    """The database as a release before the priority column wrote it (its rows kept)."""
    import sqlite3

    con = sqlite3.connect(db)
    con.executescript(
        "ALTER TABLE jobs RENAME TO jobs_new;"
        f"{OLD_JOBS};"
        "INSERT INTO jobs SELECT job_id, key, params, agent, status, worker, lease_until, attempt,"
        " waiters FROM jobs_new;"
        "DROP TABLE jobs_new;"
    )
    if not keep_config:
        con.execute("DELETE FROM meta")
    con.commit()
    con.close()


def test_a_run_recorded_before_jobs_kept_their_priority_resumes_and_records_it(tmp_path: Path) -> None:
    """Its jobs read back at priority 0, and its jobs table gets the column at the first
    write, not from a reader (a report of a live run)."""
    import sqlite3

    db = tmp_path / "old.db"
    s = SqliteStore(db, _config(), now=0.0)
    s.submit("ga-1", "ga", [("a", [1.0]), ("b", [2.0])])
    s.close()
    _with_old_jobs_table(db)

    def columns() -> set[str]:
        con = sqlite3.connect(db)
        try:
            return {c[1] for c in con.execute("PRAGMA table_info(jobs)")}
        finally:
            con.close()

    SqliteStore.create_or_open(db, None).close()  # read only
    assert "priority" not in columns()
    r = SqliteStore.create_or_open(db, None)
    assert {j.priority for j in r.jobs.values()} == {0}
    r.submit("nm-1", "nm", [("b", [2.0])], priority=3)
    r.close()
    assert "priority" in columns()
    assert SqliteStore.create_or_open(db, None).lease("w", now=1.0).key == "b"


def test_an_old_releases_tables_without_a_recorded_run_take_a_new_one(tmp_path: Path) -> None:
    """Tables made but no settings recorded (a crash in between): a new run is created there,
    and its first job is written into the old jobs table, its column added first."""
    db = tmp_path / "old.db"
    SqliteStore(db, _config(), now=0.0).close()
    _with_old_jobs_table(db, keep_config=False)
    s = SqliteStore(db, _config(), now=0.0)
    s.submit("ga-1", "ga", [("a", [1.0])], priority=2)
    s.close()
    assert SqliteStore.create_or_open(db, None).jobs[1].priority == 2


def test_members_recorded_without_a_tie_break_get_it_on_resume(tmp_path: Path) -> None:
    """A run recorded before members kept their tie-break resumes under one rule: each member's
    is computed again from its stored evaluation (else, under mission_time, the old members
    would tie by T_UGV and the new ones by the gap)."""
    import json
    import sqlite3

    db = tmp_path / "s.db"
    s = SqliteStore(db, _config(), now=0.0)
    s.submit("ga-1", "ga", [("old", [1.0])])
    job = s.lease("w", now=1.0)
    s.complete(job.job_id, "old", {**_ev("old", 100.0), "gap_min": 3.0, "objective": "mission_time"}, now=1.0)
    s.close()
    con = sqlite3.connect(db)
    (raw,) = con.execute("SELECT member FROM archive WHERE key = 'old'").fetchone()
    con.execute(
        "UPDATE archive SET member = ? WHERE key = 'old'", (json.dumps(json.loads(raw) | {"tie_min": None}),)
    )
    con.commit()
    con.close()
    s = SqliteStore.create_or_open(db, _config())
    assert s.archive["old"].tie_min == 3.0


def test_an_agents_stale_queue_entries_do_not_pile_up_under_its_oldest_job(make) -> None:
    """A job asked for again urgently leaves its first entry stale; under a job of the agent
    that is never leased (always outranked) such entries were never reached and grew with every
    request: now the heap is rebuilt once they outnumber the live ones."""
    s = make()
    s.submit("nm", "nm", [("oldest", [0.0])])
    for i in range(1000):
        s.submit("nm", "nm", [(f"k{i}", [float(i)])])
        s.submit("nm", "nm", [(f"k{i}", [float(i)])], priority=1)  # raised: its first entry stale
        job = s.lease("w", now=float(i))
        assert job.key == f"k{i}"
        s.complete(job.job_id, job.key, _ev(job.key, 1.0), now=float(i))
    assert s.queue.entries() < 100  # of 1001 entries pushed; 1001 without the rebuild
    assert s.lease("w", now=1000.0).key == "oldest"


def _rule_pick(s: MemoryStore) -> str | None:
    """The leasing rule as the store once computed it, by scanning every job: the highest
    priority, then the agent served least recently, then the oldest job."""
    queued = [j for j in sorted(s.jobs.values(), key=lambda j: j.job_id) if j.status == "queued"]
    if not queued:
        return None
    return max(queued, key=lambda j: (j.priority, -s.served.get(j.agent, -1))).key


@pytest.mark.parametrize("seed", range(6))
def test_the_indexed_queue_leases_as_the_rule_says_through_every_kind_of_change(
    make, seed: int, monkeypatch
) -> None:
    """Submissions, raised priorities, leases, expiries, released workers, results (late ones
    too) and removals in a random order: each lease is the job the rule picks from all the
    jobs, the queued and leased counts are the jobs' statuses, and the feasible count is the
    population's. On odd seeds every heap is rebuilt as soon as it holds a stale entry more
    than it has live ones."""
    import random

    from population_store import job_queue

    monkeypatch.setattr(job_queue, "STALE_SLACK", 0 if seed % 2 else job_queue.STALE_SLACK)
    rng = random.Random(seed)
    s, now, leased = make(), 0.0, []
    for _ in range(400):
        op = rng.random()
        if op < 0.05 and leased:  # asked again, urgently, while a worker holds it
            job = rng.choice(leased)
            s.submit("nm", "nm", [(job.key, job.params)], priority=3)
        elif op < 0.35:
            agent = rng.choice(["ga", "nm", "sweep", "compass"])
            keys = [f"k{rng.randrange(120)}" for _ in range(rng.randrange(1, 4))]
            s.submit(agent, agent, [(k, [float(k[1:])]) for k in keys], priority=rng.choice([0, 0, 1, 2]))
        elif op < 0.7:
            want = _rule_pick(s)
            job = s.lease(rng.choice(["w1", "w2"]), now)
            assert (job.key if job else None) == want
            if job is not None:
                leased.append(job)
        elif op < 0.85 and leased:
            job = leased.pop(rng.randrange(len(leased)))  # done, or late after its lease ran out
            s.complete(job.job_id, job.key, _ev(job.key, rng.random(), feasible=rng.random() < 0.5), now)
        elif op < 0.88:
            some = rng.sample(sorted(s.archive), min(3, len(s.archive)))
            s.remove(some + some[:1])  # a key named twice counts once
        elif op < 0.94:
            now += rng.choice([1.0, s.lease_s + 1])  # a lease or two may run out
            s.expire_leases(now)
        else:
            s.release_worker(rng.choice(["w1", "w2"]))
        statuses = [j.status for j in s.jobs.values()]
        assert s.counts() == (statuses.count("queued"), statuses.count("leased"))
        live = {a: n for a, n in s.queue._live.items() if n}
        assert live == dict(Counter(j.agent for j in s.jobs.values() if j.status == "queued"))
        assert s.feasible_members == sum(s.archive[k].feasible for k in s.population)
