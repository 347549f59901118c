"""The sensing VRPP as a PyVRP instance, and the protocol every sensing solver follows.

:func:`sensing_instance` offers the sites worth sensing that a UAV can reach and return
from within its range, in PyVRP's integer units (``planner/routing/pyvrp_data.py``);
:meth:`SensingInstance.decode` turns a PyVRP solution back into a checked
:class:`~planner.routing.problems.Plan`. A :class:`SensingSolver` solves an instance under
its own settings model (``hazmodel/routing.py``) from a seed; ``planner/routing/sensing.py``
chooses one by the settings' ``solver``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from pyvrp import Client, Depot, Location, ProblemData, VehicleType
from pyvrp import Solution as PyVRPSolution

from hazmodel.routing import SensingSettings
from planner.routing.problems import Plan, Route, SensingProblem
from planner.routing.pyvrp_data import (
    DIST_SCALE,
    client_prizes,
    prize_units,
    route_length,
    sub_distances,
)


@dataclass(frozen=True)
class SensingInstance:
    """A sensing VRPP in PyVRP's terms: client ``i`` is site ``offered[i]`` (node ``i + 1``
    of ``dist``, node 0 the depot); ``max_distance`` is the range in PyVRP's units."""

    problem: SensingProblem
    data: ProblemData
    offered: np.ndarray
    dist: np.ndarray
    max_distance: int
    round_index: int = 0

    @property
    def vehicles(self) -> int:
        return len(self.problem.vehicles)

    def client_routes(self, sol: PyVRPSolution) -> list[list[int]]:
        """The clients (0-based) of each route of ``sol``, one list per vehicle."""
        routes = [[a.idx for a in r if a.is_client()] for r in sol.routes()]
        return routes + [[] for _ in range(self.vehicles - len(routes))]

    def decode(self, sol: PyVRPSolution) -> Plan:
        """The plan of ``sol``: feasible if PyVRP says so and every route is within range."""
        problem = self.problem
        routes = [[int(self.offered[a.idx]) for a in r if a.is_client()] for r in sol.routes()]
        routes += [[] for _ in range(len(problem.vehicles) - len(routes))]
        out = tuple(
            Route(v, tuple(seq), route_length(problem, seq))
            for v, seq in zip(problem.vehicles, routes)
        )
        collected = sum(float(problem.values[s]) for r in out for s in r.sites)
        km = sum(r.distance_km for r in out)
        feasible = bool(sol.is_feasible()) and all(
            r.distance_km <= problem.max_distance_km + 1e-9 for r in out
        )
        return Plan("sensing", out, collected - problem.cost_per_km * km, feasible,
                    self.round_index)


def sensing_instance(problem: SensingProblem, round_index: int = 0) -> SensingInstance | None:
    """The sensing VRPP in PyVRP's terms, or None when no site is worth offering."""
    offered = np.flatnonzero(problem.values > 0)
    depot = np.asarray(problem.depot_km, dtype=float)
    pts = problem.positions_km[offered]
    # drop sites no vehicle can reach and return from within the range
    if problem.travel is None:
        reach = 2 * np.sqrt(((pts - depot) ** 2).sum(axis=1)) <= problem.max_distance_km
    else:  # out and back around the no-go zones
        km = problem.travel.km
        reach = km[0, offered + 1] + km[offered + 1, 0] <= problem.max_distance_km
    offered, pts = offered[reach], pts[reach]
    if not offered.size:
        return None
    all_pts = np.vstack([depot, pts])
    dist = sub_distances(problem, offered)
    clients = [
        Client(location=i + 1, prize=prize_units(problem.values[s], problem.cost_per_km),
               required=False)
        for i, s in enumerate(offered)
    ]
    max_dist = int(math.floor(problem.max_distance_km * DIST_SCALE + 1e-9))
    data = ProblemData(
        locations=[Location(float(x), float(y)) for x, y in all_pts], clients=clients,
        depots=[Depot(location=0)],
        vehicle_types=[VehicleType(num_available=len(problem.vehicles), max_distance=max_dist)],
        distance_matrices=[dist], duration_matrices=[np.zeros_like(dist)],
    )
    return SensingInstance(problem, data, offered, dist, max_dist, round_index)


def sensing_arrays(data: ProblemData) -> tuple[np.ndarray, np.ndarray, int]:
    """A sensing instance's integer distances (node 0 the depot), its clients' prizes and
    the range, as the exact solve and the team-orienteering search take them."""
    return (np.asarray(data.distance_matrix(0), dtype=np.int64), client_prizes(data),
            data.vehicle_type(0).max_distance)


class SensingSolver(Protocol):
    """A sensing search (``planner/routing/sensing.py`` holds the table of them)."""

    def solve(self, instance: SensingInstance, settings: SensingSettings, seed: int) -> Plan:
        """The plan of ``instance`` under ``settings`` (its own solver's model), searched
        from ``seed``: a pure function of the three."""
        ...
