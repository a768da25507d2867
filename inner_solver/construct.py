"""A warm start for the UAV route: recharge skeletons filled by cheapest insertion.

Plain cheapest insertion plus guided local search stalls on these plans at many
dropped targets: the routes need two or three recharges inserted at once, a move
local search does not make. So before OR-Tools runs, list the recharge sequences
(skeletons) that fit in time and energy, rank them by how many targets their
sorties could reach and how early they end, fill the best few with targets by
cheapest insertion, and hand the best filled route to the solver.

Everything here works on the same integer matrices as the solver, so a route it
builds is a valid initial assignment.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from inner_solver.uav_model import END, START, Kind, UAVModel

MAX_LANDINGS = 5
MAX_FILLS = 24
EXTRA_FILLS_AFTER_COMPLETE = 6
_LANDING = (int(Kind.DEPOT), int(Kind.STOP))


@dataclass(frozen=True)
class Skeleton:
    """Nodes in visiting order, START to END (distinct copies), and a lower bound on T_UAV."""

    reps: tuple[int, ...]
    end_time: int
    missing: int  # targets that no sortie of this skeleton can reach within one charge


@dataclass(frozen=True)
class Filled:
    route: list[int]
    dropped: int
    end_time: int


def warm_start(model: UAVModel, max_fills: int = MAX_FILLS) -> Filled | None:
    """The best filled skeleton: fewest dropped targets, then earliest end."""
    best: Filled | None = None
    complete_seen = 0
    for sk in enumerate_skeletons(model)[:max_fills]:
        filled = fill(model, list(sk.reps))
        if filled is None:
            continue
        if best is None or (filled.dropped, filled.end_time) < (best.dropped, best.end_time):
            best = filled
        if filled.dropped == 0:
            complete_seen += 1
            if complete_seen > EXTRA_FILLS_AFTER_COMPLETE:
                break
    return best


def enumerate_skeletons(model: UAVModel) -> list[Skeleton]:
    """Every recharge sequence with up to MAX_LANDINGS landings that fits in time and energy.

    Sorted by (targets out of one-charge reach, end time, length). Landings at a stop are
    only possible inside its window, so the DFS prunes by time as it goes.
    """
    ml = model.lists
    reps: dict[int, int] = {}
    ride_node: dict[int, int] = {}
    for i in range(model.n):
        st = int(model.station[i])
        if ml.kind[i] in _LANDING:
            reps.setdefault(st, i)
        elif ml.kind[i] == Kind.RIDE:
            ride_node[st] = i
    cap, tmat, fe, lo, hi = model.capacity, ml.tmat, ml.fe, ml.lo, ml.hi
    targets = np.flatnonzero(model.kind == Kind.TARGET)
    all_mask = (1 << len(targets)) - 1
    points = [START, END, *reps.values(), *ride_node.values()]
    fe_np = model.fly_energy
    reach: dict[tuple[int, int], int] = {}
    for u in points:
        ok_u = fe_np[u, targets]
        for v in points:
            bits = np.flatnonzero(ok_u + fe_np[targets, v] <= cap).tolist()
            reach[(u, v)] = sum(1 << k for k in bits)
    out: list[Skeleton] = []
    stop1_ride2 = ride_node.get(4)

    rep_of = {i: reps[int(model.station[i])] for i in range(model.n) if ml.kind[i] in _LANDING}

    def finish(seq: list[int], node: int, start: int, mask: int) -> None:
        if ml.kind[node] == Kind.STOP:
            # Ride home (T_UAV is this landing), or fly a last sortie home: fill() may turn the
            # ride into a flight, so the targets that sortie reaches count as reachable.
            home = reach[(rep_of[node], END)]
            out.append(Skeleton((*seq, END), start, (all_mask & ~(mask | home)).bit_count()))
            return
        if ml.kind[node] == Kind.RIDE and len(targets) > 0:
            return  # aboard with nothing flown since: riding home here gains nothing
        arr = start + tmat[node][END]
        if fe[node][END] <= cap and arr <= model.horizon:
            missing = (all_mask & ~(mask | reach[(rep_of.get(node, node), END)])).bit_count()
            out.append(Skeleton((*seq, END), arr, missing))

    def dfs(seq: list[int], node: int, start: int, landings: int, used: dict, mask: int) -> None:
        finish(seq, node, start, mask)
        if landings >= MAX_LANDINGS:
            return
        for s, first in reps.items():
            j = used.get(s, 0)
            r = first + j  # the next unused copy: copies share the station's geometry
            if j >= model.copies or fe[node][r] > cap:
                continue
            arr = start + tmat[node][r]
            if arr > hi[r]:
                continue
            used[s] = used.get(s, 0) + 1
            seq.append(r)
            hop = reach[(rep_of.get(node, node), first)]
            dfs(seq, r, max(arr, lo[r]), landings + 1, used, mask | hop)
            seq.pop()
            used[s] -= 1
        if stop1_ride2 is not None and ml.kind[node] == Kind.STOP and model.station[node] == 3:
            arr = start + tmat[node][stop1_ride2]
            if arr <= hi[stop1_ride2]:
                seq.append(stop1_ride2)
                dfs(seq, stop1_ride2, max(arr, lo[stop1_ride2]), landings, used, mask)
                seq.pop()

    dfs([START], START, 0, 0, {}, 0)
    for r in ride_node.values():
        dfs([START, r], r, lo[r], 0, {}, 0)
    out.sort(key=lambda k: (k.missing, k.end_time, len(k.reps)))
    return out


def schedule(model: UAVModel, route: list[int]) -> tuple[list[int], list[int]]:
    """Earliest start times, and how much later each node could be reached (its arrival)."""
    ml = model.lists
    n = len(route)
    start = [0] * n
    arrive = [0] * n
    for i in range(1, n):
        a = start[i - 1] + ml.tmat[route[i - 1]][route[i]]
        arrive[i] = a
        start[i] = max(a, ml.lo[route[i]])
    room = [0] * n
    nxt = 1 << 60
    for i in range(n - 1, -1, -1):
        room[i] = (start[i] - arrive[i]) + min(ml.hi[route[i]] - start[i], nxt)
        nxt = room[i]
    return start, room


def route_feasible(model: UAVModel, route: list[int]) -> bool:
    """Integer feasibility of a whole route: arcs, windows and energy per charge."""
    ml = model.lists
    if route[0] != START or route[-1] != END:
        return False
    _, room = schedule(model, route)
    if min(room) < 0:
        return False
    used = 0
    for u, v in itertools.pairwise(route):
        if not ml.allowed[u][v]:
            return False
        if ml.ride[u][v]:
            used = 0
            continue
        used = (0 if ml.recharge[u] else used) + ml.fe[u][v]
        if used > model.capacity:
            return False
    return True


def fill(model: UAVModel, route: list[int]) -> Filled | None:
    """Cheapest insertion of the targets into a skeleton's sorties, within energy and windows."""
    if not route_feasible(model, route):
        return None
    ml = model.lists
    fe, tmat = model.fly_energy, model.tmat
    pending = np.flatnonzero(model.kind == Kind.TARGET)
    while len(pending):
        _, room = schedule(model, route)
        u = np.array(route[:-1])
        v = np.array(route[1:])
        # Energy each leg's sortie has used when it reaches its closing recharge node (or END).
        sortie_energy = [0] * len(u)
        acc, first = 0, 0
        for p in range(len(route) - 1):
            a, b = route[p], route[p + 1]
            acc += 0 if ml.ride[a][b] else ml.fe[a][b]
            if ml.recharge[b] or b == END:
                sortie_energy[first : p + 1] = [acc] * (p + 1 - first)
                acc, first = 0, p + 1
        t = pending[:, None]
        # A ride flies no energy; a target inserted into the ride home makes it a last sortie
        # flown from the stop (every other ride is a ride into a ride node: no target fits there).
        leg_e = np.where(model.ride[u, v], 0, fe[u, v])
        add_e = fe[u[None, :], t] + fe[t, v[None, :]] - leg_e[None, :]
        add_t = tmat[u[None, :], t] + tmat[t, v[None, :]] - tmat[u, v][None, :]
        ok = (
            (~model.ride[u, v] | (v == END))[None, :]
            & model.allowed[u[None, :], t]
            & model.allowed[t, v[None, :]]
            & (np.array(sortie_energy)[None, :] + add_e <= model.capacity)
            & (add_t <= np.array(room[1:])[None, :])
        )
        if not ok.any():
            break
        cost = np.where(ok, add_t, np.iinfo(np.int64).max)
        k, p = np.unravel_index(int(np.argmin(cost)), cost.shape)
        route.insert(int(p) + 1, int(pending[k]))
        pending = np.delete(pending, k)
    start, _ = schedule(model, route)
    return Filled(route=route, dropped=len(pending), end_time=start[-1])
