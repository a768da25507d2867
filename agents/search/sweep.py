"""Stop sweep: a stop moved along its whole section, its wait dialled to the least that is feasible.

Why: the waits are a dial that lines the two ends up (model note), and moving a stop moves the
wait that makes a plan feasible. Measured on scenario 2 with the warm start that flies the last
sortie home (``bench/results/landscape_scenario2_zero.md``): at stop 1 8.2-8.6 km and stop 2
8.4-9.1 km, w2 = 8 scores 0.38 min and w2 = 2-6 drops targets; the runs stalled at stop 2 10.86
km, w2 = 2 (22.7), where a step of stop 2 toward the basin at w2 = 2 drops targets and no step of
one or two genes reaches it. Along one wait the gap rises a minute per minute wherever the plan
is feasible, so at each stop position the plan worth evaluating is the one with the least
feasible wait.

Once the run has stalled (a round without coming a minute nearer its best), a sweep takes a pool
member (the best feasible member not swept yet: the run's best first, then down the ranking,
each member once), and for each stop puts it at POSITIONS points spread over the section (each
pass over a stop shifts its grid from the last one's: see ``positions``); at each it finds the
least feasible whole-minute wait of that stop by bisection (about six evaluations): down from
the member's wait where that is feasible, else up to the longest wait within the UGV's
energy. Plans over the UGV's energy count as infeasible without an evaluation. A pass of one
stop that finds a plan more than STALL_MIN better than its base moves the base there, and the
passes go on, one stop then the other, while they move it: scenario 2's best plans need both
stops moved (the plateau at 24.7, stop 1 to 8.4 km at 23.3, then stop 2 to 8.8 km at 0.1), and
with each sweep from its member only, the second move waited for the run to stall again
(lockstep, dev seeds 100-104: the best found after 159, 652, 219, 157 and never, against 229,
652, 283, 220 and never; scenarios 1 and 3 unchanged to a few evaluations). The local
searches then polish whatever the sweep found that beats their starting points.

A sweep moves the stops from its member's twin (``twin``: the same stops, w1 at its least, w2
at its least feasible there), where that is no more than STALL_MIN worse than the member. On
scenario 2, at fixed stops, a plan is feasible once w1 + w2 reaches a threshold, and along it a
short w1 is the better regime; a long w1 leaves the objective flat, so the local searches leave
the plateau's w1 anywhere from 6 to 50. A stop-2 pass dials w2 at its base's w1, so from the
plateau it stayed in the worse regime at every position, and the basin came only after a stop-1
pass had brought w1 down (to 17) and a second stop-2 pass. Asynchronous runs, dev seeds
100-104, the code before and this side by side the same day: scenario 2's evaluations to the
best-found target 281/264/273/336/never against 393/330/298/402/never (one seed on the plateau
in both, 22.96 and 23.57), scenario 3's 78/54/32/44/24 against 79/53/32/44/25, scenario 1's
219/180/231/241/276 against 187/205/232/241/271. The full comparison with it
(``git show e598535:bench/results/compare.md``) did not confirm it on scenario 2's seeds 0-4:
evaluations to its target 323/275/568/601/307 against 335/329/380/404/326 in the run before.

Before any of that, from the warm-up on, each depot's first feasible plan (as the sweep sees the
pool) is dialled where its stops are: w2, then w1, brought down to its least feasible minute
(``dial``, about fourteen evaluations, once a depot). From 12 random scenario 3 plans that alone
takes a depot-3 plan to 0.05-0.64 min. Lockstep, dev seeds 100-104: scenario 3's two slowest
seeds reached the best found in 89 and 86 evaluations against 294 and 233 (the median, 18, the
same), scenario 2 on 5 of 5 seeds against 4 (median 179 evaluations against 219), scenario 1's
median final 91.29 against 91.25 (one seed at 92.09, within the target). An earlier version
dialled every new depot best at priority 1 and made scenario 1 and 2 runs converge early in the
full comparison (``bench/results/compare_dial_reverted.md``); this one dials once a depot.

A dial asks two waits a round side by side (the interval cut in three: about fourteen
evaluations in eight rounds against twelve in twelve), at priority 1 like the polish of the
run's best. One wait at a time at the common priority, each of a dial's twelve evaluations
waited its turn behind four other agents in an asynchronous run (the lockstep runs a dial whole
in its turn and never showed it): on scenario 3, comparison seed 1, depot 2's dial
took evaluations 20-82 and depot 3's, the one that reaches the target, only began after it.
Asynchronous runs, dev seeds 100-104, against one wait at a time at 0: scenario 3's evaluations
to the best-found target 219/52/48/45/26 against 101/115/47/97/47 (median 48 against 97),
scenario 1's 93/168/298/175/182 against 85/158/507/229/270 (finals 91.25-91.29 against
91.24-91.34), scenario 2's 285/309/291/429/never against 293/344/337/381/never (one seed on the
plateau in both). The full comparison with it (``git show 90ea6f6:bench/results/compare.md``): scenario 3's
evaluations to its target 26 against 32 (CMA-ES 26), scenario 2's bar 1 1.01 against 1.07, and
one scenario 2 seed converged on the plateau (22.82), which the run before had not. In lockstep,
where a dial runs whole in its turn, two waits a round only cost evaluations (scenario 2's
target after a median 226 against 179). Between rounds a dial gives way to a plan of a depot not
dialled yet more than a minute better than its own depot's best (``dial``).

Every least-wait search, a dial's, a sweep position's or a twin's, asks after its first
feasible wait where that plan's gap would close, a minute a minute, and the minute under it
(``closing``), before it cuts the interval: one round where the gap is all wait, one
evaluation where the plan is feasible down to the least wait, a round lost where neither.
Asynchronous runs, dev seeds 100-104, against the cuts alone, of a version that asked the
guess alone where a search asks one wait a round (a sweep's positions, a twin): scenario 2's
evaluations to the best-found target 230/276/288/324/265 against 234/271/315/312/289 (the last
stop, the same machine); scenario 3's, a version without the floor at the least wait either,
66/48/18/37/16 against 63/56/32/43/24 the same day (with the guess in the dials alone
81/49/23/35/16). Without the floor, the guess everywhere or in the dials alone, seed 104 of
scenario 2 converged on the plateau (22.96, 23.57): in the second, its third stop-2 pass was
two positions short of the basin when the run stopped, having bisected w2 at each position
feasible down to 2 (19, 10, 5, 3, 2: five evaluations where one does).

The run's convergence does not count the sweep's evaluations (``RunConfig.patient_kinds``): with
them counted, runs converged in the middle of a sweep, on the plateau (scenario 2's dev seed 104,
23.57, and comparison seed 1, 23.53, in both of its runs of 2026-12-20, at evaluation 600, not
in the one of 2026-12-17). Asynchronous runs, dev seeds 100-104, against the code before the
same day (``bench/results/scenario2_seeds100-104_patient/``, and
``sweep_variants_scenario2_seeds100-104.md`` for the code before): scenario 2's evaluations to
the best-found target 222/267/270/342/847 against 226/263/318/309/never, seed 104 in the basin
after the point where it had stopped; the other four within the spread of two runs.

A stalled run with a depot that has no feasible plan scouts that depot first (``scout``): both
stops on a grid, the waits at their longest within the UGV's energy, until a row of the grid has
a feasible plan, which the dial then takes down. On scenario 1 depot 3's only feasible plans are
a needle at w1 = 50 (35.6-37.0 min, against 91.2 for the best of the other depots in every
comparison); asynchronous runs, dev seeds 100-104: 5 of 5 reached it (finals 35.59-35.87, its
target after a median 223 evaluations), against 0 of 5 without the scout (91.25-91.29).

After its dial, each depot's best has its stops probed at their range edges (``probe_edges``):
the road points where a depot's distance as the crow flies crosses the UAV's range less 1 %
(``ParamSpace.range_edges``: 1 % inside the rim, where the depot is the range away), one stop
moved and both, each point's w1 at its least and w2 dialled, at priority 1. Why: on scenario 2
both of the runs' regions sit at such rims, found by reading the UAV's routes (``ateams evaluate
--route``): the plateau's stop 2 sits under the cliff at the rim where depot 1 leaves the range
from stop 2 (10.87 km), and the basin's best plan flies from stop 1 to depot 1 on 285.4 kJ of
the battery's 287.7 (its band of stop 1, 8.2-8.6 km, ends at that rim, 8.63), then from stop 2
over three targets to depot 3 on 285.4. Before it, the plateau came from the NM's walk along
stop 2 (a minute per 250 m) or a sweep's pass after the stall, and a stop-2 pass from a plateau
member whose stop 1 had drifted out of the band found nothing. Scenarios 1 and 3 have no edge on
either section (each depot in range all along it, or nowhere), so nothing changes there.
Asynchronous runs, dev seeds 100-104, against the code before the same hour: scenario 2's
plateau (the target 26.2 min) after 42/43/29/43/44 evaluations against 139/69/30/120/85, its
basin (5 min) after 52/398/157/149/119 against 187/264/140/315/273, within a minute of the best
found after 192/605/273/249/435 against 330/264/295/315/273 (the finals 0.03-0.48 against
0.06-0.57).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Iterator

import numpy as np

from agents.search.base import Context, warmed_up
from agents.search.space import DEPOT
from population_store.protocol import Member

POSITIONS = 6
MAX_PASSES = 6  # of one sweep: stop 2, stop 1, then on while a pass moves the base
SHIFT = (5**0.5 - 1) / 2  # each pass's grid moves by this fraction of its spacing (golden ratio)
STALL_MIN = 1.0  # progress smaller than this (the comparison's tolerance) is a stalled run
W = {0: 2, 1: 3}  # road coordinates: stop i's own wait
DIAL_TOGETHER = 2  # waits a round of a dial, side by side (two workers' worth)
SCOUT_KM = 0.6  # a scout's grid: its points at most this far apart along either stop
SCOUT_MAX = 16  # and at most this many along one (a long section gets a coarser grid)
NEAR_EDGE = 0.05  # of a section: a stop this near a range edge is at it already (``probe_edges``)


class _Stopped(Exception):
    """An evaluation came back None: rejected, or the run stopped."""


class _GivesWay(Exception):
    """A dial gives way to a much better plan of a depot not dialled yet (``dial``)."""


class StopSweepImprover:
    kind = "sweep"

    def __init__(self) -> None:
        self.swept: set[str] = set()
        self.dialled: set[float] = set()  # depots whose first feasible plan was dialled
        self.grids = {0: 0, 1: 0}  # passes over each stop so far: its next grid's shift
        self.scouted: set[float] = set()  # depots scouted (``scout``)
        self.edged: set[float] = set()  # depots whose dialled best had its range edges probed

    @staticmethod
    def positions(lo: float, hi: float, grid: int) -> np.ndarray:
        """Grid ``grid``'s POSITIONS points over a section [lo, hi]: cell centres first, then
        each grid shifted by SHIFT of a cell from the one before (a low-discrepancy sequence),
        so that successive passes over a stop ask new positions. Measured on scenario 2 (an
        asynchronous run, dev seed 101): with one fixed grid eight sweeps asked stop 2 at the
        same five points, none in the 0.7 km-wide basin (8.4-9.1 km) the grid's spacing of 1.4
        km steps over."""
        offset = (0.5 + grid * SHIFT) % 1.0
        return lo + (np.arange(POSITIONS) + offset) * (hi - lo) / POSITIONS

    def starts(self, pop: list[Member]) -> list[Member]:
        """The best unswept feasible member of each depot, best first (a step sweeps the first:
        the best feasible member not swept yet)."""
        firsts: dict[float, Member] = {}
        for m in pop:
            if m.feasible and m.key not in self.swept:
                firsts.setdefault(m.params[DEPOT], m)
        return list(firsts.values())

    @staticmethod
    def stalled(pop: list[Member], capacity: int) -> bool:
        """Whether the run has gone a round (``capacity`` evaluations) since it first came within
        a minute of its best: the sweep's evaluations leave the polishes fewer while they make
        progress, and in lockstep on scenario 1 a sweep from the start ended runs sooner and
        worse (median final 91.57 against 91.25 on dev seeds 100-104)."""
        feasible = [m for m in pop if m.feasible]
        if not feasible:
            return False
        best = feasible[0].objective_min
        reached = min(m.eval_index for m in feasible if m.objective_min <= best + STALL_MIN)
        return max(m.eval_index for m in pop) - reached >= capacity

    def to_dial(self, pop: list[Member]) -> Member | None:
        """The best feasible member of a depot not dialled yet."""
        return next((m for m in pop if m.feasible and m.params[DEPOT] not in self.dialled), None)

    def dial(self, m: Member, ctx: Context) -> None:
        """``m``'s waits brought down where its stops are: w2 (the mission's last wait) to its
        least feasible whole minute, then w1 at that (about fourteen evaluations in eight
        rounds by cuts alone, fewer where the gap is all wait: ``closing``). The plans it
        evaluates stay sweepable: a dial is not a sweep.

        Between rounds it gives way to a plan of a depot not dialled yet more than STALL_MIN
        better than its depot's best (that depot is dialled first; this one again after it,
        from its best then). Why: a dial starts from the pool as the sweep last read it, and
        the warm-up's last plans arrive while it runs; on scenario 3 (comparison seed 3, an
        asynchronous run) depot 2's dial from 12.47 min took evaluations 15-39 at priority 1
        while depot 3's plan at 1.03, evaluated 13th, waited, and its dial found 0.03 at
        evaluation 56 (its w2 from 45 to 44)."""
        depot = m.params[DEPOT]
        r = ctx.space.to_road(m.params)

        def gives_way() -> bool:
            pop = ctx.population()
            here = min(
                (x.objective_min for x in pop if x.feasible and x.params[DEPOT] == depot), default=math.inf
            )
            other = self.to_dial(pop)
            return other is not None and other.objective_min < here - STALL_MIN

        with marked(self.dialled, depot):
            try:
                for gene in (W[1], W[0]):
                    least = self.least_wait(
                        r, gene, ctx, sweeping=False, together=DIAL_TOGETHER, gives_way=gives_way
                    )
                    if least is not None:
                        r[gene] = ctx.space.to_road(least.params)[gene]
            except _GivesWay:
                self.dialled.discard(depot)

    def step(self, ctx: Context) -> None:
        pop = ctx.population()
        if not warmed_up(pop):
            ctx.wait_for_change(2.0)
            return
        if (m := self.to_dial(pop)) is not None:
            ctx.priority = 1
            with contextlib.suppress(_Stopped):
                self.dial(m, ctx)
            return
        if (m := self.to_probe(pop, ctx)) is not None:
            ctx.priority = 1
            with contextlib.suppress(_Stopped):
                self.probe_edges(m, ctx)
            return
        stalled = self.stalled(pop, ctx.capacity)
        if stalled and (depot := self.to_scout(pop, ctx)) is not None:
            ctx.priority = 1
            with contextlib.suppress(_Stopped):
                self.scout(depot, ctx)
            return
        starts = self.starts(pop) if stalled else []
        if not starts:
            ctx.wait_for_change(2.0)
            return
        start = starts[0]
        self.swept.add(start.key)
        ctx.priority = 0
        try:
            self.sweep(start, ctx)
        except _Stopped:
            return

    def to_probe(self, pop: list[Member], ctx: Context) -> Member | None:
        """The best feasible member of a dialled depot whose range edges are not probed yet
        (None if none, or where no stop has a range edge)."""
        if not any(ctx.space.stop_edges):
            return None
        return next(
            (
                m
                for m in pop
                if m.feasible and m.params[DEPOT] in self.dialled and m.params[DEPOT] not in self.edged
            ),
            None,
        )

    def probe_edges(self, m: Member, ctx: Context) -> None:
        """``m``'s stops moved to their range edges (``ParamSpace.range_edges``), one stop and
        both, each such point's w1 at its least and w2 dialled to its least feasible there (the
        ``twin``'s waits), once a depot: nothing where no stop has an edge (scenarios 1 and 3).
        Why: a sortie that ends at a depot fits a battery only inside such an edge, and scenario
        2's best plans have both stops inside theirs: its plateau's stop 2 under the cliff at
        10.87 km, where depot 1 goes out of range, and its basin's stop 1 at 8.2-8.6 km, where
        the rim is 8.63 (the basin's best plan flies stop 1 to depot 1 on 285.4 kJ of the
        battery's 287.7)."""
        r = ctx.space.to_road(m.params)
        lo, hi = ctx.space.road_bounds()
        near = [NEAR_EDGE * (hi[i] - lo[i]) for i in (0, 1)]
        moves = [[e for e in ctx.space.stop_edges[i] if abs(e - r[i]) > near[i]] for i in (0, 1)]
        points = [(e, r[1]) for e in moves[0]] + [(r[0], e) for e in moves[1]]
        points += [(a, b) for a in moves[0] for b in moves[1]]
        with marked(self.edged, m.params[DEPOT]):
            for s1, s2 in points:
                t = r.copy()
                t[0], t[1], t[W[0]] = s1, s2, lo[W[0]]
                self.least_wait(t, W[1], ctx, sweeping=False, together=DIAL_TOGETHER)

    def to_scout(self, pop: list[Member], ctx: Context) -> float | None:
        """A depot with no feasible member in the pool, not scouted yet (None if none)."""
        feasible = {m.params[DEPOT] for m in pop if m.feasible}
        return next((float(d) for d in ctx.space.depots if d not in feasible and d not in self.scouted), None)

    def scout(self, depot: float, ctx: Context) -> None:
        """A grid over both stops of ``depot``, every point at the longest waits within the UGV's
        energy (w2 given up first), a row of stop 2's points a batch, until a row has a feasible
        plan (the dial then brings its waits down). Why: a longer wait is a longer landing window
        for the UAV, so a depot is feasible at its longest waits if anywhere; and on scenario 1
        depot 3 is feasible only in a needle there (35.57-37.03 min, better than any plan of the
        other depots, 91.2): w1 = 50, the bound (48 drops a target), in a triangle of stops, stop 1
        at 2.55-3.35 km at stop 2's section start (11.27 km), narrowing to 0.2 km at 11.6 km
        (``bench/results/landscape_scenario1_needle_fine.md``), every plan around it a target
        short, so no repair or sweep has a slope to follow to it. The grid has the sections' ends
        and points at most SCOUT_KM apart (a grid of cell centres 0.6 km apart missed it in a
        trial run, dev seed 102): both were chosen knowing the needle."""
        lo, hi = ctx.space.road_bounds()
        with marked(self.scouted, depot):
            for s1 in self.scout_positions(lo[0], hi[0]):
                row = []
                for s2 in self.scout_positions(lo[1], hi[1]):
                    if (r := self.longest_waits(np.array([s1, s2, hi[2], hi[3], depot]), ctx)) is not None:
                        row.append(ctx.space.from_road(r))
                results = ctx.evaluate(row) if row else []
                if any(m is None for m in results):
                    raise _Stopped
                if any(m.feasible for m in results if m is not None):
                    return

    @staticmethod
    def scout_positions(lo: float, hi: float) -> np.ndarray:
        """A scout's points over a section [lo, hi]: its ends and points between, at most
        SCOUT_KM apart, at most SCOUT_MAX of them (on scenario 1, 12 and 9: the whole grid 108
        plans at most, fewer where the energy rules points out; a scenario of 20 km sections
        would otherwise scout 1156)."""
        return np.linspace(lo, hi, min(SCOUT_MAX, math.ceil((hi - lo) / SCOUT_KM) + 1))

    @staticmethod
    def longest_waits(r: np.ndarray, ctx: Context) -> np.ndarray | None:
        """Road point ``r`` with its waits at their longest within the UGV's energy, w2 brought
        down first, then w1 (None when even the shortest are over it)."""
        lo = ctx.space.road_bounds()[0]
        for gene in (W[1], W[0]):
            if ctx.space.road_within_energy(r):
                return r
            w = StopSweepImprover.longest_within_energy(r, gene, round(lo[gene]), round(r[gene]), ctx)
            r = r.copy()
            r[gene] = w
        return r if ctx.space.road_within_energy(r) else None

    def sweep(self, start: Member, ctx: Context) -> None:
        """Stop 2 of ``start`` (or of its ``twin``, where that is no more than STALL_MIN
        worse), then stop 1, at the points of their next grids, each wait dialled; a pass that
        finds a plan more than STALL_MIN better than its base moves the base there, and the
        passes go on, one stop then the other, while they move it (at most MAX_PASSES)."""
        base, best = ctx.space.to_road(start.params), start.objective_min
        if (twin := self.twin(base, ctx)) is not None and twin.objective_min < best + STALL_MIN:
            base, best = ctx.space.to_road(twin.params), min(best, twin.objective_min)
        for n in range(MAX_PASSES):
            stop = (1, 0)[n % 2]
            found = self.sweep_stop(base, stop, ctx)
            if found is not None and found.objective_min < best - STALL_MIN:
                base, best = ctx.space.to_road(found.params), found.objective_min
            elif n >= 1:
                return

    def twin(self, r: np.ndarray, ctx: Context) -> Member | None:
        """Road point ``r``'s stops with w1 at its least and w2 dialled to its least feasible
        there (None if none). Why: on scenario 2, at fixed stops, a plan is feasible once the
        two waits add up to a threshold, and along that line the plans with a short w1 are the
        better regime: at the plateau's stops 23.72 min with w1 at most 18, against 24.76 for
        any w1 from 22 to 50 (the objective flat in w1 there, so the local searches leave it
        long: the plateau's plans have w1 6-50); at the basin's, 0.13-0.49 with w1 at most 14,
        against 31.9 (``bench/results/landscape_scenario2_plateau_waits.md``,
        ``landscape_scenario2_w1w2.md``). A stop-2 pass dials w2 at its base's w1: from the
        plateau's w1 = 39 it finds 31.6 where stop 2 is in the basin (8.75 km), from its twin
        (w1 = 2, w2 = 18) 0.39."""
        t = r.copy()
        t[W[0]] = ctx.space.road_bounds()[0][W[0]]
        return self.least_wait(t, W[1], ctx)

    def sweep_stop(self, base: np.ndarray, stop: int, ctx: Context) -> Member | None:
        """``stop`` of road point ``base`` at the points of its next grid, its wait dialled
        at each: the best feasible plan found (None if none; at once on a section of zero
        length, where every point is the base's own stop)."""
        lo, hi = ctx.space.road_bounds()
        if hi[stop] <= lo[stop]:
            return None
        grid, self.grids[stop] = self.grids[stop], self.grids[stop] + 1
        found = []
        for s in self.positions(lo[stop], hi[stop], grid):
            if abs(s - base[stop]) < 0.5 * (hi[stop] - lo[stop]) / POSITIONS:
                continue  # the base's own neighbourhood: the local searches' part
            r = base.copy()
            r[stop] = s
            if (m := self.least_wait(r, W[stop], ctx)) is not None:
                found.append(m)
        return least_objective(found)

    def least_wait(
        self,
        r: np.ndarray,
        gene: int,
        ctx: Context,
        sweeping: bool = True,
        together: int = 1,
        gives_way: Callable[[], bool] | None = None,
        guess: bool = True,
    ) -> Member | None:
        """Evaluate down to the feasible plan with the least whole-minute wait ``gene`` at road
        point ``r``: the best feasible plan evaluated on the way (None if none). ``together``
        waits a round, evaluated as one batch (the interval cut into ``together + 1`` parts;
        1 is a bisection). A sweep's plans are not swept again. ``gives_way``, asked after each
        round, ends it (``_GivesWay``) when true. With ``guess``, the round after the first
        feasible wait asks where its gap would close (``closing``) instead of a cut."""
        lo, hi = ctx.space.road_bounds()
        w_lo, w_hi = round(lo[gene]), round(hi[gene])

        found: list[Member] = []
        gaps: dict[int, float] = {}  # the objective of each feasible wait evaluated

        def feasible(ws: list[int]) -> list[bool]:
            plans = [with_wait(r, gene, w, ctx) for w in ws]
            within = [ctx.space.over_energy_mj(p) == 0 for p in plans]
            asked = [p for p, ok in zip(plans, within, strict=True) if ok]
            results = iter(ctx.evaluate(asked) if asked else [])
            out = []
            for w, ok in zip(ws, within, strict=True):
                m = next(results) if ok else None
                if ok and m is None:
                    raise _Stopped
                if m is not None and sweeping:
                    self.swept.add(m.key)
                if m is not None and m.feasible:
                    found.append(m)
                    gaps[w] = m.objective_min
                out.append(m is not None and m.feasible)
            if gives_way is not None and gives_way():
                raise _GivesWay
            return out

        w0 = min(max(round(r[gene]), w_lo), w_hi)
        if feasible([w0])[0]:  # w_lo - 1 known infeasible (virtual), w0 known feasible
            below, above = w_lo - 1, w0
        elif (top := self.longest_within_energy(r, gene, w0, w_hi, ctx)) > w0 and feasible([top])[0]:
            below, above = w0, top
        else:
            return least_objective(found)
        first_round = guess
        while above - below > 1:
            ws = closing(below, above, gaps[above], together) if first_round else []
            first_round = False
            ws = ws or cuts(below, above, together + 1)
            below, above = narrowed(below, above, ws, feasible(ws))
        return least_objective(found)

    @staticmethod
    def longest_within_energy(r: np.ndarray, gene: int, w0: int, w_hi: int, ctx: Context) -> int:
        """The longest wait in [w0, w_hi] within the UGV's energy (w0 if none): waiting costs
        the UGV energy, so on scenario 1 the longest wait is over it; no evaluation needed."""
        for w in range(w_hi, w0, -1):
            if ctx.space.over_energy_mj(with_wait(r, gene, w, ctx)) == 0:
                return w
        return w0


@contextlib.contextmanager
def marked(done: set[float], depot: float) -> Iterator[None]:
    """``depot`` in ``done`` (dialled, edged, scouted) from the start of the work inside; taken out
    again if that work fails but by the run's stop. Why: a store silent too long raises
    TimeoutError mid-work, which the agent's loop retries; marked, the depot was never dialled
    or scouted again."""
    done.add(depot)
    try:
        yield
    except _Stopped:
        raise
    except Exception:
        done.discard(depot)
        raise


def cuts(below: int, above: int, parts: int) -> list[int]:
    """The whole minutes that cut (below, above) into ``parts`` parts (none for 1)."""
    return sorted({below + (above - below) * i // parts for i in range(1, parts)} - {below, above})


def closing(below: int, above: int, gap: float, together: int) -> list[int]:
    """The wait where feasible wait ``above``'s gap of ``gap`` minutes would close, a minute a
    minute (at least one minute under ``above``, no lower than the least wait over ``below``),
    and the minute under it (``together`` minutes, if more), those within (below, above). Why:
    shortening a wait ends the UGV's route that much sooner, so wherever the plan stays
    feasible the gap falls a minute a minute (the module's note), and the least feasible wait
    is rarely further down than that: where the plan's gap is all wait, the guess and the
    minute under it settle it in one round (a bisection over 2-50 takes five or six), and
    where the plan is feasible down to the least wait, one evaluation does; a wrong guess
    loses that round (measured: the module's note)."""
    at = max(below + 1, above - max(1, math.floor(gap)))
    return [w for w in range(at - max(2, together) + 1, at + 1) if below < w < above]


def narrowed(below: int, above: int, ws: list[int], oks: list[bool]) -> tuple[int, int]:
    """(below, above), an infeasible and a feasible wait, narrowed by waits ``ws`` between them
    found feasible or not (``oks``): the least feasible one, and the most infeasible under it."""
    above = min([w for w, ok in zip(ws, oks, strict=True) if ok], default=above)
    below = max([w for w, ok in zip(ws, oks, strict=True) if not ok and w < above], default=below)
    return below, above


def least_objective(members: list[Member]) -> Member | None:
    """The member of least objective (the first of ties), None of none."""
    return min(members, key=lambda m: m.objective_min, default=None)


def with_wait(r: np.ndarray, gene: int, w: int, ctx: Context) -> list[float]:
    """The plan of road point ``r`` with its wait ``gene`` set to ``w``."""
    x = r.copy()
    x[gene] = w
    return ctx.space.from_road(x)
