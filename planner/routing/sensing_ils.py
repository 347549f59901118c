"""The team-orienteering search as a sensing solver (``[routing.sensing] solver = "ils"``).

The search itself is ``planner/routing/ils.py`` (compiled with numba); this solver gives
it the instance's integer arrays and reads :class:`~hazmodel.routing.ILSSettings`:
``iterations``, ``restart_after``, ``empty_patience`` (0 = never) and ``starts``. With
several starts, independent searches run from seeds derived from the solve's
(``planner/routing/starts.py``; on threads: the search runs without the GIL), and the
most profitable plan is kept (ties: the first start).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from pyvrp import Solution as PyVRPSolution

from hazmodel.routing import ILSSettings
from planner.routing.problems import Plan
from planner.routing.sensing_instance import SensingInstance, sensing_arrays
from planner.routing.starts import map_starts, start_seed


def plan_profit(dist: np.ndarray, prizes: np.ndarray, routes: list[list[int]]) -> int:
    """Prizes visited less distance travelled, in PyVRP's units (clients 0-based)."""
    total = 0
    for route in routes:
        if route:
            seq = np.array([0, *(c + 1 for c in route), 0])
            total += int(prizes[route].sum()) - int(dist[seq[:-1], seq[1:]].sum())
    return total


def best_of_starts(search: Callable[[int], list[list[int]]], starts: int, dist: np.ndarray,
                   prizes: np.ndarray) -> list[list[int]]:
    """``search(0)``, or with several starts the most profitable of ``search(j)`` for
    ``j < starts`` (on threads, ``planner/routing/starts.py``; ties: the first)."""
    if starts == 1:
        return search(0)
    found = map_starts(search, starts)
    profits = [plan_profit(dist, prizes, r) for r in found]
    return found[profits.index(max(profits))]


class TeamOrienteering:
    """:func:`planner.routing.ils.solve_orienteering` on the sensing instance."""

    def solve(self, instance: SensingInstance, settings: ILSSettings, seed: int) -> Plan:
        # imported here: numba (about a second to import, and its compiled search) is
        # loaded by the processes that solve, not by every command that imports the planner
        from planner.routing.ils import solve_orienteering

        dist, prizes, max_dist = sensing_arrays(instance.data)
        vehicles = instance.vehicles

        def search(start: int) -> list[list[int]]:
            return solve_orienteering(dist, prizes, vehicles, max_dist, settings.iterations,
                                      start_seed(seed, start), settings.restart_after,
                                      settings.empty_patience or None)

        routes = best_of_starts(search, settings.starts, dist, prizes)
        return instance.decode(PyVRPSolution(instance.data, [r for r in routes if r]))
