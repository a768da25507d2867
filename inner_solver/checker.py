"""An independent check of a reported UAV route, from the scenario's geometry alone.

It shares no code with the model, the construction or the replay: it recomputes
every leg's distance, time and energy from the reported coordinates and checks
energy per charge, landing windows, take-offs before the UGV leaves, rides, times that
never run backwards, and coverage. A route that fails is never trusted: the evaluation
is marked infeasible with the reasons.
"""

from __future__ import annotations

import math

from inner_solver.evaluation import RouteNode
from inner_solver.plan import Plan
from inner_solver.ugv import UGVTimeline
from scenarios.model import Scenario
from scenarios.targets import TargetSpec

EPS_MIN = 1e-6
EPS_KJ = 1e-6
EPS_KM = 1e-5


def check_route(
    scenario: Scenario,
    plan: Plan,
    ugv: UGVTimeline,
    targets: list[TargetSpec],
    route: list[RouteNode],
    t_uav_min: float,
    dropped: list[str],
) -> list[str]:
    """Reasons the route is wrong (empty when it is right), coverage against ``dropped`` too."""
    uav = scenario.uav
    net = scenario.network
    cap = uav.capacity_kj
    t_rech = uav.recharge_time_s / 60.0
    speed_km_min = uav.speed_mps * 60 / 1000
    end_min = ugv.end_s / 60
    stop_xy = {"stop1": plan.stop1_xy, "stop2": plan.stop2_xy}
    window = {
        "stop1": (ugv.arrive1_s / 60, ugv.window_end1_s / 60, ugv.leave1_s / 60),
        "stop2": (ugv.arrive2_s / 60, ugv.window_end2_s / 60, ugv.leave2_s / 60),
    }
    depot_xy = {f"depot{d}": net.xy(net.depot_pos(d)) for d in (1, 2, 3)}
    target_xy = {t.id: (t.x_km, t.y_km) for t in targets}
    itinerary = {
        "start": (0, 0.0),
        "stop1": (1, window["stop1"][0]),
        "stop2": (2, window["stop2"][0]),
    }
    start_id = f"depot{plan.depot}"
    errs: list[str] = []

    def at(node: RouteNode, xy: tuple[float, float]) -> bool:
        return math.hypot(node.x_km - xy[0], node.y_km - xy[1]) <= EPS_KM

    if len(route) < 2:
        return ["route has fewer than two nodes"]
    first, last = route[0], route[-1]
    if first.id != start_id or not at(first, depot_xy[start_id]) or abs(first.arrive_min) > EPS_MIN:
        errs.append(f"route does not start at {start_id} at t = 0")
    if first.depart_min < -EPS_MIN:
        errs.append(f"route leaves {start_id} at {first.depart_min:.3f}, before t = 0")
    if last.kind != "depot" or last.id != start_id or not at(last, depot_xy[start_id]):
        errs.append(f"route does not end at {start_id}")
    used = 0.0
    visited: list[str] = []
    landings: list[float] = []
    for i in range(1, len(route)):
        a, b = route[i - 1], route[i]
        where = f"leg {i} ({a.id} -> {b.id})"
        if b.depart_min < b.arrive_min - EPS_MIN:
            errs.append(
                f"{where}: leaves {b.id} at {b.depart_min:.3f}, before it arrives ({b.arrive_min:.3f})"
            )
        if b.arrive_min > end_min + EPS_MIN:
            errs.append(f"{where}: arrives at {b.arrive_min:.2f} min after the UGV's end {end_min:.2f}")
        if b.rode:
            src = "start" if i == 1 else a.kind
            if src not in itinerary or (src != "start" and not (a.kind.startswith("stop"))):
                errs.append(f"{where}: a ride must begin at the start or at a stop")
                continue
            dst = (3, end_min) if i == len(route) - 1 else itinerary.get(b.kind)
            if dst is None or dst[0] <= itinerary[src][0]:
                errs.append(f"{where}: a ride must go to a later point of the UGV's itinerary")
                continue
            if abs(b.arrive_min - dst[1]) > EPS_MIN:
                errs.append(f"{where}: ride arrives at {b.arrive_min:.3f}, the UGV at {dst[1]:.3f}")
            if src != "start" and a.depart_min > window[src][2] + EPS_MIN:
                errs.append(f"{where}: ride begins after the UGV left {src}")
            if abs(b.energy_used_kj) > EPS_KJ:
                errs.append(f"{where}: energy after a ride must be 0, reported {b.energy_used_kj}")
            used = 0.0
            continue
        if a.kind in window and a.depart_min > window[a.kind][2] + EPS_MIN:
            errs.append(
                f"{where}: takes off from {a.kind} at {a.depart_min:.3f}, after the UGV left "
                f"({window[a.kind][2]:.3f})"
            )
        dist = math.hypot(b.x_km - a.x_km, b.y_km - a.y_km)
        recharged = (
            i == 1 or a.rode or (a.kind != "target" and a.depart_min - a.arrive_min >= t_rech - EPS_MIN)
        )
        used = (0.0 if recharged else used) + dist * uav.energy_kj_per_km
        if used > cap + EPS_KJ:
            errs.append(f"{where}: {used:.1f} kJ since the last recharge exceeds {cap:.1f} kJ")
        if abs(used - b.energy_used_kj) > 1e-3:
            errs.append(f"{where}: reports {b.energy_used_kj:.3f} kJ used, the legs give {used:.3f}")
        earliest = a.depart_min + dist / speed_km_min
        if b.arrive_min < earliest - EPS_MIN:
            errs.append(f"{where}: arrives {b.arrive_min:.3f} before it could ({earliest:.3f})")
        if b.kind == "target":
            if b.id not in target_xy or not at(b, target_xy[b.id]):
                errs.append(f"{where}: {b.id} is not a target at ({b.x_km}, {b.y_km})")
            visited.append(b.id)
        elif b.kind in stop_xy:
            lo, hi, _ = window[b.kind]
            if not at(b, stop_xy[b.kind]):
                errs.append(f"{where}: lands away from {b.kind}")
            if not lo - EPS_MIN <= b.arrive_min <= hi + EPS_MIN:
                errs.append(
                    f"{where}: lands at {b.arrive_min:.2f}, outside {b.kind}'s window [{lo:.2f}, {hi:.2f}]"
                )
            if b.depart_min < b.arrive_min + t_rech - EPS_MIN:
                errs.append(f"{where}: leaves {b.kind} before its recharge is done")
            landings.append(b.arrive_min)
        elif b.kind == "depot":
            if b.id not in depot_xy or not at(b, depot_xy[b.id]):
                errs.append(f"{where}: {b.id} is not a depot at ({b.x_km}, {b.y_km})")
            if i < len(route) - 1 and b.depart_min < b.arrive_min + t_rech - EPS_MIN:
                errs.append(f"{where}: leaves {b.id} before its recharge is done")
            landings.append(b.arrive_min)
    dup = sorted({t for t in visited if visited.count(t) > 1})
    if dup:
        errs.append(f"targets visited twice: {', '.join(dup)}")
    uncovered = sorted(set(target_xy) - set(ugv.covered) - set(visited))
    if uncovered != sorted(dropped):
        errs.append(f"targets covered by nobody {uncovered} differ from those reported dropped")
    expected = max(landings, default=0.0)
    if abs(expected - t_uav_min) > EPS_MIN:
        errs.append(f"T_UAV reported {t_uav_min:.3f} min, last landing at {expected:.3f}")
    return errs
