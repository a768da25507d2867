"""Compass improver: a pattern search along the road, whole minutes for the waits.

Why another local search beside Nelder-Mead: measured around the best plans, the objective
rises 1 min per minute of the last wait down to the smallest wait that keeps the plan
feasible, then falls off a cliff into infeasibility; it is flat in stop 1 and w1 on scenario
1, and on scenario 2 a 250 m step of stop 1 along the road is the difference between 22.8,
24.8 and infeasible. The best plans sit on the edge of the feasible region, with waits that
are whole minutes. A simplex over continuous genes rounds most of its steps of a wait to the
same plan (a plateau) and spends one evaluation at a time; a compass poll tries each of the
four genes one step either way (stops along their section, waits by whole minutes), eight
plans, and two more that move minutes from one wait to the other: on scenario 3 the best
plans wait 12-14 then 31-34 min, a trap waits about 33
then 14 (11.9 against 10.5), and with less than about 46 min in all a plan is infeasible,
so no step of one wait leads from the trap to the best. Measured on three such plans, the
objective is the total wait plus a constant wherever the plan is feasible, and a total one
minute shorter is feasible only for w1 in 11-14: so the first poll of a polish also tries a
minute less in all, split every 4 min between the stops, and so does the poll after a failed
one at a plan where the splits were not tried yet (only at the start, a long polish walked
into the trap and stayed: lockstep dev seed 102 ended at 12.06; with it, 10.38). The plans of a
poll are evaluated CHUNK at a time, the direction of the last move first; the polish moves to
the best plan of the first chunk that improves and doubles the steps it took, or halves every
step when no plan of the poll does.

Four edge moves step a stop together with a minute more of its own wait. On scenario 1 stop 2
nearer its section's start is better (0.37 min per 50 m) but needs a longer w2 to stay
feasible: a step of stop 2 alone is infeasible and a minute more of w2 alone is worse, so a
coordinate search stalls on that edge (measured from d2 plans at 102.3 and d1 plans at 95-97,
where the basins end at 100.3 and 91.2). With them, a polish from a d1 plan at 103.2 reached
91.26. A polish also runs while it improves, ending MAX_EVALS evaluations after its last
move (an improvement, or a tie on a plateau walk: ``Polish.walk``): a walk along the edge
takes a hundred or more.

A polish at a plan within the UGV's energy leaves out the neighbours over it
(``ParamSpace.over_energy_mj``, no evaluation needed): the best plans sit on that edge, so a poll
there has several plans the roads alone rule out.

Where a polish starts: ``starts`` (the best first, then a repair of each depot without a
feasible plan, from its least infeasible one), the depot just polished last (``begin``).

A polish that stalls on the run's best plateau first probes that plateau's edges
(``EdgeProbe``, ``CompassImprover.probe_edges``) and polishes from each edge where the plan
turns infeasible. On scenario 2 the 24.7 plateau is flat in stop 1 and w1 wherever it is
feasible (b2 at 10.86 km, w2 = 2, d3): 24.71 for stop 1 from 6.5 to 8.0 km and every w1, while
the plans better than it (22.95-23.7; two single cells at 24.1 and 24.5 aside) lie only where
stop 1 is 8.3-8.6 km with w1 = 17, on the border of plans that drop targets
(``bench/results/landscape_scenario2_plateau.md``). A polish that reached the plateau
with stop 1 at 6.7 km has no step that improves, and its plateau walk (the waits) stays at
24.71; with w1 raised to 50 (a tie), stop 1 is feasible out to 8.6 km, and from there w1 comes
down to 17 (23.7), where the polish takes stop 1 back to 8.3 km (22.97). In lockstep, dev seeds
100-107, scenario 2's finals went from 2 of 8 within a minute of the best (the rest 24.0-24.8)
to 8 of 8 (22.73-23.00) with the probes' first version; the final one has 5 of 5 on 100-104
(``bench/results/search_quality.md``).
"""

from __future__ import annotations

import numpy as np

