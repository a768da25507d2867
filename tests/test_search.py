"""The agents' search logic, without a bus: bounds, the integer depot, canonical output, rules."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import pytest

from agents.search import AGENTS, ParamSpace, to_remove
from agents.search.constructor import Constructor
from agents.search.ga import GAImprover
from agents.search.nelder_mead import NelderMeadImprover
from agents.search.sweep import DIAL_TOGETHER, POSITIONS, StopSweepImprover, closing
from inner_solver import canonical_plan
from population_store.protocol import Member
from population_store.ranking import sort_members
from scenarios import load_scenario
from scenarios.geometry import RoadPos


def member(
    key: str, params: list[float], obj: float, feasible: bool = True, dropped: int = 0, eval_index: int = 100
) -> Member:
    """A member of a run well under way (past the NM's warm-up), unless eval_index says otherwise."""
    return Member(
        key=key,
        params=params,
        feasible=feasible,
        objective_min=obj,
        total_time_min=100.0,
        dropped=dropped,
        ugv_over_mj=0.0,
        agent="t",
        created_s=0.0,
        eval_index=eval_index,
    )


@dataclass
class FakeContext:
    """The Context protocol over a plain function: what the bus wrapper provides, minus the bus."""

    space: ParamSpace
    objective: object  # callable(params) -> (objective, feasible)
    capacity: int = 5
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))
    priority: int = 0
    members: dict = field(default_factory=dict)
    asked: list = field(default_factory=list)
    total: object = None  # optionally callable(params) -> the UGV's total time, min

    def population(self) -> list[Member]:
        return sort_members(list(self.members.values()))

    def evaluate(self, candidates: list[list[float]]) -> list[Member | None]:
        out = []
        for c in candidates:
            self.asked.append(c)
            key = ",".join(f"{v:.4f}" for v in c)
            obj, feas, *over = self.objective(c)  # optionally the UGV energy over capacity, MJ
            m = self.members.setdefault(key, member(key, c, obj, feas))
            if over:
                m = self.members[key] = m.model_copy(update={"ugv_over_mj": over[0]})
            if self.total is not None:
                m = self.members[key] = m.model_copy(update={"total_time_min": self.total(c)})
            out.append(m)
        return out

    def remove(self, keys: list[str], reason: str) -> int:
        return sum(self.members.pop(k, None) is not None for k in keys)

    def wait_for_change(self, timeout_s: float) -> None:
        pass

    stopped: str | None = None

    def stop(self, reason: str) -> None:
        self.stopped = reason


@pytest.fixture(scope="module")
def space() -> ParamSpace:
    """Scenario 1's bounds without the energy screen: these tests' objectives are made up."""
    return replace(ParamSpace.of(load_scenario("scenario1")), scenario=None)


@pytest.fixture(scope="module")
def screened_space() -> ParamSpace:
    return ParamSpace.of(load_scenario("scenario1"))


def runs_out_of_work(agent: object, ctx: FakeContext, steps: int, idle: int) -> bool:
    """Whether, within ``steps`` steps, ``idle`` steps in a row ask for no evaluation."""
    sizes = [len(ctx.asked)]
    for _ in range(steps):
        agent.step(ctx)
        sizes.append(len(ctx.asked))
        if len(sizes) > idle and sizes[-1] == sizes[-1 - idle]:
            return True
    return False


def test_agents_of_one_kind_in_one_run_draw_numbers_of_their_own() -> None:
    """``make_agent``'s instance: 0 draws what the seed always drew (a seeded run repeats), each
    other instance numbers of its own, for the agent's generator and its constructor's seed (two
    constructors proposed the same Latin hypercube, two NMs the same simplex)."""
    from agents.search import make_agent
    from population_store.protocol import RunConfig

    cfg = RunConfig(run="r", scenario=load_scenario("scenario1").model_dump(mode="json"), seed=7)
    draws = {i: make_agent("nm", 7, cfg, i)[1].random(4).tolist() for i in (0, 1, 2)}
    assert draws[0] == np.random.default_rng([7, sum(map(ord, "nm"))]).random(4).tolist()
    assert draws[0] != draws[1] != draws[2] != draws[0]
    assert make_agent("nm", 7, cfg, 1)[1].random(4).tolist() == draws[1]  # an instance repeats too
    space = ParamSpace.of(load_scenario("scenario1"))
    firsts = []
    for i in (0, 1):
        agent, rng = make_agent("constructor", 7, cfg, i)
        ctx = FakeContext(space, lambda x: (1.0, True), rng=rng)
        agent.step(ctx)
        firsts.append(ctx.asked)
    assert firsts[0] and firsts[1] and firsts[0] != firsts[1]


def test_a_nelder_mead_simplex_from_a_bound_spans_every_gene() -> None:
    """A start at a wait's bound (scenario 2's plateau has w2 = 2): every vertex differs from the
    start in its own gene, so the simplex is not flat in any (a step out of the box clipped back
    to the start made two vertices equal there, and that gene could never move)."""
    from agents.search.nelder_mead import inward

    low, high = np.zeros(3), np.full(3, 10.0)
    x0 = np.array([0.0, 5.0, 10.0])
    steps = inward(x0, np.array([-1.0, 2.0, 3.0]), low, high)
    assert steps.tolist() == [1.0, 2.0, -3.0]
    simplex = np.clip(np.vstack([x0, x0 + np.diag(steps)]), low, high)
    assert all(simplex[i + 1, i] != x0[i] for i in range(3))
    # The agent: from a plan at w2's least, every polish asks plans with another w2 (on the code
    # before, about half of these seeds' polishes asked w2 = 2 alone).
    space = ParamSpace.of(load_scenario("scenario2"))
    lo, hi = space.road_bounds()
    start = space.from_road(np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, 20.0, lo[3], 1.0]))
    for seed in range(8):
        ctx = FakeContext(space, lambda x: (float(sum(x[:6])), True), rng=np.random.default_rng(seed))
        ctx.members = {"s": member("s", start, 50.0)}
        NelderMeadImprover().step(ctx)
        assert {space.to_road(x)[3] for x in ctx.asked} != {lo[3]}, f"seed {seed}: w2 never moved"


def test_a_compass_polish_with_both_stops_held_in_place_ends_and_idles() -> None:
    """Sections of zero length are legal (``orders = [k, k]``): the stops cannot move, their
    steps are 0. A polish from a plan at both waits' longest, every neighbour worse, stalls
    once the waits' steps are below a minute, and the compass then idles (waits) with nothing
    left to polish, where it used to halve steps for ever without evaluating or waiting."""
    from agents.search.compass import CompassImprover
    from scenarios.model import StopRange

    sc = load_scenario("scenario3")
    held = {f"stop{i}": StopRange(branch=r.branch, orders=(1, 1)) for i, r in ((1, sc.stop1), (2, sc.stop2))}
    space = replace(ParamSpace.of(sc.model_copy(update=held)), scenario=None)
    lo, hi = space.road_bounds()
    start = space.from_road(np.array([lo[0], lo[1], hi[2], hi[3], 1.0]))

    class Waiting(FakeContext):
        waits = 0

        def wait_for_change(self, timeout_s: float) -> None:
            self.waits += 1

    ctx = Waiting(space, lambda x: (100.0, True))
    ctx.members = {"s": member("s", start, 1.0)}
    compass = CompassImprover()
    for _ in range(300):
        compass.step(ctx)
        if ctx.waits:
            break
    assert ctx.waits, f"the compass never idled ({len(ctx.asked)} evaluations asked)"
    assert 0 < len(ctx.asked) < 100


def sweeper() -> StopSweepImprover:
    """A sweep whose depots are all dialled, scouted and probed already: the tests of the sweep
    itself."""
    agent = StopSweepImprover()
    agent.dialled |= {1.0, 2.0, 3.0}
    agent.scouted |= {1.0, 2.0, 3.0}
    agent.edged |= {1.0, 2.0, 3.0}
    return agent


def in_bounds(space: ParamSpace, x: list[float]) -> bool:
    return bool(np.all(np.array(x) >= space.low - 1e-12) and np.all(np.array(x) <= space.high + 1e-12))


def test_registry_has_the_agents_and_the_baseline() -> None:
    assert set(AGENTS) == {"constructor", "ga", "nm", "compass", "sweep", "destroyer", "baseline"}
    assert {AGENTS[k](0).kind for k in AGENTS} == set(AGENTS)


def test_constructor_fills_to_n_feasible_within_bounds(space: ParamSpace) -> None:
    ctx = FakeContext(space, lambda x: (sum(x), x[6] != 3), capacity=6)
    c = Constructor(seed=1)
    for _ in range(10):
        c.step(ctx)
    assert sum(m.feasible for m in ctx.population()) >= 6
    assert c.proposals(ctx) == []  # full: it waits
    s = load_scenario("scenario1")
    for x in ctx.asked:
        assert in_bounds(space, x) and x[6] in (1.0, 2.0, 3.0)
        canonical_plan(s, x)  # every proposal is a valid plan
    assert {x[6] for x in ctx.asked} == {1.0, 2.0, 3.0}  # Latin hypercube spreads the depots


def test_constructor_trickles_after_a_whole_initial_pool(space: ParamSpace) -> None:
    ctx = FakeContext(space, lambda x: (sum(x), False), capacity=12)  # nothing feasible
    c = Constructor(seed=1)
    sizes = [len(c.proposals(ctx)) for _ in range(4)]
    assert sizes == [8, 4, 2, 2]  # 12 plans at up to 8 a step, then two at a time


def test_ga_children_in_bounds_with_integer_depot(space: ParamSpace) -> None:
    ctx = FakeContext(space, lambda x: (sum(x), True))
    pop = [member(f"m{i}", space.from_unit(np.random.default_rng(i).random(7)), float(i)) for i in range(6)]
    ctx.members = {m.key: m for m in pop}
    kids = GAImprover().children(ctx.population(), ctx, n=200)
    s = load_scenario("scenario1")
    for x in kids:
        assert in_bounds(space, x) and x[6] in (1.0, 2.0, 3.0)
        canonical_plan(s, x)
    parents_depots = {m.params[6] for m in pop}
    assert {x[6] for x in kids} >= parents_depots


