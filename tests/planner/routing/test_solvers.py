"""The sensing solvers behind one protocol, chosen by name from one table
(planner/routing/sensing.py), and the seed each solve gets (planner/routing/starts.py)."""

import subprocess
import sys

import numpy as np
import pytest
from pydantic import ValidationError

from hazmodel.routing import (
    SENSING_SOLVERS,
    CleaningSettings,
    ILSSettings,
    PyVRPSettings,
    SISRSettings,
)
from planner.routing.problems import SensingProblem
from planner.routing.sensing import EXACT, SOLVERS, choose_solver, solve_sensing
from planner.routing.sensing_exact import ExactSensing
from planner.routing.sensing_ils import TeamOrienteering
from planner.routing.sensing_instance import sensing_instance
from planner.routing.sensing_pyvrp import PyVRPSearch
from planner.routing.sensing_sisr import StringRemovals
from planner.routing.starts import Seeded


def _problem(n: int, vehicles: int = 2, seed: int = 0) -> SensingProblem:
    rng = np.random.default_rng(seed)
    return SensingProblem(rng.uniform(-0.5, 0.5, (n, 2)), rng.uniform(0.05, 1.0, n),
                          tuple(f"uav{k}" for k in range(vehicles)), 1.5)


def test_the_table_holds_one_solver_per_scenario_name_each_with_the_protocols_method():
    """The names of the table are the scenario's solver names; each solver has ``solve``."""
    assert set(SOLVERS) == set(SENSING_SOLVERS) == {"sisr", "ils", "pyvrp"}
    assert isinstance(SOLVERS["sisr"], StringRemovals)
    assert isinstance(SOLVERS["ils"], TeamOrienteering)
    assert isinstance(SOLVERS["pyvrp"], PyVRPSearch)
    assert isinstance(EXACT, ExactSensing)
    for solver in (*SOLVERS.values(), EXACT):
        assert callable(solver.solve)


def test_a_name_the_table_lacks_stops_the_import_in_one_line():
    """A scenario solver without a solver in the table is refused when the table is
    imported (not at the first solve of a mission)."""
    code = ("import hazmodel.routing as r\n"
            "r.SENSING_SOLVERS['greedy'] = r.ILSSettings\n"
            "import planner.routing.sensing\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode != 0
    assert "RoutingError: the sensing solvers ['ils', 'pyvrp', 'sisr'] are not the " \
           "scenario's ['greedy', 'ils', 'pyvrp', 'sisr']" in done.stderr


def test_the_exact_solve_takes_small_instances_and_the_named_solver_the_rest():
    """One or two UAVs and at most ``exact_max_sites`` sites: the exact solve, for either
    solver; otherwise the solver the settings name."""
    small, large = sensing_instance(_problem(8)), sensing_instance(_problem(30))
    three = sensing_instance(_problem(8, vehicles=3))
    for settings in (SISRSettings(), ILSSettings(), PyVRPSettings()):
        assert choose_solver(small, settings) is EXACT
        assert choose_solver(large, settings) is SOLVERS[settings.solver]
        assert choose_solver(three, settings) is SOLVERS[settings.solver]
        never = settings.model_copy(update={"exact_max_sites": 0})
        assert choose_solver(small, never) is SOLVERS[settings.solver]


def test_each_solver_searches_from_the_solves_seed_and_repeats_its_plan(monkeypatch):
    """A solve is a function of (problem, settings, seed): each search starts from the
    solve's seed (start 0) or one derived from it (``start_seed``), the same seed gives
    the same plan, and the exact solve gives the same plan whatever the solver."""
    import planner.routing.ils as ils
    import planner.routing.sensing_pyvrp as sensing_pyvrp
    import planner.routing.sisr as sisr
    from planner.routing.starts import start_seed

    seeds = []
    real_ils, real_pyvrp = ils.solve_orienteering, sensing_pyvrp.iterated_local_search
    real_sisr = sisr.solve_strings

    def spy_sisr(*args):
        seeds.append(args[5])
        return real_sisr(*args)

    def spy_ils(*args):
        seeds.append(args[5])
        return real_ils(*args)

    def spy_pyvrp(*args):
        seeds.append(args[2])
        return real_pyvrp(*args)

    monkeypatch.setattr(sisr, "solve_strings", spy_sisr)
    monkeypatch.setattr(ils, "solve_orienteering", spy_ils)
    monkeypatch.setattr(sensing_pyvrp, "iterated_local_search", spy_pyvrp)
    problem = _problem(30, seed=4)
    # sisr: one search a start (a small instance's two: test_sisr.py)
    for settings in (SISRSettings(iterations=60, starts=2, small_starts=1),
                     ILSSettings(iterations=60, starts=2),
                     PyVRPSettings(iterations=60, starts=2)):
        seeds.clear()
        plans = [solve_sensing(problem, Seeded(settings, 11)) for _ in range(2)]
        assert plans[0] == plans[1] and plans[0].feasible
        assert sorted(seeds) == sorted([11, start_seed(11, 1)] * 2), settings.solver
    small = _problem(8, seed=4)
    assert solve_sensing(small, Seeded(ILSSettings(), 1)) == solve_sensing(
        small, Seeded(PyVRPSettings(), 2)) == solve_sensing(small, Seeded(SISRSettings(), 3))


def test_a_seeded_solve_changes_its_solvers_keys_validated_again():
    """``Seeded.updated`` (a strategy's own variant of the scenario's settings) keeps the
    seed and the solver, and refuses what the model refuses."""
    solve = Seeded(CleaningSettings(), 7)
    changed = solve.updated(mip_max_columns=1)
    assert changed == Seeded(CleaningSettings(mip_max_columns=1), 7)
    assert solve.settings.mip_max_columns == 1000
    with pytest.raises(ValidationError):
        solve.updated(mip_max_columns=0)
    with pytest.raises(ValidationError):
        Seeded(ILSSettings(), 1).updated(neighbours=3)