from agents.search.base import Context, penalised
from agents.search.nelder_mead import Polished, start_candidates
from agents.search.space import DEPOT
from population_store.protocol import Member
from population_store.ranking import FAILED_DROPPED

# A polish ends this many evaluations after its last move: at 64 a stalled polish of the
# best held the compass's share of the workers (about a quarter) for much of the 150
# evaluations the convergence window leaves for the other depots (asynchronous scenario 2, dev
# seeds 100-102: 3 of 3 reached d3's 24.7 at 32, 2 of 3 at 64; lockstep seeds 100-104 gave the
# same evaluations to the GA's final at both).
MAX_EVALS = 32
MAX_POLISH_EVALS = 8 * MAX_EVALS  # in all: a plateau walk's ties (``Polish.walk``) bound no walk
STOP_STEP = 0.1  # of the section's length, the first step of a stop
WAIT_STEP = 4.0  # min, the first step of a wait
MIN_STOP_STEP_KM = 0.005  # 5 m: the key rounds stops to metres
GENES = 4  # s1, s2, w1, w2; the depot is held
OVERTAKEN_MIN = 1.0  # min: a polish gives way to a plan of its depot this much better
SPLIT_STEP_MIN = 4.0  # the splits of the total wait, this far apart
# Plans a step: a poll is evaluated a chunk at a time and moves at the first chunk that
# improves (opportunistic polling), the direction of the last move first. The store leases
# one job of each agent in turn, so a whole batch of 14-26 plans took 60-100 of the run's
# evaluations (asynchronous scenario 2, dev seed 100), long enough for the GA to find a plan
# of the polish's depot a minute better, which made the polish give way with its batch unused.
CHUNK = 4
TIE_OBJ_MIN = 0.25  # min: a plan this close to the polish's objective ties it
TIE_TOTAL_MIN = 0.5  # min: a tie this much shorter in total is a move (along a plateau)
EDGE_LEAST = 0.01  # of the section's length: an edge probe's bracket, at the least


def _direction(delta: np.ndarray) -> np.ndarray:
    """The signs of a move's four genes (rounding off float noise): a poll puts the move in the
    direction of the last improvement first."""
    return np.sign(np.round(delta[:GENES], 9))


def _key(m: Member | None) -> tuple[float, float]:
    """What a poll minimises: the penalised objective, then the UGV's total time (the store's
    ranking breaks ties the same way under the gap objective; under mission_time the objective
    is the total time)."""
    return (penalised(m), m.total_time_min if m is not None else 1e9)


def _pick(keys: list[tuple[float, float]], old: tuple[float, float], walking: bool) -> int | None:
    """The plan of a chunk to move to: the lowest objective if it is lower; else, on a plateau
    walk, the shortest total time among the plans that tie the objective (within TIE_OBJ_MIN)
    and are TIE_TOTAL_MIN shorter in total (a walk's polls move the waits alone)."""
    j = min(range(len(keys)), key=keys.__getitem__)
    if keys[j][0] < old[0] - 1e-9:
        return j
    if not walking:
        return None
    ties = [i for i, k in enumerate(keys) if k[0] <= old[0] + TIE_OBJ_MIN and k[1] < old[1] - TIE_TOTAL_MIN]
    return min(ties, key=lambda i: keys[i][1]) if ties else None