def test_ga_depot_changes_only_by_its_mutation_and_then_to_another_depot(
    space: ParamSpace, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Parents all of depot 2: without the depot's mutation every child keeps depot 2, with it
    always on none does (the Gaussian on the depot gene nudged it to 1.9 now and then, and the
    mutation "to another depot" then drew from {2, 3})."""
    import agents.search.ga as ga

    pop = [
        member(f"m{i}", [*space.from_unit(np.random.default_rng(i).random(7))[:6], 2.0], float(i))
        for i in range(6)
    ]
    for rate, kept in ((0.0, True), (1.0, False)):
        monkeypatch.setattr(ga, "DEPOT_MUTATION", rate)
        ctx = FakeContext(space, lambda x: (sum(x), True))
        ctx.members = {m.key: m for m in pop}
        kids = GAImprover(screen=False).children(ctx.population(), ctx, n=400)
        assert all((x[6] == 2.0) == kept for x in kids), [x[6] for x in kids]


def test_nelder_mead_improves_from_the_best_and_holds_the_depot(space: ParamSpace) -> None:
    target = (space.low + space.high) / 2

    def bowl(x: list[float]) -> tuple[float, bool]:
        return float(np.sum(((np.array(x[:6]) - target[:6]) / space.span[:6]) ** 2)) * 100, True

    start = list(space.low + 0.1 * space.span)
    start[6] = 2.0
    ctx = FakeContext(space, bowl)
    ctx.members = {"s": member("s", start, bowl(start)[0])}
    before = ctx.population()[0].objective_min
    NelderMeadImprover().step(ctx)
    after = ctx.population()[0].objective_min
    assert after < 0.5 * before
    assert all(x[6] == 2.0 and in_bounds(space, x) for x in ctx.asked)
    assert len(ctx.asked) <= 45


SPAN = np.array([1.0, 1.0, 1.0, 1.0, 48.0, 48.0, 2.0])  # each gene's range, for the destroyer


def test_reflect_folds_an_overshoot_back_inside(space: ParamSpace) -> None:
    lo, span = space.low, space.span
    x = np.array(
        [
            lo[0] - 0.1 * span[0],
            lo[1] + 0.5 * span[1],
            lo[2] + span[2] + 0.25 * span[2],
            lo[3],
            1.0,
            53.0,
            3.0,
        ]
    )
    y = space.reflect(x)
    assert y[0] == pytest.approx(lo[0] + 0.1 * span[0])  # as far inside as it was outside
    assert y[1] == pytest.approx(x[1]) and y[3] == pytest.approx(x[3])  # inside: unchanged
    assert y[2] == pytest.approx(lo[2] + 0.75 * span[2])
    assert (y[4], y[5], y[6]) == pytest.approx((3.0, 47.0, 3.0))  # waits fold at 2 and 50; depot kept


def test_destroyer_rules() -> None:
    p = [1.0, 2.0, 3.0, 4.0, 10.0, 20.0, 1.0]
    near = [1.005, 2.0, 3.0, 4.005, 10.0, 20.0, 1.0]
    other_wait = [1.0, 2.0, 3.0, 4.0, 20.0, 20.0, 1.0]
    pop = sort_members(
        [
            member("a", p, 5.0),
            member("a2", near, 5.005),  # within 5% of every range: crowded out by a
            member("b", other_wait, 5.0),  # a wait 10 min (21% of its range) away: kept
            member("c", [9.0] * 6 + [2.0], 7.0),
            member("bad", [9.0] * 6 + [3.0], 1.0, feasible=False, dropped=2),
        ]
    )
    drop, why = to_remove(pop, capacity=2, span=SPAN)
    assert set(drop) == {"bad", "a2", "c"}
    assert "1 infeasible" in why and "1 crowded" in why and "beyond capacity 2" in why
    # With too few feasible members, infeasible ones stay so the GA has parents.
    few = sort_members([member("a", p, 5.0), member("bad", [*p[:6], 3.0], 1.0, feasible=False, dropped=1)])
    assert to_remove(few, capacity=5, span=SPAN)[0] == []


def test_destroyer_spares_the_best_of_each_depot_when_trimming() -> None:
    # 12 good depot-1 plans and 3 worse ones from depot 2 and 3; capacity 12 (niche of 2).
    pop = [member(f"a{i}", [float(i)] * 4 + [10.0, 20.0, 1.0], 1.0 + i) for i in range(12)]
    pop += [
        member("b0", [0.5] * 4 + [10.0, 20.0, 2.0], 50.0),
        member("b1", [0.7] * 4 + [10.0, 20.0, 2.0], 51.0),
    ]
    pop += [member("c0", [0.9] * 4 + [10.0, 20.0, 3.0], 60.0)]
    drop, why = to_remove(sort_members(pop), capacity=12, span=SPAN)
    assert set(drop) == {"a9", "a10", "a11"}  # the two depot-2 and the one depot-3 plans survive
    assert "3 beyond capacity 12" in why


def test_destroyer_spares_the_least_infeasible_of_a_depot_without_feasible_plans() -> None:
    from population_store.ranking import FAILED_DROPPED

    good = [member(f"a{i}", [float(i)] * 4 + [10.0, 20.0, 1.0], 1.0 + i) for i in range(12)]
    near = member("d3near", [0.5] * 4 + [10.0, 20.0, 3.0], 50.0, feasible=False, dropped=1)
    far = member("d3far", [0.6] * 4 + [10.0, 20.0, 3.0], 50.0, feasible=False, dropped=9)
    broken = member("d2failed", [0.7] * 4 + [10.0, 20.0, 2.0], 1.0, feasible=False, dropped=FAILED_DROPPED)
    drop, why = to_remove(sort_members([*good, near, far, broken]), capacity=12, span=SPAN)
    # Niche of 2 a depot: both depot-3 plans are its least infeasible seeds; a failed one is none.
    assert "d3near" not in drop and "d3far" not in drop and "d2failed" in drop
    assert set(drop) == {"d2failed", "a10", "a11"} and "1 infeasible" in why


def test_a_near_duplicate_is_crowded_out_where_10_m_exceeds_5_percent_of_a_range() -> None:
    narrow = np.array([1.0, 1.0, 0.05, 1.0, 48.0, 48.0, 2.0])  # a 50 m wide stop-2 x range
    a = member("a", [1.0, 2.0, 3.0, 4.0, 10.0, 20.0, 1.0], 5.0)
    b = member("b", [1.0, 2.0, 3.006, 4.0, 10.0, 20.0, 1.0], 5.004)  # 6 m, 12% of that range
    c = member("c", [1.0, 2.0, 3.007, 4.0, 10.0, 20.0, 1.0], 6.0)  # as far, but 1 min worse: kept
    drop, _ = to_remove(sort_members([a, b, c]), capacity=30, span=narrow)
    assert drop == ["b"]


def test_a_polish_trail_is_cleared_to_its_best() -> None:
    # Ten plans a few metres and a minute apart on one depot (a polish's trail), each better
    # than the last; one plan with the same genes on another depot; one 10% of a range away.
    trail = [
        member(f"t{i}", [1.0 + 0.004 * i, 2.0, 3.0, 4.0, 10.0 + i % 2, 20.0, 1.0], 5.0 + i) for i in range(10)
    ]
    other_depot = member("d2", [1.0, 2.0, 3.0, 4.0, 10.0, 20.0, 2.0], 30.0)
    apart = member("apart", [1.1, 2.0, 3.0, 4.0, 10.0, 20.0, 1.0], 20.0)
    drop, why = to_remove(sort_members([*trail, other_depot, apart]), capacity=30, span=SPAN)
    assert set(drop) == {f"t{i}" for i in range(1, 10)} and "9 crowded" in why


def test_a_duplicate_does_not_hold_a_niche_place() -> None:
    good = [member(f"a{i}", [float(i)] * 4 + [10.0, 20.0, 1.0], 1.0 + i) for i in range(12)]
    b = [member(f"b{i}", [0.5 + i] * 4 + [10.0, 20.0, 2.0], 50.0 + i) for i in range(3)]
    dup = member("b0dup", [0.5] * 4 + [10.0, 20.0, 2.0], 50.001)
    drop, _ = to_remove(sort_members([*good, *b, dup]), capacity=12, span=SPAN)
    assert "b0dup" in drop and "b1" not in drop and "b2" in drop  # b1 takes the niche place


def test_the_destroyers_array_crowding_is_the_pairwise_same_niche() -> None:
    from agents.search.destroyer import Crowding, same_niche

    rng = np.random.default_rng(7)
    narrow = np.array([1.0, 1.0, 0.05, 1.0, 48.0, 48.0, 2.0])  # 5% of stop 2's x is 2.5 m
    steps = [0.0, 0.004, 0.006, 0.012, 0.02, 0.04]  # km, or of a gene's range: the 10 m and 5% edges
    for span in (SPAN, narrow):
        for _ in range(60):
            # Each plan a copy of an earlier one with one gene moved (a wait by whole minutes),
            # so that pairs near both edges, a niche's and a near duplicate's, are common.
            pool = [member("m0", [1.0, 2.0, 3.0, 4.0, 10.0, 20.0, 1.0], 5.0)]
            for i in range(1, int(rng.integers(1, 30))):
                genes = list(pool[int(rng.integers(len(pool)))].params)
                g = int(rng.integers(7))
                if g < 4:
                    genes[g] += float(rng.choice(steps)) * float(rng.choice([1.0, span[g]]))
                elif g < 6:
                    genes[g] += float(rng.choice([0.0, 1.0, 3.0]))
                else:
                    genes[g] = float(rng.integers(1, 3))
                pool.append(member(f"m{i}", genes, float(rng.choice([5.0, 5.004, 5.02]))))
            crowds, kept = Crowding(pool, span), []
            for i, m in enumerate(pool):
                assert crowds.crowded(i) == any(same_niche(m, k, span) for k in kept)
                if i % 3:  # keep some, as the destroyer keeps the uncrowded ones
                    crowds.keep(i)
                    kept.append(m)


def test_constructor_trickles_while_niche_seeds_hold_places(space: ParamSpace) -> None:
    ctx = FakeContext(space, lambda x: (sum(x), True), capacity=12)
    good = [member(f"a{i}", [float(i)] * 4 + [10.0, 20.0, 1.0], 1.0 + i) for i in range(10)]
    seeds = [
        member(f"s{i}", [0.5 + i] * 4 + [10.0, 20.0, 3.0], 9.0, feasible=False, dropped=1) for i in range(2)
    ]
    ctx.members = {m.key: m for m in good + seeds}
    assert len(Constructor(seed=0).proposals(ctx)) == 2  # as many as the pool is short of feasible
    ctx.members.update({f"f{i}": member(f"f{i}", [2.0 + i] * 4 + [10.0, 20.0, 2.0], 30.0) for i in range(2)})
    assert Constructor(seed=0).proposals(ctx) == []


def test_ga_mates_are_two_members(space: ParamSpace) -> None:
    ctx = FakeContext(space, lambda x: (sum(x), True), rng=np.random.default_rng(2))
    # A child of a plan with itself keeps its waits exactly unless they mutate (80% each); a
    # blend of the two plans' waits (10 and 40 min) never lands on either exactly.
    lo = member("lo", [*space.low[:4], 10.0, 10.0, 1.0], 1.0)
    hi = member("hi", [*space.high[:4], 40.0, 40.0, 3.0], 2.0)
    ctx.members = {m.key: m for m in (lo, hi)}
    kids = GAImprover().children(ctx.population(), ctx, n=200)
    assert not any(x[4] == x[5] and x[4] in (10.0, 40.0) for x in kids)


def test_ga_mates_share_a_depot_when_the_pool_allows(space: ParamSpace) -> None:
    ctx = FakeContext(space, lambda x: (sum(x), True), rng=np.random.default_rng(5))
    ones = [member(f"o{i}", [*space.low[:2], *space.low[2:4], 2.0, 2.0, 1.0], float(i)) for i in range(3)]
    threes = [member(f"t{i}", [*space.high[:4], 50.0, 50.0, 3.0], 10.0 + i) for i in range(3)]
    ctx.members = {m.key: m for m in ones + threes}
    kids = GAImprover().children(ctx.population(), ctx, n=300)
    # Depot-1 parents wait 2 min, depot-3 parents 50: a kid of two same-depot parents keeps its
    # parents' wait (plus at most a small mutation); only a depot mutation (10%) mismatches.
    mixed = sum((x[6] == 1.0) != (x[4] < 26.0) for x in kids)
    assert mixed <= 0.15 * len(kids)


def test_nelder_mead_starts_from_unpolished_members_and_other_depots(space: ParamSpace) -> None:
    from agents.search.nelder_mead import start_candidates

    a = member("a", [1.0] * 6 + [1.0], 1.0)
    b = member("b", [1.0] * 6 + [1.0], 2.0)
    c = member("c", [1.0] * 6 + [3.0], 9.0)
    order = [m.key for m in start_candidates(sort_members([a, b, c]))]
    assert order == ["a", "c", "b"]  # the best, the other depot's best, then the rest
    nm = NelderMeadImprover()
    rng = np.random.default_rng(0)
    picks = []
    for _ in range(3):
        m = nm.choose(sort_members([a, b, c]), rng)
        nm.polished.add(m)
        picks.append(m.key)
    assert picks == ["a", "c", "b"]
    restarts = {nm.choose(sort_members([a, b, c]), np.random.default_rng(i)).key for i in range(20)}
    assert restarts == {"a", "b", "c"}  # then restarts from any of them


def test_a_plan_that_ties_a_polished_start_of_its_depot_counts_as_polished(space: ParamSpace) -> None:
    """Scenario 2's d2 plateau: plans at the same objective that differ in w1 alone. Once one of
    them has been polished, the local searches move on to the other depot's best."""
    from agents.search.compass import CompassImprover

    first = member("p1", [1.0] * 6 + [2.0], 28.07)
    tie = member("p2", [2.0] * 6 + [2.0], 28.075).model_copy(update={"total_time_min": 90.0})
    other = member("d3", [1.0] * 6 + [3.0], 32.65)
    nm = NelderMeadImprover()
    nm.polished.add(first)
    pool = sort_members([first, tie, other])
    assert pool[0].key == "p2"  # the tie ranks first by its shorter total time
    assert tie in nm.polished and other not in nm.polished
    assert nm.choose(pool, np.random.default_rng(0)).key == "d3"
    better = member("p3", [3.0] * 6 + [2.0], 28.0)
    assert better not in nm.polished  # better by more than the threshold: a new start
    compass = CompassImprover()
    compass.polished.add(first)
    assert compass.begin(pool, FakeContext(space, lambda x: (0.0, True))).start.key == "d3"


def test_nelder_mead_polish_asks_the_reflection_and_expansion_together() -> None:
    """The simplex converges on a bowl within the bounds, and a step asks two points at once
    (the expansion beside the reflection), one (a contraction) or a shrink's n: asked one at a
    time, a polish took four times the wall time of the lockstep's in an asynchronous run."""
    from agents.search.nelder_mead import polish

    centre = np.array([0.3, -0.2])
    batches: list[int] = []

    def f(xs: list[np.ndarray]) -> list[float]:
        batches.append(len(xs))
        return [float(np.sum((x - centre) ** 2)) for x in xs]

    x0 = np.array([[1.0, 1.0], [1.5, 1.0], [1.0, 0.4]])
    low, high = np.array([-1.0, -1.0]), np.array([2.0, 2.0])
    seen: list[np.ndarray] = []

    def g(xs: list[np.ndarray]) -> list[float]:
        seen.extend(xs)
        return f(xs)

    polish(g, x0, f(list(x0)), low, high)
    best = min(seen, key=lambda x: float(np.sum((x - centre) ** 2)))
    assert np.allclose(best, centre, atol=0.01)
    assert all(np.all(x >= low) and np.all(x <= high) for x in seen)
    assert batches[1:] and set(batches[1:]) <= {1, 2} and batches[1:].count(2) > batches[1:].count(1)
    # A bound in the way: the minimum is clipped to it, not stepped past.
    seen.clear()
    polish(g, x0, f(list(x0)), np.array([0.5, 0.5]), high)
    assert np.allclose(min(seen, key=lambda x: float(np.sum((x - centre) ** 2))), [0.5, 0.5], atol=0.01)


def test_nelder_mead_waits_for_the_first_plans_before_it_polishes(space: ParamSpace) -> None:
    """Its jobs go first: started on the run's first feasible plan, it would walk from it ahead
    of the constructor's first batch, whatever its depot."""
    from agents.search.base import WARMUP_EVALS

    start = list(space.clip([10.0, 5.0, 8.0, 9.0, 20.0, 20.0, 2.0]))
    ctx = FakeContext(space, lambda x: (sum(x), True))
    ctx.members = {"s": member("s", start, sum(start), eval_index=3)}
    NelderMeadImprover().step(ctx)
    assert ctx.asked == []
    ctx.members["t"] = member("t", start, 1e3, feasible=False, eval_index=WARMUP_EVALS)
    NelderMeadImprover().step(ctx)
    assert ctx.asked and all(x[6] == 2.0 for x in ctx.asked)


def test_nelder_mead_asks_first_only_for_a_polish_from_the_best(space: ParamSpace) -> None:
    start = list(space.clip([10.0, 5.0, 8.0, 9.0, 20.0, 20.0, 2.0]))
    other = list(space.clip([12.0, 6.0, 9.0, 10.0, 30.0, 10.0, 3.0]))
    ctx = FakeContext(space, lambda x: (500.0, True))  # nothing improves: the pool stays as it is
    ctx.members = {"a": member("a", start, 20.0), "b": member("b", other, 30.0)}
    nm = NelderMeadImprover()
    nm.step(ctx)
    assert ctx.priority == 1 and all(x[6] == 2.0 for x in ctx.asked)  # from the best, d2
    ctx.asked.clear()
    nm.step(ctx)
    assert ctx.priority == 0 and all(x[6] == 3.0 for x in ctx.asked)  # then d3's best: in turn


def test_nelder_mead_ends_a_polish_that_stops_improving(space: ParamSpace) -> None:
    """On a plateau a polish gives up after STALL_EVALS evaluations (the batch under way
    finished: at most a shrink's six), not its whole budget."""
    from agents.search.nelder_mead import MAX_EVALS, STALL_EVALS

    ctx = FakeContext(space, lambda x: (28.07, True))
    start = list(space.clip([10.0, 5.0, 8.0, 9.0, 20.0, 20.0, 2.0]))
    ctx.members = {"s": member("s", start, 28.07)}
    NelderMeadImprover().step(ctx)
    assert STALL_EVALS + 6 < MAX_EVALS and STALL_EVALS <= len(ctx.asked) < STALL_EVALS + 6

    ctx = FakeContext(space, lambda x: (sum(x), True))  # improving: runs its whole budget
    ctx.members = {"s": member("s", start, sum(start))}
    NelderMeadImprover().step(ctx)
    assert len(ctx.asked) > STALL_EVALS


def test_compass_polls_a_chunk_at_a_time_and_repeats_the_move_that_improved(space: ParamSpace) -> None:
    """Opportunistic polling: a step evaluates at most CHUNK plans, moves at the first that
    improves, and the next poll starts with that move's direction (with the doubled step)."""
    from agents.search.compass import CHUNK, CompassImprover

    lo, hi = space.road_bounds()

    def downhill(x: list[float]) -> tuple[float, bool]:
        return 50.0 + space.to_road(x)[1], True  # better nearer stop 2's section start

    start = space.from_road(np.array([lo[0], hi[1], 20.0, 20.0, 2.0]))
    ctx = FakeContext(space, downhill)
    ctx.members = {"s": member("s", start, downhill(start)[0])}
    agent = CompassImprover()
    agent.step(ctx)
    assert len(ctx.asked) <= CHUNK
    moved = space.to_road(ctx.population()[0].params)
    assert moved[1] < hi[1]
    agent.step(ctx)
    first_of_next = space.to_road(ctx.asked[len(ctx.asked) - CHUNK])
    assert first_of_next[1] < moved[1] and np.allclose(first_of_next[[0, 2, 3]], moved[[0, 2, 3]])
    assert hi[1] - first_of_next[1] > 2.5 * (hi[1] - moved[1])  # the step doubled


def test_a_compass_chunk_cut_short_by_a_silent_store_is_asked_again(space: ParamSpace) -> None:
    """A store silent too long raises TimeoutError from ``evaluate`` and the agent's loop
    retries the step: the retry asks the chunk that was cut short, as a step without the
    silence does (the chunk was taken off the poll before it was asked, and skipped)."""
    from agents.search.compass import CompassImprover

    lo, hi = space.road_bounds()
    start = space.from_road(np.array([lo[0], hi[1], 20.0, 20.0, 2.0]))

    def flat(x: list[float]) -> tuple[float, bool]:
        return 50.0, True

    class Silent(FakeContext):
        silent = True

        def evaluate(self, candidates: list[list[float]]) -> list[Member | None]:
            if self.silent:
                self.silent = False
                raise TimeoutError("ateams/r/results: no answer")
            return super().evaluate(candidates)

    asked = []
    for ctx in (FakeContext(space, flat), Silent(space, flat)):
        ctx.members = {"s": member("s", start, 50.0)}
        agent = CompassImprover()
        if isinstance(ctx, Silent):
            with pytest.raises(TimeoutError):
                agent.step(ctx)
        agent.step(ctx)
        asked.append(ctx.asked)
    assert asked[1] == asked[0] and asked[0]


def test_baseline_runs_whole_generations_keeps_elites_then_stops(space: ParamSpace) -> None:
    from agents.search.baseline import BaselineGA

    ctx = FakeContext(space, lambda x: (sum(x), True))
    ga = BaselineGA(seed=3, population=6, generations=3)
    for _ in range(3):
        ga.step(ctx)
    assert ctx.stopped is None and len(ctx.asked) == 18
    gens = [ctx.asked[i : i + 6] for i in range(0, 18, 6)]
    best_of_first = sorted(gens[0], key=sum)[:2]
    assert gens[1][:2] == best_of_first  # two elites carried over
    assert all(in_bounds(space, x) and x[6] in (1.0, 2.0, 3.0) for x in ctx.asked)
    ga.step(ctx)
    assert ctx.stopped == "baseline: 3 generations of 6" and len(ctx.asked) == 18


def test_latin_hypercube_puts_one_point_in_each_slice_of_every_axis() -> None:
    from agents.search.space import latin_hypercube

    u = latin_hypercube(np.random.default_rng(0), 10)
    assert u.shape == (10, 7) and np.all((u >= 0) & (u < 1))
    assert all(sorted((u[:, j] * 10).astype(int)) == list(range(10)) for j in range(7))
    assert np.array_equal(u, latin_hypercube(np.random.default_rng(0), 10))  # seeded: repeats


def test_road_coordinates_round_trip_on_the_road(space: ParamSpace) -> None:
    lo, hi = space.road_bounds()
    rng = np.random.default_rng(3)
    for _ in range(20):
        r = lo + rng.random(5) * (hi - lo)
        r[2:4], r[4] = np.round(r[2:4]), rng.integers(1, 4)
        x = space.from_road(r)
        assert in_bounds(space, x)
        assert np.allclose(space.to_road(x), r, atol=1e-6)
    # past a section's end: clipped onto it, not off the road
    assert np.allclose(space.to_road(space.from_road(hi + 5.0))[:2], hi[:2], atol=1e-6)


def test_compass_walks_down_to_the_feasible_edge_and_holds_the_depot(space: ParamSpace) -> None:
    """The shape measured around scenario 1's best plan: 1 min worse per minute of w2 above the
    smallest feasible w2, worse the farther stop 2 is along its section, flat in stop 1 and w1."""
    from agents.search.compass import CompassImprover

    lo, hi = space.road_bounds()

    def edge(x: list[float]) -> tuple[float, bool]:
        r = space.to_road(x)
        return 90.0 + (r[3] - 13) + 2.0 * (r[1] - lo[1]), bool(r[3] >= 13)

    start = space.from_road(np.array([lo[0], (lo[1] + hi[1]) / 2, 30.0, 31.0, 2.0]))
    ctx = FakeContext(space, edge)
    ctx.members = {"s": member("s", start, edge(start)[0])}
    agent = CompassImprover()
    for _ in range(200):  # steps of a chunk of the poll each
        agent.step(ctx)
    best = ctx.population()[0]
    r = space.to_road(best.params)
    assert r[3] == 13 and r[1] - lo[1] < 0.05, r
    assert all(x[6] == 2.0 and in_bounds(space, x) for x in ctx.asked)
    waits = [x[4:6] for x in ctx.asked]
    assert all(float(w).is_integer() for pair in waits for w in pair)
    # Once every starting point has been polished it waits instead of spending evaluations.
    assert runs_out_of_work(agent, ctx, steps=300, idle=5), "the compass never ran out of plans to polish"


def test_compass_follows_an_edge_that_no_single_gene_step_improves(space: ParamSpace) -> None:
    """Scenario 1's d1 and d2 basins: stop 2 nearer its section's start is better, but needs a
    longer w2 to stay feasible. Alone, a step of stop 2 is infeasible and a minute more of w2 is
    worse; the two together improve, and the compass walks along that edge."""
    from agents.search.compass import CompassImprover

    lo, hi = space.road_bounds()

    def ridge(x: list[float]) -> tuple[float, bool]:
        r = space.to_road(x)
        t = r[1] - lo[1]
        return 90.0 + r[3] + 3.0 * t, bool(r[3] >= 20.0 - 2.0 * t)

    t0 = (hi[1] - lo[1]) / 2
    start = space.from_road(np.array([lo[0], lo[1] + t0, 30.0, np.ceil(20.0 - 2.0 * t0), 2.0]))
    ctx = FakeContext(space, ridge)
    ctx.members = {"s": member("s", start, ridge(start)[0])}
    agent = CompassImprover()
    for _ in range(300):
        agent.step(ctx)
    r = space.to_road(ctx.population()[0].params)
    assert r[1] - lo[1] < t0 / 2, f"stayed at {r[1] - lo[1]:.2f} km of {t0:.2f}"


def test_compass_gives_way_to_a_much_better_plan_of_its_depot(space: ParamSpace) -> None:
    """A polish runs while it improves; when another agent finds a plan of the same depot more
    than a minute better, the next step polishes that one instead."""
    from agents.search.compass import CompassImprover

    lo, hi = space.road_bounds()

    def slope(x: list[float]) -> tuple[float, bool]:
        r = space.to_road(x)
        return 60.0 + r[3] + (r[1] - lo[1]), True

    start = space.from_road(np.array([lo[0], hi[1], 30.0, 40.0, 3.0]))
    ctx = FakeContext(space, slope)
    ctx.members = {"s": member("s", start, slope(start)[0])}
    agent = CompassImprover()
    agent.step(ctx)
    assert agent.polish is not None and agent.polish.start.key == "s"
    agent.step(ctx)
    assert agent.polish.start.key == "s", "a polish that improves goes on"
    other = space.from_road(np.array([lo[0], hi[1], 30.0, 10.0, 3.0]))
    ctx.members["found"] = member("found", other, 20.0)  # found by another agent
    agent.step(ctx)
    assert agent.polish.start.key == "found"


def test_compass_repairs_a_depot_that_has_no_feasible_plan(space: ParamSpace) -> None:
    """d1's only plans exceed the UGV's energy (farther out on stop 1 is worse): its least
    infeasible plan is polished right after the best, and the walk reaches a feasible d1 plan."""
    from agents.search.compass import CompassImprover

    lo, hi = space.road_bounds()
    cut = lo[0] + 0.3 * (hi[0] - lo[0])

    def energy(x: list[float]) -> tuple[float, bool, float]:
        r = space.to_road(x)
        if r[4] == 1.0:
            return 50.0 + r[3], bool(r[0] <= cut), max(0.0, r[0] - cut)
        return 100.0 + r[3], True, 0.0

    d2 = space.from_road(np.array([lo[0], lo[1], 20.0, 20.0, 2.0]))
    d1_far = space.from_road(np.array([hi[0], lo[1], 20.0, 20.0, 1.0]))
    d1_farther = space.from_road(np.array([hi[0], hi[1], 20.0, 30.0, 1.0]))
    ctx = FakeContext(space, energy)
    ctx.members = {}
    for key, x in (("d2", d2), ("d1", d1_far), ("d1b", d1_farther)):
        obj, feasible, over = energy(x)
        ctx.members[key] = member(key, x, obj, feasible).model_copy(update={"ugv_over_mj": over})
    assert [m.key for m in CompassImprover.starts(ctx.population())] == ["d2", "d1"]
    agent = CompassImprover()
    for _ in range(150):
        agent.step(ctx)
    best = ctx.population()[0]
    assert best.feasible and best.params[6] == 1.0 and best.objective_min < 100.0


def test_constructor_sends_plans_within_the_ugvs_energy(screened_space: ParamSpace) -> None:
    """On scenario 1 only about 8% of random depot-1 plans are within the UGV's energy; the
    constructor draws a plan's stops and waits again until it is, its depot kept."""
    ctx = FakeContext(screened_space, lambda x: (sum(x), False), capacity=24)
    plans = Constructor(seed=2).proposals(ctx) + Constructor(seed=3).proposals(ctx)
    assert all(screened_space.over_energy_mj(x) == 0.0 for x in plans)
    assert sum(x[6] == 1.0 for x in plans) >= 3  # the depots still spread


def test_ga_breeds_children_within_the_ugvs_energy_and_the_baseline_does_not(
    screened_space: ParamSpace,
) -> None:
    """Parents on the energy's edge: unscreened, many children fall over it; screened, none."""
    space = screened_space
    lo, hi = space.road_bounds()
    rng = np.random.default_rng(4)
    pop = []
    while len(pop) < 8:  # depot-1 plans within the energy, long waits: near its edge
        x = space.from_road(np.array([*rng.uniform(lo[:2], hi[:2]), *rng.uniform(30, 50, 2), 1.0]))
        if space.over_energy_mj(x) == 0.0:
            pop.append(member(f"m{len(pop)}", x, float(len(pop))))
    ctx = FakeContext(space, lambda x: (sum(x), True))
    ctx.members = {m.key: m for m in pop}
    plain = GAImprover(screen=False).children(ctx.population(), ctx, n=60)
    screened = GAImprover().children(ctx.population(), ctx, n=60)
    assert sum(space.over_energy_mj(x) > 0 for x in plain) >= 5
    assert sum(space.over_energy_mj(x) > 0 for x in screened) == 0


def test_local_searches_do_not_evaluate_plans_over_the_ugvs_energy(screened_space: ParamSpace) -> None:
    """The NM and the compass polish a plan on the energy's edge (better with longer waits):
    every plan they ask for is within the energy, and they still improve."""
    from agents.search.compass import CompassImprover

    space = screened_space
    lo, hi = space.road_bounds()

    def longer_waits(x: list[float]) -> tuple[float, bool]:
        return 200.0 - x[4] - x[5], True

    start = None
    for w in range(50, 1, -1):  # the longest equal waits within the energy (13 min)
        start = space.from_road(np.array([lo[0], (lo[1] + hi[1]) / 2, w, w, 1.0]))
        if space.over_energy_mj(start) == 0.0:
            break
    assert 2 < start[4] < 50
    for agent, steps in ((NelderMeadImprover(), 1), (CompassImprover(), 40)):
        ctx = FakeContext(space, longer_waits)
        ctx.members = {"s": member("s", start, longer_waits(start)[0])}
        for _ in range(steps):
            agent.step(ctx)
        assert ctx.asked and all(space.over_energy_mj(x) == 0.0 for x in ctx.asked), agent.kind
        assert ctx.population()[0].objective_min < longer_waits(start)[0], agent.kind
    # The sweep's waits run up to the bound, over the energy here: it asks only for plans within.
    ctx = FakeContext(space, lambda x: (1.0, x[5] >= 40))
    ctx.members = {"s": member("s", start, 1.0), **_stalled(space, ctx.capacity)}
    sweeper().step(ctx)
    assert ctx.asked and all(space.over_energy_mj(x) == 0.0 for x in ctx.asked)


def test_compass_walks_a_plateau_to_its_edge_by_the_waits(space: ParamSpace) -> None:
    """Scenario 2's shape at its best stops: 22.7 + w2 for any w1 from 18 up (flat to a tenth of
    a minute), the total wait plus 3.9 below that, infeasible under 19 min in all; with stop 1
    in the first half of its section, 22.7 + w2 for every w1. From w1 = 32, w2 = 2 (24.7) no
    step lowers the objective; walking w1 down the plateau (each tie shorter in total) reaches
    the edge, 22.9. A step of stop 1 towards its start ties too and shortens the drive more,
    but leads off the edge's half: the walk takes the waits' ties only."""
    from agents.search.compass import CompassImprover

    lo, hi = space.road_bounds()

    def along(x: list[float]) -> float:
        return (space.to_road(x)[0] - lo[0]) / (hi[0] - lo[0])

    def dial(x: list[float]) -> tuple[float, bool]:
        w1, w2 = space.to_road(x)[2:4]
        if w1 >= 18 or along(x) < 0.5:
            return 22.7 + w2 + 0.1 * (w1 % 3 == 0), True
        return w1 + w2 + 3.9, bool(w1 + w2 >= 19)

    start = space.from_road(np.array([lo[0] + 0.75 * (hi[0] - lo[0]), (lo[1] + hi[1]) / 2, 32.0, 2.0, 3.0]))
    ctx = FakeContext(space, dial, total=lambda x: 180.0 + x[4] + x[5] + 60 * along(x))
    ctx.members = {"s": member("s", start, dial(start)[0]).model_copy(update={"total_time_min": 259.0})}
    agent = CompassImprover()
    for _ in range(150):
        agent.step(ctx)
    best = ctx.population()[0]
    assert best.objective_min == pytest.approx(22.9)


def plateau_and_needle(
    space: ParamSpace,
) -> tuple[Callable[[list[float]], tuple[float, bool]], Member, Member]:
    """Scenario 1's shape for the compass: a flat objective (every step ties; 97 min on depot 1,
    37 elsewhere), a depot-1 plan mid-section and depot 3's needle at the sections' start, w1 =
    50: (objective, d1, needle)."""
    lo, hi = space.road_bounds()

    def flat(x: list[float]) -> tuple[float, bool]:
        return (97.0 if x[6] == 1.0 else 37.0), True

    mid = (lo + hi) / 2
    d1 = member("d1", space.from_road(np.array([*mid[:4], 1.0])), 97.0)
    needle = member("needle", space.from_road(np.array([lo[0], lo[1], 50.0, 2.0, 3.0])), 37.0)
    return flat, d1, needle


def test_compass_gives_way_to_a_much_better_run_best_of_another_depot_it_has_not_polished(
    space: ParamSpace,
) -> None:
    """Scenario 1's needle: the scout finds a depot-3 plan 60 min better than the depot-1
    plateau the compass walks; the walk gives way to it, while a better depot-3 plan the compass
    has polished already, or one less than OVERTAKEN_MIN better, does not end it."""
    from agents.search.compass import OVERTAKEN_MIN, CompassImprover

    lo = space.road_bounds()[0]
    flat, d1, needle = plateau_and_needle(space)
    close = member(
        "close", space.from_road(np.array([lo[0], lo[1], 50.0, 2.0, 2.0])), 97.0 - OVERTAKEN_MIN / 2
    )
    for found, polished, gives_way in ((needle, False, True), (needle, True, False), (close, False, False)):
        ctx = FakeContext(space, flat)
        ctx.members = {"d1": d1}
        agent = CompassImprover()
        agent.step(ctx)
        assert agent.polish.start.key == "d1"
        ctx.members[found.key] = found
        if polished:
            agent.polished.add(found)
        asked = len(ctx.asked)
        agent.step(ctx)
        assert (agent.polish.start.key == found.key) is gives_way, (found.key, polished)
        assert all(x[6] == found.params[6] for x in ctx.asked[asked:]) is gives_way


@pytest.mark.parametrize("polished", [False, True])
def test_an_interrupted_polish_resumes_only_where_it_would_not_give_way(
    space: ParamSpace, polished: bool
) -> None:
    """A polish interrupted by its plateau's edges resumes after them, unless a run's best of
    another depot, much better and not polished, has come meanwhile: then that is polished
    first, as a polish under way would give way to it (resumed, the old polish spent a chunk of
    evaluations before the next step noticed)."""
    from agents.search.compass import CompassImprover

    flat, d1, needle = plateau_and_needle(space)
    ctx = FakeContext(space, flat)
    ctx.members = {"d1": d1}
    agent = CompassImprover()
    agent.step(ctx)
    interrupted = agent.resume = agent.polish
    agent.polish = None
    ctx.members["needle"] = needle
    if polished:
        agent.polished.add(needle)
    begun = agent.begin(ctx.population(), ctx)
    assert (begun is interrupted) is polished
    assert begun.start.key == ("d1" if polished else "needle")


def test_compass_polishes_another_depot_before_a_slightly_better_plan_of_the_last(space: ParamSpace) -> None:
    """After a polish of d2 ends, a new d2 best less than OVERTAKEN_MIN better (the NM walking
    d2's corner down) waits behind d3's best; one a minute better does not."""
    from agents.search.compass import CompassImprover

    lo, hi = space.road_bounds()

    def flat(x: list[float]) -> tuple[float, bool]:
        return (28.5 if x[6] == 2.0 else 50.0), True

    mid = (lo + hi) / 2
    s2 = member("s2", space.from_road(np.array([*mid[:4], 2.0])), 28.5)
    s3 = member("s3", space.from_road(np.array([*mid[:4], 3.0])), 50.0)
    for better, expected_depot in ((0.5, 3.0), (1.5, 2.0)):
        ctx = FakeContext(space, flat)
        ctx.members = {"s2": s2, "s3": s3}
        agent = CompassImprover()
        agent.step(ctx)
        assert agent.polish.start.key == "s2"
        for _ in range(500):  # until the polish of s2 has ended, its plateau walk too
            if agent.polish.done() and not agent.polish.may_walk():
                break
            agent.step(ctx)
        assert agent.polish.start.key == "s2" and agent.polish.done()
        d2 = member(
            "d2", space.from_road(np.array([*(lo[:4] + 0.3 * (hi[:4] - lo[:4])), 2.0])), 28.5 - better
        )
        ctx.members["d2"] = d2
        agent.step(ctx)
        assert agent.polish.start.params[6] == expected_depot, better


def _plateau_start(space: ParamSpace, dial, along) -> FakeContext:
    """A context over ``dial`` whose pool holds one d3 plan on the plateau: stop 1 at 30% of its
    section, stop 2 midway, w1 = 10, w2 = 2; the UGV's total time grows with the waits and stop 1."""
    lo, hi = space.road_bounds()
    start = space.from_road(np.array([lo[0] + 0.3 * (hi[0] - lo[0]), (lo[1] + hi[1]) / 2, 10.0, 2.0, 3.0]))
    ctx = FakeContext(space, dial, total=lambda x: 180.0 + x[4] + x[5] + 60 * along(x))
    ctx.members = {"s": member("s", start, dial(start)[0]).model_copy(update={"total_time_min": 250.0})}
    return ctx


def _edge_dial(space: ParamSpace):
    """Scenario 2's 24.7 plateau in stop 1 and w1 (b2 and w2 held): 24.7 + w2 for stop 1 in the
    first 80% of its section whatever w1; in the next 10%, 24.7 + w2 from w1 = 21 up, 22.9 + w2
    for w1 in 17-20, infeasible below; beyond, infeasible. ``along`` is stop 1's place (0-1)."""
    lo, hi = space.road_bounds()

    def along(x: list[float]) -> float:
        return (space.to_road(x)[0] - lo[0]) / (hi[0] - lo[0])

    def dial(x: list[float]) -> tuple[float, bool]:
        a, (w1, w2) = along(x), space.to_road(x)[2:4]
        if a < 0.8 or (a <= 0.9 and w1 >= 21):
            return 24.7 + w2, True
        return 22.9 + w2, bool(a <= 0.9 and w1 >= 17)

    return dial, along


def test_compass_probes_the_plateaus_edge_and_walks_the_wait_down_from_it(space: ParamSpace) -> None:
    """From stop 1 at 30% of its section and w1 = 10 no step improves and the plateau walk
    (the waits) stays at 24.7; the better plans lie only on the plateau's edge along stop 1,
    where the plan turns infeasible. The compass raises w1 to its longest (a tie), probes stop 1
    out to that edge, and walks w1 down from there to 22.9."""
    from agents.search.compass import CompassImprover

    dial, along = _edge_dial(space)
    ctx = _plateau_start(space, dial, along)
    agent = CompassImprover()
    for _ in range(200):
        agent.step(ctx)
    best = ctx.population()[0]
    assert best.objective_min == pytest.approx(24.9)  # 22.9 + w2
    assert 0.8 <= along(best.params) <= 0.9
    assert 17 <= best.params[4] <= 20


def test_an_edge_probe_brackets_the_edge_and_ignores_a_rise_or_the_sections_end(space: ParamSpace) -> None:
    """A probe doubles its step while the plan ties, then halves into the bracket: it ends
    within its least step of the edge; an edge found only by the objective rising, or a
    section's end reached, is not an edge of the feasible region."""
    from agents.search.compass import EdgeProbe

    lo, hi = space.road_bounds()
    length = hi[0] - lo[0]
    edge = lo[0] + 0.83 * length

    def run(objective) -> EdgeProbe:
        x = np.array([lo[0] + 0.1 * length, lo[1], 30.0, 2.0, 1.0])
        origin = member("o", space.from_road(x), 24.7)
        probe = EdgeProbe(origin, x, 24.7, 0, 1.0, 0.1 * length, 0.01 * length)
        for _ in range(40):
            y = probe.candidate(lo, hi)
            if y is None:
                break
            obj, feasible = objective(y[0])
            probe.record(y, None if obj is None else member("p", space.from_road(y), obj, feasible))
        assert probe.finished
        return probe

    asked: list[float] = []

    def wall_at_edge(s: float) -> tuple[float, bool]:
        asked.append(s)
        return 24.7, s <= edge

    wall = run(wall_at_edge)
    assert wall.at_edge and edge - 0.01 * length <= wall.x[0] <= edge
    assert len(asked) <= 8  # three doublings and four halvings, not a scan at the least step
    rise = run(lambda s: (24.7 + 5 * (s > edge), True))
    assert not rise.at_edge and edge - 0.01 * length <= rise.x[0] <= edge
    # the objective rises before the plans turn infeasible: the edge is a rise, not a wall
    rise_then_wall = run(lambda s: (24.7 + 5 * (s > edge), s <= edge + 0.05 * length))
    assert not rise_then_wall.at_edge and edge - 0.01 * length <= rise_then_wall.x[0] <= edge
    flat = run(lambda s: (24.7, True))
    assert not flat.at_edge and flat.x[0] == pytest.approx(hi[0])
    refused = run(lambda s: (24.7, True) if s <= edge else (None, None))
    assert refused.at_edge and edge - 0.01 * length <= refused.x[0] <= edge


def _edge_polish_dial(space: ParamSpace):
    """Like ``_edge_dial``, but the plateau's edge only ties it: at stop 1 in 80-90% of its
    section, w1 from 17 up is 24.7 + w2; below 85% with w1 in 17-20 it is 22.9 + w2. The probes
    end on the edge (stop 1 near 90%, then w1 = 17) and only a polish from there, a step of
    stop 1 back, finds the better plans."""
    lo, hi = space.road_bounds()

    def along(x: list[float]) -> float:
        return (space.to_road(x)[0] - lo[0]) / (hi[0] - lo[0])

    def dial(x: list[float]) -> tuple[float, bool]:
        a, (w1, w2) = along(x), space.to_road(x)[2:4]
        if a < 0.8:
            return 24.7 + w2, True
        if a <= 0.9 and w1 >= 17:
            return (22.9 if a < 0.85 and w1 <= 20 else 24.7) + w2, True
        return 24.7 + w2, False

    return dial, along


def test_the_compass_polishes_from_the_edges_its_probes_find(space: ParamSpace) -> None:
    """After the probes, the next polish starts at an edge they found (the plan beyond it
    infeasible), and that polish, not the probes, reaches the better plans."""
    from agents.search.compass import CompassImprover

    dial, along = _edge_polish_dial(space)
    ctx = _plateau_start(space, dial, along)
    agent = CompassImprover()
    edge_starts = []
    for _ in range(250):
        agent.step(ctx)
        if agent.polish is not None and agent.polish.from_edge and agent.polish.start.key not in edge_starts:
            edge_starts.append(agent.polish.start.key)
    assert edge_starts, "no polish started at an edge"
    first = ctx.members[edge_starts[0]]
    assert 0.85 <= along(first.params) <= 0.9 and first.params[4] == 17  # the stop's edge, w1 down
    assert not dial([*first.params[:4], first.params[4] - 1, *first.params[5:]])[1]  # beyond: infeasible
    best = ctx.population()[0]
    assert best.objective_min == pytest.approx(24.9)
    assert along(best.params) < 0.85


def test_a_polish_off_the_best_plateau_probes_nothing(space: ParamSpace) -> None:
    """A polish that stalls a minute above the run's best (another depot's) raises no wait and
    probes no edge: the probes are for the plateau the run sits on."""
    from agents.search.compass import CompassImprover

    lo, hi = space.road_bounds()
    dial, along = _edge_dial(space)
    ctx = _plateau_start(space, dial, along)
    agent = CompassImprover()
    agent.step(ctx)  # its polish begins at s
    other = space.from_road(np.array([lo[0], lo[1], 30.0, 30.0, 1.0]))
    ctx.members["o"] = member("o", other, 20.0)  # d1 at 20.0: the run's best, out of the dial's reach
    agent.polished.add(ctx.members["o"])  # polished already: the compass stays on the d3 plateau
    for _ in range(60):
        agent.step(ctx)
        assert not agent.probes
    assert all(space.to_road(x)[2] != hi[2] for x in ctx.asked)  # no wait raised to its longest


def test_a_stops_edge_is_kept_when_its_waits_probes_find_none_and_the_polish_resumes(
    space: ParamSpace,
) -> None:
    """Stop 1 is feasible to 80% of its section whatever w1 (flat): the probe down w1 from the
    stop's edge runs to w1's least with no edge, and the stop's edge itself becomes a polish's
    start, its waits walked first; after the edges' polishes, the polish that probed resumes."""
    from agents.search.compass import CompassImprover, Polish

    lo, hi = space.road_bounds()
    length = hi[0] - lo[0]

    def dial(x: list[float]) -> tuple[float, bool]:
        r = space.to_road(x)
        return 24.7 + r[3], bool(r[0] <= lo[0] + 0.8 * length)

    ctx = FakeContext(space, dial)
    start = space.from_road(np.array([lo[0] + 0.3 * length, lo[1], 10.0, 2.0, 3.0]))
    ctx.members = {"s": member("s", start, dial(start)[0])}
    agent = CompassImprover()
    first = np.array([0.1 * length, 0.1 * (hi[1] - lo[1]), 4.0, 4.0])
    agent.polish = Polish(ctx.members["s"], space.to_road(start), first, np.array([0.005, 0.005, 1.0, 1.0]))
    assert agent.probe_edges(ctx.population(), ctx)
    while agent.probes:
        agent.step_probes(ctx)
    stop_edges = [(m, walk) for m, walk in agent.edges if space.to_road(m.params)[0] > lo[0] + 0.7 * length]
    assert stop_edges and all(walk for _, walk in stop_edges)
    assert all(space.to_road(m.params)[2] == hi[2] for m, _ in stop_edges)  # w1 raised, never lowered
    interrupted = agent.resume = agent.polish
    served = [agent.begin(ctx.population(), ctx) for _ in range(len(agent.edges) + 1)]
    assert served[-1] is interrupted and all(p is not interrupted for p in served[:-1])


def swept_once(
    space: ParamSpace,
    objective: Callable[[list[float]], tuple[float, bool]],
    w1: float,
    w2: float,
    depot: float,
) -> tuple[StopSweepImprover, FakeContext, list[float]]:
    """A stalled run's one member, stop 1 mid-section and stop 2 at 90% of its own (scenario 2's
    plateau is near stop 2's section end), after one step of a sweep: (agent, ctx, member)."""
    lo, hi = space.road_bounds()
    start = space.from_road(np.array([(lo[0] + hi[0]) / 2, lo[1] + 0.9 * (hi[1] - lo[1]), w1, w2, depot]))
    ctx = FakeContext(space, objective)
    ctx.members = {"s": member("s", start, objective(start)[0]), **_stalled(space, ctx.capacity)}
    agent = sweeper()
    agent.step(ctx)
    return agent, ctx, start


def test_the_stop_sweep_reaches_a_basin_behind_infeasible_plans_at_its_least_feasible_wait(
    space: ParamSpace,
) -> None:
    """Scenario 2's shape with the flown last sortie: near stop 2's section start, 0.4 min at
    w2 = 8 and a minute worse per minute longer, shorter waits infeasible; farther out, 22 min
    at w2 = 2. A plan at 22 has no step into the basin (w2 = 2 is infeasible there); the sweep
    puts stop 2 along the section, finds the least feasible w2 at each point, and stops once
    every member has been swept."""
    lo, hi = space.road_bounds()

    def two_basins(x: list[float]) -> tuple[float, bool]:
        r = space.to_road(x)
        if (r[1] - lo[1]) / (hi[1] - lo[1]) < 0.4:
            return 0.4 + (r[3] - 8), bool(r[3] >= 8)
        return 22.0 + (r[3] - 2), bool(r[3] >= 2)

    agent, ctx, _ = swept_once(space, two_basins, w1=10.0, w2=2.0, depot=2.0)
    best = ctx.population()[0]
    assert best.objective_min == pytest.approx(0.4) and space.to_road(best.params)[3] == 8
    assert all(x[6] == 2.0 and in_bounds(space, x) for x in ctx.asked)
    assert all(float(w).is_integer() for x in ctx.asked for w in x[4:6])
    # Bisection: a handful of evaluations per position, not one per minute of wait.
    assert len(ctx.asked) <= 2 * POSITIONS * 8
    assert runs_out_of_work(agent, ctx, steps=200, idle=2), "the sweep never ran out of members to sweep"


def test_the_stop_sweep_sweeps_the_other_stop_from_what_a_pass_found(space: ParamSpace) -> None:
    """Scenario 2's path off its plateau: the best plans need both stops moved, each a jump no
    local step makes (there the plateau, 24.7, then stop 1 at 8.4 km, 23.3, then stop 2 at 8.8
    km, 0.1). Here 30 anywhere, 20 with stop 2 in the last 40% of its section, 1 with stop 1
    also in the first 40% of its own. The stop-1 pass goes from the plan the stop-2 pass found,
    not from the member, and the passes end once one finds nothing better (without the chain,
    lockstep dev seeds 100, 102 and 103 of scenario 2 reached the best found 60-70 evaluations
    later, the next sweep waiting for the run to stall again)."""
    lo, hi = space.road_bounds()

    def along(x: list[float], stop: int) -> float:
        return (space.to_road(x)[stop] - lo[stop]) / (hi[stop] - lo[stop])

    def two_jumps(x: list[float]) -> tuple[float, bool]:
        if along(x, 1) < 0.6:
            return 30.0, True
        return (1.0 if along(x, 0) < 0.4 else 20.0), True

    start = space.from_road(
        np.array([lo[0] + 0.7 * (hi[0] - lo[0]), lo[1] + 0.1 * (hi[1] - lo[1]), 3.0, 3.0, 2.0])
    )
    ctx = FakeContext(space, two_jumps)
    ctx.members = {"s": member("s", start, 30.0), **_stalled(space, ctx.capacity)}
    agent = sweeper()
    agent.step(ctx)
    assert ctx.population()[0].objective_min == 1.0
    assert agent.grids == {1: 2, 0: 1}  # stop 2, stop 1 from there, stop 2 again: nothing better


def test_the_stop_sweep_moves_stop_2_from_its_members_twin_with_the_least_w1(space: ParamSpace) -> None:
    """Scenario 2's waits at fixed stops (``landscape_scenario2_plateau_waits.md``): feasible once
    w1 + w2 reaches a threshold; along it a short w1 is the better regime, a long one is flat in
    w1. Here: on the plateau (stop 2 in the last 60% of its section) the threshold is 20, 23.7 +
    the excess with w1 <= 18, 24.8 + (w2 - 2) with w1 >= 22; in the basin (the first 40%) it is
    18, 0.1 + the excess with w1 <= 14, else 31.9 + the excess over 24. From the plateau's plan
    at w1 = 39, w2 = 2, a stop-2 pass that dials w2 at w1 = 39 finds only the worse regime in
    the basin (48.9), and a stop-1 pass brings w1 down to 18 only (23.7, still above the basin's
    14; on the code before, the sweep's best); from the member's twin (w1 at its least, w2 at
    its least feasible there: 2 and 18) the first stop-2 pass lands in the basin."""
    lo, hi = space.road_bounds()

    def waits(x: list[float]) -> tuple[float, bool]:
        r = space.to_road(x)
        w1, w2 = float(r[2]), float(r[3])
        if (r[1] - lo[1]) / (hi[1] - lo[1]) < 0.4:
            if w1 <= 14:
                return 0.1 + (w1 + w2 - 18), w1 + w2 >= 18
            return 31.9 + (w1 + w2 - 24), w1 + w2 >= 24
        if w1 >= 22:
            return 24.8 + (w2 - 2), True
        return 23.7 + (w1 + w2 - 20), w1 + w2 >= 20

    _, ctx, start = swept_once(space, waits, w1=39.0, w2=2.0, depot=3.0)
    best = ctx.population()[0]
    assert best.objective_min == pytest.approx(0.1)
    assert space.to_road(best.params)[2:4].tolist() == [2.0, 16.0]
    first = next(i for i, x in enumerate(ctx.asked) if waits(x)[1] and waits(x)[0] < 1)
    moved_stop_1 = [i for i, x in enumerate(ctx.asked) if space.to_road(x)[0] != space.to_road(start)[0]]
    assert not moved_stop_1 or first < moved_stop_1[0]  # the first pass, stop 2's, found it


def least_waits(space: ParamSpace, w1: int, w2: int) -> Callable[[list[float]], tuple[float, bool]]:
    """An objective of the waits alone: w1 + w2, feasible from the least waits ``w1``, ``w2``."""

    def waits(x: list[float]) -> tuple[float, bool]:
        a, b = space.to_road(x)[2:4]
        return float(a + b), bool(b >= w2 and a >= w1)

    return waits


def test_the_stop_sweep_dials_each_depots_first_feasible_plan_before_the_run_stalls(
    space: ParamSpace,
) -> None:
    """The gap rises a minute per minute of wait wherever a plan is feasible: a depot's first
    feasible plan, long waits and all, has w2 then w1 brought down to their least feasible
    minute (here 8 and 5) while the run is far from stalled; once a depot, and the plans it
    found are swept later like any other."""
    lo, hi = space.road_bounds()
    waits = least_waits(space, w1=5, w2=8)
    mid = (lo + hi) / 2
    first = space.from_road(np.array([mid[0], mid[1], 30.0, 30.0, 2.0]))
    ctx = FakeContext(space, waits)
    ctx.members = {"f": member("f", first, 60.0, eval_index=20)}  # past the warm-up, not stalled
    agent = StopSweepImprover()
    agent.step(ctx)
    best = ctx.population()[0]
    assert best.objective_min == 13.0 and list(space.to_road(best.params)[2:4]) == [5.0, 8.0]
    assert len(ctx.asked) <= 18  # bisections and a wrong guess each (this gap is not all wait)
    assert not agent.swept
    asked = len(ctx.asked)
    agent.step(ctx)
    assert len(ctx.asked) == asked  # depot 2 is dialled; the run has not stalled
    other = space.from_road(np.array([mid[0], mid[1], 20.0, 20.0, 3.0]))
    ctx.members["o"] = member("o", other, 40.0, eval_index=21)
    agent.step(ctx)
    assert min(m.objective_min for m in ctx.population() if m.feasible and m.params[6] == 3.0) == 13.0


def test_a_dial_or_scout_cut_short_by_a_silent_store_is_done_again(space: ParamSpace) -> None:
    """A store silent for too long raises TimeoutError in the middle of a step, and the agent's
    loop retries the step: a dial (or scout) so cut short is asked again, not taken for done
    (the depot was marked before the work, and never dialled or scouted again)."""
    lo, hi = space.road_bounds()
    mid = (lo + hi) / 2
    first = space.from_road(np.array([mid[0], mid[1], 30.0, 30.0, 2.0]))

    class Silent(FakeContext):
        silent = 1  # raise at the first batch asked once this many plans were (0: never)

        def evaluate(self, candidates: list[list[float]]) -> list[Member | None]:
            if self.silent and len(self.asked) >= self.silent:
                self.silent = 0
                raise TimeoutError("ateams/r/results: no answer")
            return super().evaluate(candidates)

    ctx = Silent(space, least_waits(space, w1=5, w2=8))
    ctx.members = {"f": member("f", first, 60.0, eval_index=20)}
    agent = StopSweepImprover()
    with pytest.raises(TimeoutError):
        agent.step(ctx)
    assert 2.0 not in agent.dialled
    agent.step(ctx)
    best = ctx.population()[0]
    assert list(space.to_road(best.params)[2:4]) == [5.0, 8.0]  # the dial done, from the start
    # A scout: depot 3 has no feasible plan; the run has stalled.
    ctx = Silent(space, lambda x: (50.0, False))  # no row of the grid feasible: a whole scout
    ctx.members = {"f": member("f", first, 60.0), **_stalled(space, ctx.capacity)}
    agent = StopSweepImprover()
    agent.dialled |= {1.0, 2.0, 3.0}
    ctx.silent = 1
    with pytest.raises(TimeoutError):
        agent.step(ctx)
    assert not agent.scouted
    agent.step(ctx)
    assert agent.scouted == {1.0} and any(x[6] == 1.0 for x in ctx.asked)


def recorded_rounds(ctx: FakeContext) -> list[tuple[int, int]]:
    """The batches ``ctx`` is asked to evaluate from now on, as (size, priority), in order."""
    rounds: list[tuple[int, int]] = []
    evaluate = ctx.evaluate

    def batched(candidates: list[list[float]]) -> list[Member | None]:
        rounds.append((len(candidates), ctx.priority))
        return evaluate(candidates)

    ctx.evaluate = batched  # type: ignore[method-assign]
    return rounds


def test_the_dial_asks_two_waits_a_round_at_priority_1_and_finds_the_least_feasible(
    space: ParamSpace,
) -> None:
    """A depot's first plan is dialled in rounds of two waits side by side, leased first: the
    interval cut in three each round, so the least feasible minutes (29 and 5 here, from 31 and
    30) come in fewer rounds than one wait at a time, and as the same plans a bisection finds."""
    lo, hi = space.road_bounds()
    waits = least_waits(space, w1=5, w2=29)
    mid = (lo + hi) / 2
    first = space.from_road(np.array([mid[0], mid[1], 30.0, 31.0, 3.0]))
    ctx = FakeContext(space, waits)
    ctx.members = {"f": member("f", first, 61.0, eval_index=20)}
    rounds = recorded_rounds(ctx)
    StopSweepImprover().step(ctx)
    best = ctx.population()[0]
    assert best.objective_min == 34.0 and list(space.to_road(best.params)[2:4]) == [5.0, 29.0]
    assert rounds and all(p == 1 for _, p in rounds) and max(n for n, _ in rounds) == 2
    # One wait at a time, the same dial takes a round per evaluation.
    one = FakeContext(space, waits, members={"f": member("f", first, 61.0, eval_index=20)})
    agent = StopSweepImprover()
    for gene in (3, 2):
        r = space.to_road(one.population()[0].params)
        agent.least_wait(r, gene, one, sweeping=False, together=1)
    assert min(m.objective_min for m in one.population() if m.feasible) == 34.0
    assert len(rounds) < len(one.asked)


def test_a_dial_guesses_the_wait_where_the_gap_closes_a_minute_a_minute(space: ParamSpace) -> None:
    """Where a plan's gap is all wait (it falls a minute a minute down to the least feasible
    wait), the dial asks the wait where the gap would close and the minute under it: w2 from 41
    (gap 33.4) settled in one round after the plan's own, against the rounds of a bisection over
    2-50. Where the guess is wrong (w1 here: the gap is not its wait), the dial still ends at the
    least feasible wait; where the plan is feasible down to the least wait, the guess is that
    wait; one wait a round (a sweep's position) asks the minute under the guess with it."""
    lo, hi = space.road_bounds()
    mid = (lo + hi) / 2

    def gap(x: list[float]) -> tuple[float, bool]:
        w1, w2 = space.to_road(x)[2:4]
        return float(w2 - 8 + 0.4), bool(w2 >= 8 and w1 >= 5)

    first = space.from_road(np.array([mid[0], mid[1], 30.0, 41.0, 3.0]))
    ctx = FakeContext(space, gap, members={"f": member("f", first, 33.4, eval_index=20)})
    rounds = recorded_rounds(ctx)
    StopSweepImprover().step(ctx)
    best = ctx.population()[0]
    assert best.objective_min == pytest.approx(0.4)
    assert space.to_road(best.params)[3] == 8.0
    assert rounds[:2] == [(1, 1), (2, 1)]  # the plan's own wait (known), then 8 and 7: w2 settled
    w1 = [space.to_road(x)[2] for x in ctx.asked[3:]]
    assert w1[:3] == [30.0, 28.0, 29.0]  # w1's gap (0.4) is not its wait: the guess misses
    assert min(space.to_road(m.params)[2] for m in ctx.population() if m.feasible) == 5.0

    # A bisection from the same plan (the gap taken as no guide) takes more rounds for w2
    # alone, to the same wait.
    plain = FakeContext(space, gap, members={"f": member("f", first, 33.4, eval_index=20)})
    plain_rounds = recorded_rounds(plain)
    r = space.to_road(first)
    found = StopSweepImprover().least_wait(r, 3, plain, together=DIAL_TOGETHER, guess=False)
    assert found is not None and space.to_road(found.params)[3] == 8.0
    assert len(plain_rounds) > 2

    # A sweep's position feasible down to the least wait, its gap longer than the wait: the
    # guess is the least wait, two evaluations in all (a bisection took five).
    flat = FakeContext(space, lambda x: (40.0 + space.to_road(x)[3], True))
    r = space.to_road(first)
    r[3] = 19.0
    found = StopSweepImprover().least_wait(r, 3, flat)
    assert [space.to_road(x)[3] for x in flat.asked] == [19.0, 2.0]
    assert found is not None and found.objective_min == 42.0

    # One wait a round, the gap all wait: the guess and the minute under it, one round.
    one = FakeContext(space, gap)
    rounds = recorded_rounds(one)
    found = StopSweepImprover().least_wait(space.to_road(first), 3, one)
    assert found is not None and space.to_road(found.params)[3] == 8.0
    assert rounds == [(1, 0), (2, 0)]


@pytest.mark.parametrize(
    ("below", "above", "gap", "together", "asked"),
    [
        (1, 41, 33.4, 2, [7, 8]),  # the gap closes at 8
        (1, 41, 33.4, 1, [7, 8]),  # one wait a round asks the minute under too
        (1, 19, 59.0, 1, [2]),  # the gap is longer than the wait: the least wait alone
        (1, 30, 0.4, 2, [28, 29]),  # under a minute: a minute under it
        (5, 7, 9.0, 2, [6]),  # one wait left between them
        (1, 41, 33.4, 3, [6, 7, 8]),  # ``together`` waits when more than two
    ],
)
def test_closing_guesses_within_the_interval(
    below: int, above: int, gap: float, together: int, asked: list[int]
) -> None:
    assert closing(below, above, gap, together) == asked


def depot_distance_km(sp: ParamSpace, stop: int, s: float, depot: int) -> float:
    """How far ``depot`` is, as the crow flies, from the point ``s`` km along stop ``stop``'s road."""
    net = sp.network
    here = np.array(net.xy(RoadPos(sp.stops[stop].branch, s)))
    return float(np.hypot(*(here - np.array(net.xy(net.depot_pos(depot))))))


def test_a_range_edge_is_where_a_depot_leaves_the_uavs_range_less_the_margin() -> None:
    """On scenario 2 depot 1 goes out of the UAV's range along both stops' sections (at 8.63 and
    10.87 km); each edge sits the margin inside, where depot 1 is 99 % of the range away, on the
    side nearer it. Scenarios 1 and 3 have none (each depot in range all along a section, or
    nowhere), nor has a space without its scenario; at a margin that puts two depots' circles
    across one section, both crossings come, sorted."""
    sc = load_scenario("scenario2")
    sp = ParamSpace.of(sc)
    net, reach = sp.network, sc.uav.range_km
    for stop, at in ((0, 8.633), (1, 10.867)):

        def away(s: float, stop: int = stop) -> float:
            return depot_distance_km(sp, stop, s, 1)

        ((edge,), (rim,)) = sp.range_edges(stop), sp.range_edges(stop, margin=0.0)
        lo, hi = net.section(sp.stops[stop])
        assert lo < edge < rim < hi and rim == pytest.approx(at, abs=0.002)
        assert away(rim) == pytest.approx(reach, abs=0.005)
        assert away(edge) == pytest.approx(0.99 * reach, abs=0.005)
        assert away(edge - 0.05) < 0.99 * reach < away(edge + 0.05)
    assert sp.stop_edges == (sp.range_edges(0), sp.range_edges(1))
    for name in ("scenario1", "scenario3"):
        assert ParamSpace.of(load_scenario(name)).stop_edges == ((), ())
    assert replace(sp, scenario=None).stop_edges == ((), ())
    # Every depot's crossings, sorted: at 40 % of the range, scenario 1's stop-1 section passes
    # depot 2 (at 3.23 km) before depot 1 (at 6.97).
    sp1 = ParamSpace.of(load_scenario("scenario1"))
    ends = sp1.range_edges(0, margin=0.6)
    assert ends == pytest.approx((3.230, 6.971), abs=0.002)
    for at, depot in zip(ends, (2, 1), strict=True):
        assert depot_distance_km(sp1, 0, at, depot) == pytest.approx(
            0.4 * sp1.scenario.uav.range_km, abs=0.005
        )


def test_the_sweep_probes_a_dialled_depots_range_edges_once_at_priority_1() -> None:
    """Once a depot's first plan is dialled, its stops go to their range edges, one and both
    (w1 at its least, w2 dialled there), at priority 1 and once a depot: here the plans are 30
    min better for each stop at its edge, so the best comes with both there, and a better plan
    of the depot found later is not probed again. A stop within NEAR_EDGE of its section from
    its edge stays; a plan whose stops are at their edges has nothing to probe; a scenario
    without edges skips the probe (the dial test's second step asks nothing)."""
    sp = ParamSpace.of(load_scenario("scenario2"))
    edges = [e for (e,) in sp.stop_edges]
    lo, hi = sp.road_bounds()

    def at_edges(x: list[float]) -> tuple[float, bool]:
        r = sp.to_road(x)
        off = sum(abs(r[i] - edges[i]) > 0.01 for i in (0, 1))
        return float(r[2] + r[3] + 30 * off), bool(r[3] >= 8)

    base = np.array([lo[0] + 0.1 * (hi[0] - lo[0]), lo[1] + 0.2 * (hi[1] - lo[1]), 20.0, 20.0, 3.0])
    ctx = FakeContext(sp, at_edges)
    ctx.members = {"f": member("f", sp.from_road(base), 100.0, eval_index=20)}
    agent = StopSweepImprover()
    agent.step(ctx)  # the dial: w2 to 8, w1 to 2
    assert min(m.objective_min for m in ctx.population() if m.feasible) == 70.0
    asked, rounds = len(ctx.asked), recorded_rounds(ctx)
    ctx.priority = 0  # the probe sets its own
    agent.step(ctx)
    best = ctx.population()[0]
    r = sp.to_road(best.params)
    assert best.objective_min == 10.0 and list(r[2:4]) == [2.0, 8.0]
    assert r[:2] == pytest.approx(edges, abs=1e-6)
    probed = {tuple(np.round(sp.to_road(x)[:2], 6)) for x in ctx.asked[asked:]}
    s1, s2 = np.round(base[:2], 6)
    e1, e2 = np.round(edges, 6)
    assert probed == {(e1, s2), (s1, e2), (e1, e2)}
    assert rounds and all(p == 1 for _, p in rounds) and agent.edged == {3.0}
    # A better plan of depot 3 off its edges, found later (the pool's score, not the fake's):
    # not probed (once a depot), and the run has not stalled.
    later = sp.from_road(np.array([base[0], base[1], 2.0, 8.0, 3.0]))
    ctx.members["later"] = member("later", later, 5.0, eval_index=101)
    asked = len(ctx.asked)
    agent.step(ctx)
    assert len(ctx.asked) == asked
    # A dialled plan with a long w1 and stop 1 at 3 % of its section from its edge (within
    # NEAR_EDGE): stop 2 alone moves, every probe's w1 at its least.
    near = edges[0] - 0.03 * (hi[0] - lo[0])
    x = sp.from_road(np.array([near, base[1], 20.0, 20.0, 3.0]))
    ctx = FakeContext(sp, at_edges, members={"n": member("n", x, at_edges(x)[0])})
    agent = StopSweepImprover()
    agent.dialled.add(3.0)
    agent.step(ctx)
    roads = np.array([sp.to_road(a) for a in ctx.asked])
    assert len(roads) and roads[:, 0] == pytest.approx(near, abs=1e-6)
    assert roads[:, 1] == pytest.approx(edges[1], abs=1e-6) and set(roads[:, 2]) == {lo[2]}
    # A dialled plan with both stops at their edges: nothing to probe.
    ctx = FakeContext(sp, at_edges, members={"b": member("b", best.params, 10.0)})
    agent = StopSweepImprover()
    agent.dialled.add(3.0)
    agent.step(ctx)
    assert ctx.asked == [] and agent.edged == {3.0}


def test_a_dial_gives_way_to_a_much_better_plan_of_a_depot_not_dialled_yet(space: ParamSpace) -> None:
    """Scenario 3's warm-up (comparison seed 3: depot 2's dial from 12.47, depot 3's 1.03
    arriving during its first round), here 60 and 40: the dial stops after that round, depot 3's
    plan is dialled next, and depot 2's after it, from its best then."""
    lo, hi = space.road_bounds()
    mid = (lo + hi) / 2
    waits = least_waits(space, w1=5, w2=8)
    d2 = space.from_road(np.array([mid[0], mid[1], 30.0, 30.0, 2.0]))
    d3 = space.from_road(np.array([mid[0], mid[1], 20.0, 20.0, 3.0]))
    ctx = FakeContext(space, waits)
    ctx.members = {"d2": member("d2", d2, 60.0, eval_index=20)}
    calls: list[float] = []  # the depots of the plans asked, in order
    evaluate = ctx.evaluate

    def arrives_in_the_first_round(candidates: list[list[float]]) -> list[Member | None]:
        out = evaluate(candidates)
        calls.extend(c[6] for c in candidates)
        if "d3" not in ctx.members:
            ctx.members["d3"] = member("d3", d3, 40.0, eval_index=21)
        return out

    ctx.evaluate = arrives_in_the_first_round
    agent = StopSweepImprover()
    agent.step(ctx)
    first_round = len(calls)
    assert calls == [2.0]  # depot 2's first round (its plan's own wait), then it gave way
    assert agent.dialled == set()
    agent.step(ctx)
    assert set(calls[first_round:]) == {3.0}
    assert agent.dialled == {3.0}
    best3 = min(m.objective_min for m in ctx.population() if m.feasible and m.params[6] == 3.0)
    assert best3 == 13.0
    agent.step(ctx)  # depot 2 again, from its best: not ahead of depot 3's by a minute
    assert agent.dialled == {2.0, 3.0}
    assert min(m.objective_min for m in ctx.population() if m.feasible and m.params[6] == 2.0) == 13.0


def _stalled(space: ParamSpace, capacity: int) -> dict[str, Member]:
    """An infeasible member evaluated a round after the others: the run has stalled."""
    x = space.from_road(np.array([*space.road_bounds()[0][:4], 3.0]))
    return {"late": member("late", x, 500.0, feasible=False, dropped=3, eval_index=100 + capacity)}


def test_a_stop_sweep_over_sections_of_zero_length_asks_no_plan_twice() -> None:
    """Sections of zero length are legal: a stop there cannot move, and its pass has nothing to
    ask (each of its POSITIONS points was the base's own stop, its wait searched six times)."""
    from scenarios.model import StopRange

    sc = load_scenario("scenario3")
    held = {f"stop{i}": StopRange(branch=r.branch, orders=(1, 1)) for i, r in ((1, sc.stop1), (2, sc.stop2))}
    space = replace(ParamSpace.of(sc.model_copy(update=held)), scenario=None)
    lo = space.road_bounds()[0]
    start = space.from_road(np.array([lo[0], lo[1], 20.0, 20.0, 1.0]))
    ctx = FakeContext(space, lambda x: (x[4] + x[5], x[4] + x[5] >= 30))
    ctx.members = {"s": member("s", start, 40.0), **_stalled(space, ctx.capacity)}
    agent = sweeper()
    agent.step(ctx)
    asked = [tuple(x) for x in ctx.asked]
    assert asked and len(asked) == len(set(asked)), asked
    assert agent.grids == {0: 0, 1: 0}  # no pass over either stop


def test_the_stop_sweep_waits_until_the_run_stalls(space: ParamSpace) -> None:
    """Not before the first plans, nor while the run still comes a minute nearer its best
    within a round; once it has not for a round, it sweeps."""
    lo, _ = space.road_bounds()
    start = space.from_road(np.array([lo[0], lo[1], 10.0, 10.0, 1.0]))
    ctx = FakeContext(space, lambda x: (1.0, True))
    agent = sweeper()
    ctx.members = {"s": member("s", start, 1.0, eval_index=3)}
    agent.step(ctx)
    assert ctx.asked == []  # before the warm-up
    ctx.members = {
        "s": member("s", start, 1.0, eval_index=100),
        "t": member("t", start, 3.0, eval_index=50),  # two minutes worse: not within a minute
        "late": member("late", start, 9.0, eval_index=100 + ctx.capacity - 1),
    }
    agent.step(ctx)
    assert ctx.asked == []  # came within a minute of its best less than a round ago
    ctx.members["late"] = member("late", start, 9.0, eval_index=100 + ctx.capacity)
    agent.step(ctx)
    assert ctx.asked


def test_the_stop_sweep_dials_up_to_the_longest_wait_within_the_ugvs_energy(
    screened_space: ParamSpace,
) -> None:
    """On scenario 1 a long wait can be over the UGV's energy: where the member's wait is
    infeasible, the sweep's upper probe is the longest wait within it, not the bound."""
    space = screened_space
    lo, hi = space.road_bounds()
    start = space.from_road(np.array([lo[0], lo[1], 50.0, 2.0, 1.0]))  # d1, w1 = 50

    def within(s2: float, w2: float) -> bool:
        return space.over_energy_mj(space.from_road(np.array([lo[0], s2, 50.0, w2, 1.0]))) == 0.0

    cell = (hi[1] - lo[1]) / POSITIONS
    grid = StopSweepImprover.positions(lo[1], hi[1], 0)
    positions = [float(s2) for s2 in grid if abs(s2 - lo[1]) >= cell / 2]  # not its own cell
    assert any(within(s2, 10) and not within(s2, 50) for s2 in positions)  # what this test is about

    def from_ten(x: list[float]) -> tuple[float, bool]:
        return float(x[5]), bool(x[5] >= 10)

    ctx = FakeContext(space, from_ten)
    ctx.members = {"s": member("s", start, 2.0), **_stalled(space, ctx.capacity)}
    sweeper().step(ctx)
    assert all(space.over_energy_mj(x) == 0.0 for x in ctx.asked)
    # Every stop-2 position where w2 = 10 is within the energy gets its least feasible wait (the
    # passes' plans, at the member's w1: its twin, at w1 = 2, scores 10 against 2 and is left).
    expected = {round(s2, 6) for s2 in positions if within(s2, 10)}
    found = {round(float(space.to_road(x)[1]), 6) for x in ctx.asked if x[5] == 10 and x[4] == 50}
    assert expected and found == expected


def test_a_stalled_sweep_scouts_a_depot_without_a_feasible_plan_at_its_longest_waits(
    screened_space: ParamSpace,
) -> None:
    """Scenario 1's needle: depot 3 feasible only with w1 at its bound, stop 1 in a 0.8 km
    stretch and stop 2 at its section's start, every plan around it a target short. A stalled
    sweep grids both stops of each depot with no feasible plan, every point at the longest
    waits within the UGV's energy (w2 given up first), a row of stop 2's points a batch at
    priority 1, until a row has a feasible plan; a depot once. The dial then brings w2 down."""
    space = screened_space
    lo, hi = space.road_bounds()

    def needle(x: list[float]) -> tuple[float, bool]:
        s1, s2, w1, w2, d = space.to_road(x)
        if d == 1.0:
            return 90.0 + w2, True
        return 35.0 + w2, bool(d == 3.0 and w1 == 50 and 2.55 <= s1 <= 3.35 and s2 <= lo[1] + 0.05)

    d1 = space.from_road(np.array([lo[0], lo[1], 10.0, 10.0, 1.0]))
    ctx = FakeContext(space, needle)
    ctx.members = {"d1": member("d1", d1, 100.0), **_stalled(space, ctx.capacity)}
    rounds = recorded_rounds(ctx)
    agent = sweeper()
    agent.dialled -= {3.0}
    agent.scouted -= {2.0, 3.0}
    agent.step(ctx)  # depot 2 first: nowhere feasible, so the whole grid
    road = [space.to_road(x) for x in ctx.asked]
    assert agent.scouted == {1.0, 2.0} and all(r[4] == 2.0 for r in road)
    assert all(p == 1 for _, p in rounds) and all(space.over_energy_mj(x) == 0.0 for x in ctx.asked)
    grids = [StopSweepImprover.scout_positions(lo[i], hi[i]) for i in range(2)]
    for g, a, b in zip(grids, lo[:2], hi[:2], strict=True):  # the section's ends, 0.6 km apart at most
        assert g[0] == a and g[-1] == b and np.diff(g).max() <= 0.6
    grid = {(round(float(a), 6), round(float(b), 6)) for a in grids[0] for b in grids[1]}
    asked = [(round(float(r[0]), 6), round(float(r[1]), 6)) for r in road]
    assert set(asked) <= grid and len(asked) == len(set(asked)) and len(asked) > len(grid) / 3
    assert len(rounds) == len({a for a, _ in asked})  # a row of stop 2's points a batch

    def over(r: np.ndarray, gene: int) -> bool:  # with a minute more of this wait
        return space.over_energy_mj(space.from_road(r + np.eye(5)[gene])) > 0.0

    for r in road:  # the longest waits within the energy, w2 given up first
        assert r[3] == 50.0 or over(r, 3)
        assert r[2] == 50.0 or (r[3] == 2.0 and over(r, 2))
    assert any(r[3] == 50.0 for r in road) and any(r[2] == 50.0 and r[3] < 50.0 for r in road)

    ctx.asked.clear()
    rounds.clear()
    agent.step(ctx)
    road = [space.to_road(x) for x in ctx.asked]
    assert agent.scouted == {1.0, 2.0, 3.0} and all(r[4] == 3.0 for r in road)
    row = {round(float(r[0]), 6) for r in road}
    assert 2.55 <= max(row) <= 3.35 and len(rounds) == len(row)  # ends at the row it found the needle
    found = [m for m in ctx.population() if m.feasible and m.params[6] == 3.0]
    assert found and all(list(space.to_road(m.params)[2:4]) == [50.0, 50.0] for m in found)

    ctx.asked.clear()
    agent.step(ctx)  # depot 3's feasible plan is dialled: w2 to 2, w1 stays at 50
    best = ctx.population()[0]
    assert best.params[6] == 3.0 and best.objective_min == 37.0
    for _ in range(5):
        agent.step(ctx)
    assert not any(x[6] == 2.0 for x in ctx.asked)  # a depot is scouted once


def test_a_scouts_grid_has_the_sections_ends_and_is_bounded_on_a_long_section() -> None:
    short, long = StopSweepImprover.scout_positions(1.4, 7.6), StopSweepImprover.scout_positions(0.0, 20.0)
    assert short[0] == 1.4 and short[-1] == 7.6 and len(short) == 12 and np.diff(short).max() <= 0.6
    assert long[0] == 0.0 and long[-1] == 20.0 and len(long) == 16  # coarser, not 35 points
    assert len(StopSweepImprover.scout_positions(3.0, 3.0)) == 1  # a stop held in place


def test_successive_stop_sweeps_ask_new_positions_spread_over_the_section() -> None:
    """Each sweep's grid is shifted from the ones before: eight sweeps leave no gap as wide as
    a third of one grid's cell (with one fixed grid every sweep asked the same points)."""
    grids = [StopSweepImprover.positions(2.0, 14.0, k) for k in range(8)]
    cell = 12.0 / POSITIONS
    assert all(len(g) == POSITIONS and g.min() > 2.0 and g.max() < 14.0 for g in grids)
    assert np.allclose(np.diff(grids[0]), cell) and grids[0][0] == pytest.approx(2.0 + cell / 2)
    points = np.sort(np.concatenate(grids))
    assert len(np.unique(points.round(6))) == len(points)
    assert np.diff(np.concatenate([[2.0], points, [14.0]])).max() < cell / 3


def test_the_stop_sweep_takes_the_best_unswept_member_of_each_depot(space: ParamSpace) -> None:
    lo, _ = space.road_bounds()
    plans = {
        f"d{d:.0f}-{k}": member(
            f"d{d:.0f}-{k}", space.from_road(np.array([lo[0], lo[1], 10.0, 10.0 + k, d])), 10 * d + k
        )
        for d in (1.0, 2.0)
        for k in range(3)
    }
    plans["x"] = member("x", plans["d1-0"].params, 0.5, feasible=False, dropped=2)
    agent = sweeper()
    pop = sort_members(list(plans.values()))
    assert [m.key for m in agent.starts(pop)] == ["d1-0", "d2-0"]
    agent.swept |= {"d1-0", "d2-0", "d2-1"}
    assert [m.key for m in agent.starts(pop)] == ["d1-1", "d2-2"]
