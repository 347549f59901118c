"""PyVRP's search as a sensing solver (``[routing.sensing] solver = "pyvrp"``).

It reads :class:`~hazmodel.routing.PyVRPSettings`: the search's parameters
(``neighbours``, ``history_length``, ``max_perturbations``, ``penalty_updates``), its
stop (``iterations``; ``empty_patience``, 0 = never), its first distance penalty
(``penalty_scale``, 0 = PyVRP's midpoint: :func:`initial_penalties`), ``drop_add`` (the
moves of ``planner/routing/drop_add.py`` on each search's best) and ``starts`` (the
plan of the best search kept: feasible first, then the objective; ties: the first).
"""

from __future__ import annotations

from pyvrp import ProblemData, SolveParams
from pyvrp import Solution as PyVRPSolution
from pyvrp.PenaltyManager import PenaltyParams
from pyvrp.stop import MaxIterations

from hazmodel.routing import PyVRPSettings
from planner.routing.drop_add import drop_add
from planner.routing.problems import Plan
from planner.routing.pyvrp_data import client_prizes
from planner.routing.pyvrp_search import iterated_local_search, search_params
from planner.routing.sensing_instance import SensingInstance
from planner.routing.starts import map_starts, start_seed


def sensing_params(settings: PyVRPSettings) -> SolveParams:
    """PyVRP's parameters of one sensing search."""
    return search_params(settings.neighbours, settings.history_length,
                         settings.max_perturbations, settings.penalty_updates)


def initial_penalties(data: ProblemData, scale: float, max_distance: int,
                      penalty: PenaltyParams | None = None,
                      ) -> tuple[list[float], float, float]:
    """The penalty manager's start for a range-limited VRPP: PyVRP's midpoint for load
    and duration, and for distance beyond the range ``scale`` times the largest prize per
    unit of the range (both in PyVRP's integer units).

    PyVRP's midpoint (50,000 per unit) is fixed, whatever the prizes: a few hundred
    times the prize per unit of range for BUCB's early rounds, tens of thousands of
    times for a baseline's 0-1 scores. Tied to the prizes, the search starts at the
    same balance between prize and excess distance on every instance (measured
    (by the settings benchmark of then, before issue 28): on 90 captured 50-site instances, one search of 400 iterations at
    scale 60, the scenarios' default, has the mean gap of two searches of 300 from
    PyVRP's start, the previous default).
    """
    loads, duration, _ = (penalty or PenaltyParams()).midpoint_penalties(data)
    top = max((c.prize for c in data.clients()), default=0)
    return loads, duration, scale * top / max(max_distance, 1)


class PyVRPSearch:
    """:func:`~planner.routing.pyvrp_search.iterated_local_search` on the sensing instance,
    each search's best finished by drop-add moves when they are on."""

    def solve(self, instance: SensingInstance, settings: PyVRPSettings, seed: int) -> Plan:
        data = instance.data
        params = sensing_params(settings)
        penalties = None
        if settings.penalty_scale > 0:
            penalties = initial_penalties(data, settings.penalty_scale, instance.max_distance,
                                          params.penalty)
        prizes = client_prizes(data) if settings.drop_add else None

        def finish(sol: PyVRPSolution) -> PyVRPSolution:
            if prizes is None or not sol.is_feasible():
                return sol
            better = drop_add(instance.dist, prizes, instance.client_routes(sol),
                              instance.max_distance)
            return sol if better is None else PyVRPSolution(data, [r for r in better if r])

        def search(start: int) -> PyVRPSolution:
            # a stop per search: PyVRP's stops keep state
            best = iterated_local_search(data, MaxIterations(settings.iterations),
                                         start_seed(seed, start), params, None,
                                         settings.empty_patience or None, penalties)
            return finish(best)

        if settings.starts == 1:
            return instance.decode(search(0))
        plans = [instance.decode(sol) for sol in map_starts(search, settings.starts)]
        return max(plans, key=lambda plan: (plan.feasible, plan.objective))  # first of ties