class Polish:
    """One pattern search from a start plan."""

    def __init__(self, start: Member, x: np.ndarray, first: np.ndarray, least: np.ndarray) -> None:
        self.start, self.x, self.value = start, x, penalised(start)
        self.total = start.total_time_min
        self.steps, self.first, self.least = first.copy(), first, least
        self.spent = self.spent_all = 0
        self.pending: list[np.ndarray] = []  # the rest of the current poll
        self.last: np.ndarray | None = None  # the signs of the last move
        self.scan_due = True  # the next poll adds the splits of a minute less of wait
        self.scanned_at: np.ndarray | None = None  # where they were last tried
        self.walking = False  # a plateau walk: the waits alone, ties shorter in total move
        self.walked_from: float | None = None  # the objective where the last walk began
        self.probed = False  # whether its plateau's edges were probed
        self.at = start  # the evaluation of the plan it stands on
        self.from_edge = False  # whether it started at an edge a probe found (it probes none)

    def overtaken(self, pop: list[Member]) -> bool:
        """Whether another agent has found a better feasible plan of this depot than the
        polish's: a polish runs while it improves, and on scenario 2 one from the first
        plan (61.2) went on for 150 evaluations while the pool's best of its depot was 29.8.
        By more than OVERTAKEN_MIN: the NM walks the same basin a step at a time, and each
        restart gives up the steps a polish has learnt."""
        depot, bar = self.x[-1], self.value - OVERTAKEN_MIN
        return any(m.feasible and m.params[DEPOT] == depot and penalised(m) < bar for m in pop)

    def stalled(self) -> bool:
        """Between polls only (a poll under way is finished first): MAX_EVALS evaluations
        since the last move, or every step below its least."""
        if self.pending:
            return False
        # A gene with nothing to step (a stop held in place: a section of zero length) counts
        # as below its least: its step, 0, was never below 0, and a polish with no other
        # neighbour never stalled (its steps halved for ever, evaluating nothing; a review's find).
        fixed = self.first <= 0
        return self.spent >= MAX_EVALS or bool(np.all((self.steps < self.least - 1e-12) | fixed))

    def may_walk(self) -> bool:
        """A stalled polish walks the plateau once, and again only after an improvement."""
        return not self.walking and (self.walked_from is None or self.value < self.walked_from - 1e-9)

    def done(self) -> bool:
        return not self.pending and (self.spent_all >= MAX_POLISH_EVALS or self.stalled())

    def walk(self) -> None:
        """Walk the plateau by the waits: ties of the objective that are shorter in total move
        (``_pick``). At scenario 2's best stops the objective is 22.7 + w2 for w1 from 20 to 48
        and the total wait plus 3.9 below that (feasible from 19 min in all): a polish from
        w1 = 32, w2 = 2 (24.7) that only looks for a lower objective stops on the plateau, and
        walking w1 down it reaches w1 = 17 (22.9). The plateau is flat to a tenth of a minute,
        not exactly (24.60 at w1 = 25, 24.71 at 21), hence TIE_OBJ_MIN. The waits alone: with
        the stops' steps too, the ties drove stop 1 to its section's start (the shortest drive),
        where the objective is flat in w1 all the way down (lockstep seed 101). Only once a
        polish has stalled: walking from the start, scenario 1's d1 polishes walked w1 from 37
        to 5 along a flat objective and lost the edge moves that lead from 92.6 to 91.2
        (lockstep seed 100). Since a tie may raise the objective a little, a polish also ends
        after MAX_POLISH_EVALS evaluations in all."""
        self.walking, self.walked_from, self.spent = True, self.value, 0
        self.steps[2:] = self.first[2:]

    def neighbours(self, lo: np.ndarray, hi: np.ndarray) -> list[np.ndarray]:
        """Each gene one step either way, the edge moves, minutes moved from one wait to the
        other, and when a scan is due (the first poll, and after a failed poll at a plan
        not scanned yet) the splits of a minute less of wait; on a plateau walk, the waits'
        moves alone."""
        if self.walking:
            return self._unique(self._gene_steps((2, 3)) + self._transfers(), lo, hi)
        moves = self._gene_steps(range(GENES))
        for i in range(2):  # a stop's step with a minute more of its wait: along the edge
            for sign in (-1.0, 1.0):
                d = np.zeros_like(self.x)
                d[i], d[i + 2] = sign * self.steps[i], 1.0
                moves.append(d)
        moves += self._transfers()
        if self.scan_due:
            self.scan_due, self.scanned_at = False, self.x.copy()
            total = self.x[2] + self.x[3] - 1
            for w1 in np.arange(lo[2], total - lo[3] + 1e-9, SPLIT_STEP_MIN):
                d = np.zeros_like(self.x)
                d[2], d[3] = w1 - self.x[2], (total - w1) - self.x[3]
                moves.append(d)
        return self._unique(moves, lo, hi)

    def _gene_steps(self, genes: range | tuple[int, ...]) -> list[np.ndarray]:
        """Each of these genes one step either way."""
        moves = []
        for i in genes:
            for sign in (-1.0, 1.0):
                d = np.zeros_like(self.x)
                d[i] = sign * self.steps[i]
                moves.append(d)
        return moves

    def _transfers(self) -> list[np.ndarray]:
        """Minutes moved from one wait to the other, either way."""
        k = min(self.steps[2], self.steps[3])
        moves = []
        for sign in (-1.0, 1.0):
            d = np.zeros_like(self.x)
            d[2], d[3] = sign * k, -sign * k
            moves.append(d)
        return moves

    def _unique(self, moves: list[np.ndarray], lo: np.ndarray, hi: np.ndarray) -> list[np.ndarray]:
        """The plans of the moves, inside the bounds, waits whole, each once, none the polish's
        own; the last move's direction first."""
        out = []
        for d in moves:
            y = np.clip(self.x + d, lo, hi)
            y[2:4] = np.round(y[2:4])
            if np.any(np.abs(y - self.x) > 1e-9) and not any(np.array_equal(y, o) for o in out):
                out.append(y)
        if self.last is not None:  # the last move's direction first (a stable sort)
            out.sort(key=lambda y: not np.array_equal(_direction(y - self.x), self.last))
        return out


