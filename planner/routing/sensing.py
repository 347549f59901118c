"""Solving the sensing VRPP: the solver chosen by name from one table.

:data:`SOLVERS` maps each ``[routing.sensing] solver`` name of ``hazmodel/routing.py``
to its :class:`~planner.routing.sensing_instance.SensingSolver` (checked at import: the
same names on both sides). Before the table, :func:`choose_solver` gives a small
instance (``exact_max_sites``) to the exact solve. :func:`solve_sensing` is pure: the
same problem, settings and seed give the same plan in any process.
"""

from __future__ import annotations

from hazmodel.routing import SENSING_SOLVERS, SensingSettings
from planner.errors import RoutingError
from planner.routing.problems import Plan, Route, SensingProblem
from planner.routing.sensing_exact import ExactSensing, exact_applies
from planner.routing.sensing_ils import TeamOrienteering
from planner.routing.sensing_instance import SensingInstance, SensingSolver, sensing_instance
from planner.routing.sensing_pyvrp import PyVRPSearch
from planner.routing.sensing_sisr import StringRemovals
from planner.routing.starts import Seeded

#: the sensing solvers by the name the scenario gives them
SOLVERS: dict[str, SensingSolver] = {
    "sisr": StringRemovals(), "ils": TeamOrienteering(), "pyvrp": PyVRPSearch()}
EXACT: SensingSolver = ExactSensing()

if set(SOLVERS) != set(SENSING_SOLVERS):
    raise RoutingError(f"the sensing solvers {sorted(SOLVERS)} are not the scenario's "
                       f"{sorted(SENSING_SOLVERS)} (hazmodel/routing.py)")


def choose_solver(instance: SensingInstance, settings: SensingSettings) -> SensingSolver:
    """The exact solve where it applies, else the solver the settings name."""
    if exact_applies(instance, settings):
        return EXACT
    return SOLVERS[settings.solver]


def solve_sensing(problem: SensingProblem, solve: Seeded[SensingSettings],
                  round_index: int = 0) -> Plan:
    """Solve the sensing VRPP with ``solve``'s solver and seed. Pure: same input, same plan."""
    instance = sensing_instance(problem, round_index)
    if instance is None:
        empty = tuple(Route(v, (), 0.0) for v in problem.vehicles)
        return Plan("sensing", empty, 0.0, True, round_index)
    return choose_solver(instance, solve.settings).solve(instance, solve.settings, solve.seed)


def warm_up(settings: SensingSettings) -> None:
    """Compile the chosen solver's numba search now (or load it from numba's cache), so
    that round 1 does not wait for the compiler; PyVRP's search needs nothing."""
    if settings.solver == "sisr":
        from planner.routing.sisr import warm_up as compile_search
    elif settings.solver == "ils":
        from planner.routing.ils import warm_up as compile_search
    else:
        return
    compile_search()
