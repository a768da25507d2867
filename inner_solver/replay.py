"""Turn a solver route (node indices) into the reported route, in exact (float) arithmetic.

The earliest schedule: fly as soon as possible; wait (for free) only where a landing
window opens later. Rides arrive when the UGV does.
"""

from __future__ import annotations

import itertools
import math

from inner_solver.evaluation import RouteNode
from inner_solver.plan import Plan
from inner_solver.uav_model import STATIONS, Kind, UAVModel
from inner_solver.ugv import UGVTimeline
from scenarios.model import Scenario


def replay(
    scenario: Scenario, plan: Plan, ugv: UGVTimeline, model: UAVModel, route: list[int]
) -> list[RouteNode]:
    uav = scenario.uav
    t_rech = uav.recharge_time_s
    arrive_at = {3: ugv.arrive1_s, 4: ugv.arrive2_s}
    start_id = f"depot{plan.depot}"
    x0, y0 = (float(c) for c in model.xy[route[0]])
    out = [_node("depot", start_id, x0, y0, 0.0, 0.0, False, 0.0)]
    dep, used = 0.0, 0.0
    for u, v in itertools.pairwise(route):
        k = Kind(int(model.kind[v]))
        x, y = (float(c) for c in model.xy[v])
        if model.ride[u, v]:
            t = ugv.end_s if k == Kind.END else arrive_at[int(model.station[v])]
            kind = "depot" if k == Kind.END else STATIONS[int(model.station[v])]
            node_id = start_id if k == Kind.END else kind
            out.append(_node(kind, node_id, x, y, t, t, True, 0.0))
            dep, used = t, 0.0
            continue
        ux, uy = model.xy[u]
        dist_km = math.hypot(x - ux, y - uy)
        used = (0.0 if model.recharge[u] else used) + dist_km * uav.energy_kj_per_km
        arr = dep + dist_km * 1000 / uav.speed_mps
        if k == Kind.TARGET:
            node = _node("target", model.target_ids[v - 2], x, y, arr, arr, False, used)
            dep = arr
        elif k == Kind.END:
            node = _node("depot", start_id, x, y, arr, arr, False, used)
        elif k == Kind.STOP:
            st = int(model.station[v])
            land = max(arr, arrive_at[st])
            node = _node(STATIONS[st], STATIONS[st], x, y, land, land + t_rech, False, used)
            dep = land + t_rech
        elif k == Kind.DEPOT:
            name = STATIONS[int(model.station[v])]
            node = _node("depot", name, x, y, arr, arr + t_rech, False, used)
            dep = arr + t_rech
        else:  # a ride node reached by flying is not an arc of the model
            raise ValueError(f"route flies into ride node {v}")
        out.append(node)
    return out


def _node(kind, node_id, x, y, arr_s, dep_s, rode, used_kj) -> RouteNode:
    return RouteNode(
        kind=kind,
        id=node_id,
        x_km=x,  # not rounded: the checker recomputes each leg from these, to 1e-6 min
        y_km=y,
        arrive_min=arr_s / 60.0,
        depart_min=dep_s / 60.0,
        rode=rode,
        energy_used_kj=used_kj,
    )
