"""Ruin and recreate by string removals as a sensing solver (``[routing.sensing] solver =
"sisr"``, the default).

The search itself is ``planner/routing/sisr.py`` (compiled with numba); this solver gives
it the instance's integer arrays and reads :class:`~hazmodel.routing.SISRSettings`: the
iterations for the sites offered (``iterations``, or ``iterations_per_site``, at most
``max_iterations``), ``candidates`` (its ``neighbours``), ``mean_removed``, ``max_string``, ``empty_patience`` (0 = never) and
``starts``. With several starts, independent searches run from seeds derived from the
solve's (``planner/routing/starts.py``; on threads: the search runs without the GIL), and
the most profitable plan is kept (ties: the first start). On a small instance (at most
``small_max_sites`` sites offered) each start is ``small_starts`` searches, and each
search's plan is polished (``planner/routing/polish.py``) with at most
``polish_max_sites`` offered. Where the range binds on a large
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
        sites = len(prizes)
        iterations = settings.iterations_for(sites)
        polish = sites <= settings.polish_max_sites

        def search(start: int, iterations: int = iterations) -> list[list[int]]:
            return solve_strings(dist, prizes, vehicles, max_dist, iterations,
                                 start_seed(seed, start), settings.candidates,
                                 settings.mean_removed, settings.max_string,
                                 settings.empty_patience or None, polish)

        first = settings.starts * settings.searches_per_start(sites)  # small: more
        routes = best_of_starts(search, first, dist, prizes)
        visited = sum(len(r) for r in routes)
        starts = settings.starts_for(sites, sites - visited)
        if starts > settings.starts:  # the range binds: more searches, the best kept
            added = settings.bound_iterations_for(sites)
            more = best_of_starts(lambda j: search(first + j, added),
                                  starts - settings.starts, dist, prizes)
            if plan_profit(dist, prizes, more) > plan_profit(dist, prizes, routes):
                routes = more
        return instance.decode(PyVRPSolution(instance.data, [r for r in routes if r]))
