"""Plans within each vehicle's pack (``hazmodel/battery.py``): :func:`sensing_within` and
:func:`trim_within`.

The VRPP solvers take one range for the whole fleet. A UAV's pack gives each vehicle its
own: the range its reported percent allows above the reserve, less the climb
(:meth:`hazmodel.battery.PackModel.range_km`, never more than ``D_m``). So the UAVs are
solved in groups of equal range (to 10 m, rounded down), the longest first, each group
on the sites the groups before it left. A route is then checked against the whole cost
of the sortie, its dwells included (:meth:`~hazmodel.battery.PackModel.fits`): a group
with a route that does not fit is solved again with that vehicle's range shortened by
the excess (up to :data:`RESOLVES` times), and a route that still does not fit loses
its last sites until it does (:func:`trim_within`, also the rovers' rule: the cleaning
VRPP has no range, so a rover's route is cut to its pack).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from hazmodel.battery import PackModel
from planner.routing.problems import Plan, Route

__all__ = ["RESOLVES", "group_ranges", "sensing_within", "trim_within"]

#: how many times a group is solved again with shortened ranges before routes are cut
RESOLVES = 4
_STEP_KM = 0.01  # ranges are grouped (and rounded down) to 10 m


def _floor(km: float) -> float:
    return max(0.0, math.floor(km / _STEP_KM + 1e-9) * _STEP_KM)


def group_ranges(ranges: Mapping[str, float],
                 vehicles: Sequence[str]) -> list[tuple[float, tuple[str, ...]]]:
    """The vehicles in groups of equal range, the longest first (ties in fleet order)."""
    groups: dict[float, list[str]] = {}
    for v in vehicles:
        groups.setdefault(ranges[v], []).append(v)
    return [(km, tuple(members)) for km, members in sorted(groups.items(), key=lambda g: -g[0])]


SolveGroup = Callable[[np.ndarray, tuple[str, ...], float], Plan]
RouteKm = Callable[[Sequence[int]], float]


def sensing_within(model: PackModel, pcts: Mapping[str, float], vehicles: Sequence[str],
                   values: np.ndarray, solve: SolveGroup, route_km: RouteKm,
                   cost_per_km: float, round_index: int) -> Plan:
    """The sensing plan of ``vehicles`` within their packs (``pcts``: each one's reported
    percent): ``solve(values, group, range_km)`` solves one group's VRPP, ``route_km``
    measures a route as planned."""
    ranges = {v: _floor(model.range_km(pcts[v])) for v in vehicles}
    for _ in range(RESOLVES):
        plan = _grouped(ranges, vehicles, values, solve, round_index)
        over = [(r.vehicle, model.sortie_s(r.distance_km, len(r.sites))
                 - model.budget_s(pcts[r.vehicle]))
                for r in plan.routes if not model.fits(pcts[r.vehicle], r.distance_km,
                                                       len(r.sites))]
        if not over:
            return plan
        for v, excess_s in over:
            ranges[v] = _floor(ranges[v] - excess_s * model.speed_mps / 1000.0 - _STEP_KM)
    return trim_within(model, pcts, plan, values, route_km, cost_per_km)


def _grouped(ranges: Mapping[str, float], vehicles: Sequence[str], values: np.ndarray,
             solve: SolveGroup, round_index: int) -> Plan:
    routes: dict[str, Route] = {}
    objective, feasible = 0.0, True
    left = np.array(values, dtype=float)
    for km, members in group_ranges(ranges, vehicles):
        if km <= 0 or not (left > 0).any():
            routes.update((v, Route(v, (), 0.0)) for v in members)
            continue
        plan = solve(left.copy(), members, km)
        for r in plan.routes:
            routes[r.vehicle] = r
            left[list(r.sites)] = 0.0
        objective += plan.objective
        feasible = feasible and plan.feasible
    return Plan("sensing", tuple(routes[v] for v in vehicles), objective, feasible, round_index)


def trim_within(model: PackModel, pcts: Mapping[str, float], plan: Plan, values: np.ndarray,
                route_km: RouteKm, cost_per_km: float) -> Plan:
    """``plan`` with every route cut to its vehicle's pack: its last visits dropped until
    the sortie fits (``values``: each site's visit value, the objective is taken again
    for what was cut: a visit's value, less the way saved at ``cost_per_km``)."""
    routes, objective = [], plan.objective
    for r in plan.routes:
        sites, loads = list(r.sites), list(r.loads)
        km = r.distance_km
        while sites and not model.fits(pcts.get(r.vehicle, 100.0), km, len(sites)):
            site = sites.pop()
            load = loads.pop() if loads else 1.0
            shorter = route_km(sites) if sites else 0.0
            objective -= float(values[site]) * load - cost_per_km * (km - shorter)
            km = shorter
        routes.append(r if len(sites) == len(r.sites)
                      else Route(r.vehicle, tuple(sites), km, tuple(loads)))
    return Plan(plan.phase, tuple(routes), objective, plan.feasible, plan.round)
