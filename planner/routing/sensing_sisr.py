"""Ruin and recreate by string removals as a sensing solver (``[routing.sensing] solver =
"sisr"``, the default).

The search itself is ``planner/routing/sisr.py`` (compiled with numba); this solver gives
it the instance's integer arrays and reads :class:`~hazmodel.routing.SISRSettings`: the
iterations for the sites offered (``iterations``, or ``iterations_per_site``, at most
``max_iterations``), ``candidates`` (its ``neighbours``), ``mean_removed``, ``max_string``, ``empty_patience`` (0 = never) and
``starts``. With several starts, independent searches run from seeds derived from the
solve's (``planner/routing/starts.py``; on threads: the search runs without the GIL), and
the most profitable plan is kept (ties: the first start). Where the range binds on a large
instance (``bound_above_sites``, ``bound_unvisited``: the first plan leaves sites out),
the searches up to ``bound_starts`` follow from the next derived seeds with
``bound_share`` of the iterations (:meth:`~hazmodel.routing.SISRSettings.starts_for`),
the best plan kept (ties: the first).
"""

from __future__ import annotations

from pyvrp import Solution as PyVRPSolution

from hazmodel.routing import SISRSettings
from planner.routing.problems import Plan
from planner.routing.sensing_ils import best_of_starts, plan_profit
from planner.routing.sensing_instance import SensingInstance, sensing_arrays
from planner.routing.starts import start_seed


class StringRemovals:
    """:func:`planner.routing.sisr.solve_strings` on the sensing instance."""

    def solve(self, instance: SensingInstance, settings: SISRSettings, seed: int) -> Plan:
        # imported here: numba (about a second to import, and its compiled search) is
        # loaded by the processes that solve, not by every command that imports the planner
        from planner.routing.sisr import solve_strings

        dist, prizes, max_dist = sensing_arrays(instance.data)
        vehicles = instance.vehicles
        iterations = settings.iterations_for(len(prizes))

        def search(start: int, iterations: int = iterations) -> list[list[int]]:
            return solve_strings(dist, prizes, vehicles, max_dist, iterations,
                                 start_seed(seed, start), settings.candidates,
                                 settings.mean_removed, settings.max_string,
                                 settings.empty_patience or None)

        routes = best_of_starts(search, settings.starts, dist, prizes)
        visited = sum(len(r) for r in routes)
        starts = settings.starts_for(len(prizes), len(prizes) - visited)
        if starts > settings.starts:  # the range binds: more searches, the best kept
            added = settings.bound_iterations_for(len(prizes))
            more = best_of_starts(lambda j: search(settings.starts + j, added),
                                  starts - settings.starts, dist, prizes)
            if plan_profit(dist, prizes, more) > plan_profit(dist, prizes, routes):
                routes = more
        return instance.decode(PyVRPSolution(instance.data, [r for r in routes if r]))
