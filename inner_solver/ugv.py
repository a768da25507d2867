"""The UGV side of a plan: its timeline, energy and the road targets it covers."""

from __future__ import annotations

from dataclasses import dataclass

from inner_solver.plan import Plan
from scenarios.geometry import RoadPos
from scenarios.model import Scenario
from scenarios.targets import TargetSpec


@dataclass(frozen=True)
class UGVTimeline:
    """Seconds from the start. The UAV may land at stop i while t is in [arrive_i, window_end_i]."""

    start: RoadPos
    drive_km: float
    arrive1_s: float
    window_end1_s: float
    leave1_s: float
    arrive2_s: float
    window_end2_s: float
    leave2_s: float
    end_s: float  # T_UGV
    drive_s: float
    parked_s: float
    energy_j: float
    capacity_j: float
    covered: tuple[str, ...]  # ids of the road targets on the driven road

    @property
    def over_capacity_j(self) -> float:
        return max(0.0, self.energy_j - self.capacity_j)


def ugv_energy_j(scenario: Scenario, plan: Plan) -> float:
    """The UGV's energy for a plan, without the timeline or the road targets: the outer search
    screens its plans with it before asking the inner solver (a plan over the UGV's capacity is
    infeasible whatever the UAV does)."""
    net = scenario.network
    start = net.depot_pos(plan.depot)
    km = sum(
        net.distance_km(a, b) for a, b in ((start, plan.stop1), (plan.stop1, plan.stop2), (plan.stop2, start))
    )
    return _energy(scenario, plan, km)[2]


def _energy(scenario: Scenario, plan: Plan, drive_km: float) -> tuple[float, float, float]:
    """Driving seconds, parked seconds and energy (J): driving power x driving time plus parked
    power x (both waits and one recharge time at each stop)."""
    drive_s = drive_km * 1000 / scenario.ugv.speed_mps
    parked_s = (plan.wait1_min + plan.wait2_min) * 60 + 2 * scenario.uav.recharge_time_s
    return drive_s, parked_s, scenario.ugv.drive_power_w * drive_s + scenario.ugv.parked_power_w * parked_s


def ugv_timeline(scenario: Scenario, plan: Plan, targets: list[TargetSpec]) -> UGVTimeline:
    """Start depot -> stop 1 (wait) -> stop 2 (wait) -> start depot, on the roads.

    The UGV parks w_i plus one recharge time at stop i, whether or not the UAV lands,
    so a recharge that began at the end of the landing window is done before it leaves.
    """
    net = scenario.network
    v = scenario.ugv.speed_mps
    t_rech = scenario.uav.recharge_time_s
    start = net.depot_pos(plan.depot)
    legs = [(start, plan.stop1), (plan.stop1, plan.stop2), (plan.stop2, start)]
    d1, d2, d3 = (net.distance_km(a, b) for a, b in legs)
    a1 = d1 * 1000 / v
    e1 = a1 + plan.wait1_min * 60
    l1 = e1 + t_rech
    a2 = l1 + d2 * 1000 / v
    e2 = a2 + plan.wait2_min * 60
    l2 = e2 + t_rech
    end = l2 + d3 * 1000 / v
    drive_s, parked_s, energy = _energy(scenario, plan, d1 + d2 + d3)
    covered = tuple(
        t.id
        for t in targets
        if t.road is not None and any(net.on_path(a, b, t.road, tol_km=1e-4) for a, b in legs)
    )
    return UGVTimeline(
        start=start,
        drive_km=d1 + d2 + d3,
        arrive1_s=a1,
        window_end1_s=e1,
        leave1_s=l1,
        arrive2_s=a2,
        window_end2_s=e2,
        leave2_s=l2,
        end_s=end,
        drive_s=drive_s,
        parked_s=parked_s,
        energy_j=energy,
        capacity_j=scenario.ugv.capacity_mj * 1e6,
        covered=covered,
    )
