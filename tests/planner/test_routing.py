"""The two VRPPs on PyVRP: constraints hold on solved plans, inputs are validated."""

import numpy as np
import pytest

from planner.errors import RoutingError
from planner.routing import (
    CleaningProblem,
    SensingProblem,
    SolverSettings,
    solve_cleaning,
    solve_sensing,
)

FAST = SolverSettings(iterations=300, seed=1)


def _route_km(pos, sites):
    path = np.vstack([[0, 0], pos[list(sites)], [0, 0]]) if sites else np.zeros((1, 2))
    return float(np.sqrt((np.diff(path, axis=0) ** 2).sum(axis=1)).sum())


@pytest.mark.parametrize("seed", range(4))
def test_sensing_plans_respect_range_and_visit_each_site_at_most_once(seed):
    """Every UAV route <= D_m, no site on two routes, only valued sites, objective as defined."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-0.5, 0.5, (50, 2))
    values = rng.uniform(0, 200, 50)
    values[rng.choice(50, 10, replace=False)] = 0.0
    problem = SensingProblem(pos, values, ("uav1", "uav2"), 1.5)
    plan = solve_sensing(problem, FAST)
    assert plan.feasible
    visited = plan.visited
    assert len(visited) == len(set(visited)) > 0
    assert all(values[s] > 0 for s in visited)
    for route in plan.routes:
        assert route.distance_km == pytest.approx(_route_km(pos, route.sites))
        assert route.distance_km <= 1.5 + 1e-9
    km = sum(r.distance_km for r in plan.routes)
    assert plan.objective == pytest.approx(values[list(visited)].sum() - km)
    assert [r.vehicle for r in plan.routes] == ["uav1", "uav2"]


def test_sensing_finds_the_obvious_optimum_and_skips_unreachable_sites():
    """Four sites on a line: each UAV takes one side; a site beyond D_m/2 is never visited."""
    pos = np.array([[0.2, 0.0], [0.4, 0.0], [-0.2, 0.0], [-0.4, 0.0], [0.0, 0.9]])
    values = np.array([10.0, 10.0, 10.0, 10.0, 1000.0])
    plan = solve_sensing(SensingProblem(pos, values, ("a", "b"), 1.5), FAST)
    routes = sorted(tuple(sorted(r.sites)) for r in plan.routes)
    assert routes == [(0, 1), (2, 3)]
    assert plan.objective == pytest.approx(40.0 - 1.6)


def test_sensing_with_nothing_to_sense_is_an_empty_feasible_plan():
    """All values zero: no solver call, every route empty."""
    plan = solve_sensing(SensingProblem(np.zeros((3, 2)) + 0.1, np.zeros(3), ("a",), 1.5), FAST)
    assert plan.feasible and plan.visited == () and plan.objective == 0.0


def test_sensing_is_deterministic_for_a_seed():
    """Same problem and settings: identical routes (iteration-based stop)."""
    rng = np.random.default_rng(5)
    p = SensingProblem(rng.uniform(-0.5, 0.5, (40, 2)), rng.uniform(1, 200, 40), ("a", "b"), 1.5)
    assert solve_sensing(p, FAST) == solve_sensing(p, FAST)


def test_cleaning_copies_have_decreasing_demand_and_at_most_one_per_ugv():
    """mu 60 with Q_unit 25 and 3 UGVs: copies 25, 25, 10, owned by distinct UGVs."""
    p = CleaningProblem(np.array([[0.1, 0.1], [0.2, 0.0]]), np.array([60.0, 10.0]),
                        ("u1", "u2", "u3"), 100.0, 25.0)
    copies = [c for c in p.copies if c.site == 0]
    assert [c.demand for c in copies] == [25.0, 25.0, 10.0]
    assert [c.value for c in copies] == [60.0 * 25, 60.0 * 25, 60.0 * 10]
    assert len({c.owner for c in copies}) == 3
    single = [c for c in p.copies if c.site == 1]
    assert len(single) == 1 and single[0].owner is None and single[0].demand == 10.0
    remaining = CleaningProblem(p.positions_km, p.mu, p.vehicles, 100.0, 25.0,
                                copy_prize="remaining")
    assert [c.value for c in remaining.copies if c.site == 0] == [60 * 25, 35 * 25, 10 * 10]


@pytest.mark.parametrize("seed", range(4))
def test_cleaning_plans_respect_capacity_and_never_double_a_copy(seed):
    """Per route: loads <= Q_m, no site twice; per site: planned total <= mu."""
    rng = np.random.default_rng(seed)
    n = 50
    pos = rng.uniform(-0.5, 0.5, (n, 2))
    mu = rng.uniform(0, 100, n)
    mu[rng.choice(n, 8, replace=False)] = 0.0
    problem = CleaningProblem(pos, mu, ("g1", "g2", "g3"), 100.0, 25.0)
    plan = solve_cleaning(problem, SolverSettings(iterations=150, seed=seed))
    assert plan.feasible
    planned = np.zeros(n)
    for route in plan.routes:
        assert len(route.sites) == len(set(route.sites)), "two copies of one site on a UGV"
        assert sum(route.loads) <= 100.0 + 1e-9
        assert route.distance_km == pytest.approx(_route_km(pos, route.sites))
        for s, load in zip(route.sites, route.loads):
            assert mu[s] > 0 and load <= 25.0 + 1e-9
            planned[s] += load
    assert np.all(planned <= mu + 1e-9)
    assert planned.sum() > 250  # the fleet's 300 capacity is mostly used on a rich instance


def test_cleaning_sends_several_ugvs_to_a_big_site_and_not_along_one_route():
    """One huge site and two small ones: both UGVs serve the big one, routes differ."""
    pos = np.array([[0.1, 0.0], [-0.3, 0.2], [0.3, -0.3]])
    mu = np.array([180.0, 20.0, 20.0])
    plan = solve_cleaning(CleaningProblem(pos, mu, ("g1", "g2"), 45.0, 25.0), FAST)
    assert all(0 in r.sites for r in plan.routes)
    assert plan.routes[0].sites != plan.routes[1].sites
    assert plan.feasible


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(values=[1.0, -2.0]), r"values\[1\] is negative"),
        (dict(values=[1.0]), r"shape \(2,\)"),
        (dict(vehicles=("a", "a")), "unique"),
        (dict(vehicles=()), "at least one vehicle"),
        (dict(max_distance_km=0.0), "max_distance_km must be > 0"),
        (dict(positions_km=[[0.0, np.nan], [0.1, 0.1]]), "non-finite"),
    ],
)
def test_sensing_problem_validates_at_once(kwargs, message):
    """Bad input to the sensing builder fails on construction with a precise message."""
    base = dict(positions_km=[[0.1, 0.0], [0.2, 0.0]], values=[1.0, 2.0],
                vehicles=("a",), max_distance_km=1.5)
    base.update(kwargs)
    with pytest.raises(RoutingError, match=message):
        SensingProblem(**base)


def test_cleaning_problem_and_settings_validate_at_once():
    """Zero capacity, negative mu and contradictory solver stops are rejected."""
    with pytest.raises(RoutingError, match="capacity must be > 0"):
        CleaningProblem(np.zeros((1, 2)), [1.0], ("a",), 0.0, 25.0)
    with pytest.raises(RoutingError, match=r"mu\[0\] is negative"):
        CleaningProblem(np.zeros((1, 2)), [-1.0], ("a",), 10.0, 25.0)
    with pytest.raises(RoutingError, match="exactly one"):
        SolverSettings(iterations=10, runtime_s=1.0)
    with pytest.raises(RoutingError, match="iterations must be >= 1"):
        SolverSettings(iterations=0)


def test_a_cleaning_solve_writes_nothing_to_stdout_in_a_fresh_process():
    """HiGHS's first-instance banner is kept off fd 1 (the TUI and piped output stay clean)."""
    import subprocess
    import sys

    code = (
        "import numpy as np\n"
        "from planner.routing import CleaningProblem, SolverSettings, solve_cleaning\n"
        "rng = np.random.default_rng(3)\n"
        "pos = rng.uniform(-0.5, 0.5, (30, 2)); mu = rng.uniform(10, 100, 30)\n"
        "plan = solve_cleaning(CleaningProblem(pos, mu, ('g1', 'g2'), 100.0, 25.0),\n"
        "                      SolverSettings(iterations=20, seed=0))\n"
        "import sys; sys.stderr.write(f'feasible={plan.feasible}\\n')\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "feasible=True" in done.stderr  # the MIP path ran (30 sites cannot all fit in 200)
    assert done.stdout == ""