class EdgeProbe:
    """A line search along one gene, from a plateau's plan towards its edge in one direction:
    the step doubles while the plan ties the plateau (feasible, within TIE_OBJ_MIN of
    ``value``), then halves into the bracket between the farthest tie and the first plan that
    does not, down to ``least`` (a wait moves by whole minutes). The edge is the farthest tie
    (``reached``, the origin when no step tied), kept only where a plan beyond it was
    infeasible (``at_edge``): that is where the constraints bind; a probe that runs to the
    range's end, or stops where the objective rises, found no edge of the feasible region.
    ``then``: the waits to probe next, downwards, from the edge found; ``parent``: the stop's
    probe whose edge this one started from (that edge is kept when none of its waits' probes
    finds one)."""

    def __init__(
        self,
        origin: Member,
        x: np.ndarray,
        value: float,
        gene: int,
        sign: float,
        step: float,
        least: float,
        then: tuple[int, ...] = (),
        parent: EdgeProbe | None = None,
    ) -> None:
        self.x, self.value, self.gene, self.sign = x.copy(), value, gene, sign
        self.step, self.least, self.then, self.parent = step, least, then, parent
        self.growing, self.finished, self.at_edge = True, False, False
        self.reached: Member = origin
        self.open = 0  # of a stop's probe: its waits' probes still under way
        self.found = False  # and whether one of them found an edge

    def candidate(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray | None:
        """The next plan to try, or None when the probe is over (the bracket is below its least,
        or the last tie is at the range's end)."""
        g = self.gene
        y = self.x.copy()
        y[g] = np.clip(y[g] + self.sign * self.step, lo[g], hi[g])
        if g >= 2:
            y[g] = np.round(y[g])
        if self.finished or abs(y[g] - self.x[g]) < 1e-9:
            self.finished = True
            return None
        return y

    def record(self, y: np.ndarray, m: Member | None) -> None:
        """The plan tried and its evaluation (None: refused, or screened over the UGV's energy)."""
        if m is not None and m.feasible and penalised(m) <= self.value + TIE_OBJ_MIN:
            self.x, self.reached = y, m
            if self.growing:
                self.step *= 2
            else:
                self.step /= 2
        else:  # the bracket ends here (a step clipped at a bound is the shorter one)
            self.at_edge = m is None or not m.feasible
            self.growing = False
            self.step = min(self.step, abs(y[self.gene] - self.x[self.gene])) / 2
        if not self.growing and self.step < self.least:
            self.finished = True


class CompassImprover:
    kind = "compass"

    def __init__(self) -> None:
        self.polished = Polished()
        self.polish: Polish | None = None
        self.probes: list[EdgeProbe] = []  # the edge probes under way
        self.edges: list[tuple[Member, bool]] = []  # the edges found, polishes to come (walk first?)
        self.probed_from: set[str] = set()  # the edges the waits' probes started from
        self.resume: Polish | None = None  # the polish the edges' polishes interrupted

    @staticmethod
    def starts(pop: list[Member]) -> list[Member]:
        """Of a population sorted best first: the best, then the least infeasible plan of
        each depot that has no feasible one (a repair: the penalised objective leads it to
        feasibility, then down), then nelder_mead.start_candidates. Built for a scenario-1 run
        that found d2's best, b2@11295 and w2 = 13, and never d1's 91.3 (d1 needs the same b2
        and w2 with stop 1 nearer the junction; its random plans exceed the UGV's energy). It
        did not rescue that run: in lockstep it changed none of the five dev runs, since its
        repairs stayed over the energy within a polish of then 64 evaluations."""
        feasible = [m for m in pop if m.feasible]
        depots = {m.params[DEPOT] for m in feasible}
        repairs, seen = [], set()
        for m in pop:
            d = m.params[DEPOT]
            if not m.feasible and m.dropped < FAILED_DROPPED and d not in depots and d not in seen:
                seen.add(d)
                repairs.append(m)
        rest = start_candidates(feasible)
        return rest[:1] + repairs + rest[1:]

    def begin(self, pop: list[Member], ctx: Context) -> Polish | None:
        """A polish from the first of the starting points (``starts``) not polished yet; None
        when all are (the GA's turn: there is nothing new to polish). The depot just polished
        goes last unless its plan is OVERTAKEN_MIN better than where that polish ended: on
        scenario 2 the NM walked d2's best down to its 28.07 corner a few tenths at a time, each
        step a new best the compass polished again, and asynchronous runs sat there for 150-200
        evaluations before d3's best was polished (dev seeds 100-104: evaluations to the GA's
        final 198, 125, 135, 80, 41 before, 149, 91, 141, 90, 41 with it; lockstep unchanged on
        scenarios 1 and 3). The last stop's try, depots in turns whatever their plans, lost
        scenario 1 runs whose repairs never became feasible (before the energy screen)."""
        if not any(m.feasible for m in pop):
            return None
        lo, hi = ctx.space.road_bounds()
        length = hi[:2] - lo[:2]
        first = np.array([*(STOP_STEP * length), WAIT_STEP, WAIT_STEP])
        least = np.array([*np.minimum(MIN_STOP_STEP_KM, length), 1.0, 1.0])
        while self.edges:  # a plateau's edges: the same objective, so Polished would skip them
            m, walk_first = self.edges.pop(0)
            if m.key not in self.polished.keys:
                self.polished.add(m)
                edge = Polish(m, ctx.space.to_road(m.params), first, least)
                edge.from_edge = True
                if walk_first:  # on the plateau: its waits are walked first
                    edge.walk()
                return edge
        if self.resume is not None:  # then the rest of the polish that probed them
            r, self.resume = self.resume, None
            if not r.done() and not self.gives_way(pop, r):
                return r
        starts = self.starts(pop)
        if self.polish is not None:
            d, bar = self.polish.x[-1], self.polish.value - OVERTAKEN_MIN
            starts.sort(key=lambda m: m.params[DEPOT] == d and penalised(m) > bar)  # stable
        for m in starts:
            if m not in self.polished:
                self.polished.add(m)
                return Polish(m, ctx.space.to_road(m.params), first, least)
        return None

    def probe_edges(self, pop: list[Member], ctx: Context) -> bool:
        """At a stall of a polish on the run's best plateau (within TIE_OBJ_MIN of the best
        feasible plan) that did not start at an edge itself: from its plan with the waits
        raised to their longest where that ties (``slack``), a probe along each stop either way
        and down each raised wait; from each stop's edge, a probe down each raised wait.
        Whether it probes (once a polish; measured in lockstep dev seed 100, the slack and the
        probes took 31 evaluations on scenario 2, 15 and 3 on scenario 3, none on scenario 1)."""
        p = self.polish
        best = next((m for m in pop if m.feasible), None)
        if p is None or p.from_edge or best is None or p.value > penalised(best) + TIE_OBJ_MIN:
            return False
        origin, x, raised = self.slack(p, ctx)
        self.probed_from = {origin.key}
        lo, hi = ctx.space.road_bounds()
        length = hi[:2] - lo[:2]
        self.probes = [
            EdgeProbe(
                origin,
                x,
                p.value,
                g,
                sign,
                STOP_STEP * length[g],
                max(EDGE_LEAST * length[g], MIN_STOP_STEP_KM),
                raised,
            )
            for g in range(2)
            for sign in (1.0, -1.0)
            if length[g] > 0
        ]
        self.probes += [EdgeProbe(origin, x, p.value, g, -1.0, WAIT_STEP, 1.0) for g in raised]
        return True

    @staticmethod
    def slack(p: Polish, ctx: Context) -> tuple[Member, np.ndarray, tuple[int, ...]]:
        """The polish's plan with w1, w2 or both at their longest, the most of them that ties
        its objective (up to three plans, one batch): its evaluation, road coordinates and the
        waits raised. A longer wait leaves the UAV a longer landing window, so on a plateau flat
        in a wait the plan stays feasible the farthest along the stops with that wait at its
        longest (scenario 2, b2 at 10.86 km and w2 = 2: stop 1 is feasible out to 8.6 km with
        w1 from 20 up, to 8.0 km with w1 = 2); a probe down the wait then finds its shortest
        there. None ties: the polish's own plan, nothing raised."""
        space = ctx.space
        hi = space.road_bounds()[1]
        raised: list[tuple[tuple[int, ...], np.ndarray]] = []
        for genes in ((2, 3), (2,), (3,)):
            y = p.x.copy()
            y[list(genes)] = hi[list(genes)]
            moved = tuple(g for g in genes if y[g] != p.x[g])
            if not moved or any(np.array_equal(y, o) for _, o in raised):
                continue
            if space.road_within_energy(y):
                raised.append((moved, y))
        results = ctx.evaluate([space.from_road(y) for _, y in raised]) if raised else []
        for (genes, y), m in zip(raised, results, strict=True):  # the most raised first
            if m is not None and m.feasible and penalised(m) <= p.value + TIE_OBJ_MIN:
                return m, y, genes
        return p.at, p.x, ()

    def step_probes(self, ctx: Context) -> None:
        """One plan of each probe under way, evaluated together. A finished stop's probe at an
        edge starts its probes down the raised waits; an edge of a wait's probe, or of a stop's
        probe with no wait raised or whose waits' probes found none, becomes a polish's start
        (``edges``): after a stop's probe its waits are walked first, after a wait's it polls."""
        space = ctx.space
        lo, hi = space.road_bounds()
        tries = [(pr, pr.candidate(lo, hi)) for pr in self.probes]
        tries = [(pr, y) for pr, y in tries if y is not None]
        fits = [(pr, y) for pr, y in tries if space.road_within_energy(y)]
        for pr, y in tries:
            if all(pr is not q for q, _ in fits):
                pr.record(y, None)
        results = ctx.evaluate([space.from_road(y) for _, y in fits]) if fits else []
        for (pr, y), m in zip(fits, results, strict=True):
            pr.record(y, m)
        for pr in [pr for pr in self.probes if pr.finished]:
            self.probes.remove(pr)
            if pr.at_edge and pr.then and pr.reached.key not in self.probed_from:
                self.probed_from.add(pr.reached.key)
                pr.open = len(pr.then)
                self.probes += [
                    EdgeProbe(pr.reached, pr.x, pr.value, g, -1.0, WAIT_STEP, 1.0, parent=pr) for g in pr.then
                ]
                continue
            if pr.at_edge and not pr.then:
                self.edges.append((pr.reached, pr.gene < 2))
            up = pr.parent
            if up is not None:
                up.open -= 1
                up.found |= pr.at_edge
                if up.open == 0 and not up.found:  # the stop's edge, though no wait's
                    self.edges.append((up.reached, True))

    def gives_way(self, pop: list[Member], polish: Polish | None = None) -> bool:
        """Whether the polish under way (or ``polish``, one to resume) gives way: to a plan of
        its depot OVERTAKEN_MIN better (``Polish.overtaken``), or to a run's best of another
        depot that much better that the compass has not polished. Why the second: on scenario
        1 the sweep's scout finds depot 3's needle (37.06 min) while the compass walks a depot-1
        plateau at 97.14 (ties keep a walk going, up to MAX_POLISH_EVALS); in an asynchronous
        run (seed 7) that walk held the compass from evaluation 130 to past 311, nothing else
        climbed the needle (to 35.6, a step of stop 2 and stop 1 together at a time), and the
        run converged at 37.06. A polish to resume is asked the same (``begin``): asked only
        the first, it spent a chunk of evaluations before the next step gave way."""
        p = polish if polish is not None else self.polish
        if p is None:
            return False
        if p.overtaken(pop):
            return True
        best = next((m for m in pop if m.feasible), None)
        return (
            best is not None
            and best.params[DEPOT] != p.x[-1]
            and penalised(best) < p.value - OVERTAKEN_MIN
            and best not in self.polished
        )

    def step(self, ctx: Context) -> None:
        pop = ctx.population()
        if self.probes:
            if self.gives_way(pop):  # its plateau is behind
                self.probes = []
            else:
                self.step_probes(ctx)
            if not self.probes and self.edges:  # the edges go before the rest of the polish
                self.resume, self.polish = self.polish, None
            return
        if self.polish is not None and self.polish.stalled() and not self.gives_way(pop):
            if not self.polish.probed:
                self.polish.probed = self.probe_edges(pop, ctx)
                if self.probes:
                    return
            if self.polish.may_walk():
                self.polish.walk()
        if self.polish is None or self.polish.done() or self.gives_way(pop):
            self.polish = self.begin(pop, ctx)
            if self.polish is None:
                ctx.wait_for_change(2.0)
                return
        p, space = self.polish, ctx.space
        lo, hi = space.road_bounds()
        if not p.pending:
            p.pending = p.neighbours(lo, hi)
            if space.road_within_energy(p.x):  # a repair keeps them all
                p.pending = [y for y in p.pending if space.road_within_energy(y)]
            if not p.pending:
                p.steps = p.steps / 2
                return
        chunk = p.pending[:CHUNK]
        results = ctx.evaluate([space.from_road(y) for y in chunk])
        p.pending = p.pending[CHUNK:]  # once asked: a store silent too long raises, and the
        # agent's loop retries the step, which would have skipped the chunk (a review's finding)
        p.spent += len(chunk)
        p.spent_all += len(chunk)
        keys = [_key(m) for m in results]
        j = _pick(keys, (p.value, p.total), p.walking)
        if j is not None and results[j] is not None:
            if keys[j][0] < p.value - 1e-9:
                p.walking = False  # an improvement: back to the whole poll
            delta = chunk[j][:GENES] - p.x[:GENES]
            moved = np.flatnonzero(np.abs(delta) > 1e-9)
            p.x, (p.value, p.total), p.pending = space.to_road(results[j].params), keys[j], []
            p.at = results[j]
            p.last = _direction(delta)
            p.steps[moved] = np.minimum(2 * p.steps[moved], 2 * p.first[moved])
            p.spent = 0  # a polish ends MAX_EVALS evaluations after its last move
            self.polished.add(results[j])
        elif not p.pending:  # the whole poll failed
            p.scan_due = p.scanned_at is None or not np.array_equal(p.scanned_at, p.x)
            p.steps = p.steps / 2
            p.steps[2:] = np.where(p.steps[2:] >= 1.0, np.floor(p.steps[2:]), p.steps[2:])
