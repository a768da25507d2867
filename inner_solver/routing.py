"""The OR-Tools routing solve of one UAVModel, warm-started from the construction."""

from __future__ import annotations

from dataclasses import dataclass

from ortools.constraint_solver import pywrapcp, routing_enums_pb2

from inner_solver.construct import route_feasible, warm_start
from inner_solver.uav_model import END, START, Kind, UAVModel
from scenarios.model import SolverSettings

SPAN_WEIGHT = 10
SAFETY_TIME_LIMIT_S = 60.0
"""Deterministic mode stops on its budget; this wall-time cap only guards against a runaway."""


@dataclass(frozen=True)
class SolveResult:
    route: list[int]  # node indices, START ... END
    warm_route: list[int] | None
    warm_dropped: int | None
    status: str
    hit_safety_limit: bool


def solve(model: UAVModel, settings: SolverSettings) -> SolveResult:
    """Minimise T_UAV (the end node's time) plus a large penalty per dropped target."""
    tmat = model.time_matrix()
    warm = warm_start(model) if settings.warm_start else None
    manager = pywrapcp.RoutingIndexManager(model.n, 1, [START], [END])
    routing = pywrapcp.RoutingModel(manager)
    # node == index for every node but END, which the manager maps to the last index.
    to_index = [manager.NodeToIndex(i) if i != END else routing.End(0) for i in range(model.n)]

    time_cb = routing.RegisterTransitMatrix(tmat.tolist())
    energy_cb = routing.RegisterTransitMatrix(model.energy_matrix().tolist())
    routing.SetArcCostEvaluatorOfAllVehicles(time_cb)
    routing.AddDimension(time_cb, model.horizon, model.horizon, True, "time")
    routing.AddDimension(energy_cb, model.capacity, model.capacity, True, "energy")
    time_dim = routing.GetDimensionOrDie("time")
    energy_dim = routing.GetDimensionOrDie("energy")
    # T_UAV dominates; the arc costs (travel time) remain to guide guided local search.
    time_dim.SetSpanCostCoefficientForAllVehicles(SPAN_WEIGHT)

    penalty = 100 * SPAN_WEIGHT * (model.horizon + 1)
    for i in range(model.n):
        if i in (START, END):
            continue
        idx = to_index[i]
        time_dim.CumulVar(idx).SetRange(int(model.lo[i]), int(model.hi[i]))
        if model.recharge[i]:
            energy_dim.CumulVar(idx).SetRange(model.capacity, model.capacity)
            routing.AddDisjunction([idx], 0)
        else:
            routing.AddDisjunction([idx], penalty)
        # NextVar(i) == i is how an optional node is left out: never ban it.
        banned = [to_index[j] for j in range(model.n) if not model.allowed[i, j] and j not in (START, i)]
        if banned:
            routing.NextVar(idx).RemoveValues(banned)
    time_dim.CumulVar(routing.End(0)).SetRange(0, model.horizon)
    banned = [to_index[j] for j in range(model.n) if not model.allowed[START, j] and j != START]
    if banned:
        routing.NextVar(routing.Start(0)).RemoveValues(banned)
    routing.AddVariableMinimizedByFinalizer(time_dim.CumulVar(routing.End(0)))

    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = getattr(routing_enums_pb2.FirstSolutionStrategy, settings.first_solution)
    params.local_search_metaheuristic = getattr(
        routing_enums_pb2.LocalSearchMetaheuristic, settings.metaheuristic
    )
    if settings.mode == "deterministic":
        params.solution_limit = max(1, settings.budget)
        params.time_limit.FromMilliseconds(int(SAFETY_TIME_LIMIT_S * 1000))
    else:
        params.time_limit.FromMilliseconds(max(1, int(settings.time_limit_s * 1000)))

    assignment = None
    initial = None
    if warm is not None and route_feasible(model, warm.route):
        initial = routing.ReadAssignmentFromRoutes([[to_index[i] for i in warm.route[1:-1]]], True)
    if initial is not None:
        assignment = routing.SolveFromAssignmentWithParameters(initial, params)
    if assignment is None:
        assignment = routing.SolveWithParameters(params)
    status = routing.status()
    if assignment is None:
        route = warm.route if warm is not None else [START, END]
    else:
        route = [START]
        idx = assignment.Value(routing.NextVar(routing.Start(0)))
        while not routing.IsEnd(idx):
            route.append(manager.IndexToNode(idx))
            idx = assignment.Value(routing.NextVar(idx))
        route.append(END)
    route = remove_useless_recharges(model, route)
    wall = routing.solver().WallTime() / 1000.0
    return SolveResult(
        route=route,
        warm_route=None if warm is None else list(warm.route),
        warm_dropped=None if warm is None else warm.dropped,
        status=str(status),
        hit_safety_limit=settings.mode == "deterministic" and wall >= SAFETY_TIME_LIMIT_S * 0.99,
    )


def remove_useless_recharges(model: UAVModel, route: list[int]) -> list[int]:
    """Drop recharge landings whose removal keeps the route feasible and does not end it later."""
    from inner_solver.construct import schedule

    best = list(route)
    end = schedule(model, best)[0][-1]
    changed = True
    while changed:
        changed = False
        for i in range(1, len(best) - 1):
            if model.kind[best[i]] not in (Kind.DEPOT, Kind.STOP):
                continue
            cand = best[:i] + best[i + 1 :]
            if not route_feasible(model, cand):
                continue
            cand_end = schedule(model, cand)[0][-1]
            if cand_end <= end:
                best, end, changed = cand, cand_end, True
                break
    return best
