"""The sensing VRPP's team-orienteering search (planner/routing/ils.py) and its use by
solve_sensing (planner/routing/sensing_ils.py): plans within the range, the optimum where
it can be enumerated, the same routes for the same seed, bad input refused."""

import numpy as np
import pytest
from pydantic import ValidationError

from hazmodel.routing import ILSSettings
from planner.errors import RoutingError
from planner.routing.ils import solve_orienteering
from planner.routing.problems import SensingProblem
from planner.routing.sensing import solve_sensing
from planner.routing.sensing_exact import exact_sensing_solution
from planner.routing.sensing_ils import plan_profit
from planner.routing.sensing_instance import sensing_arrays, sensing_instance
from planner.routing.starts import Seeded
from tests.planner.routing.orienteering import (
    assert_optimal_on_small_instances,
    check_plan,
    random_instance,
)


def ils(iterations: int, seed: int, **keys) -> Seeded[ILSSettings]:
    """The search alone: no exact solve of small instances, no early stop, unless
    ``keys`` set them."""
    base = dict(iterations=iterations, exact_max_sites=0, empty_patience=0)
    return Seeded(ILSSettings(**{**base, **keys}), seed)


ILS = ils(800, 3)


@pytest.mark.parametrize("seed", range(6))
def test_the_search_finds_the_optimum_of_small_instances(seed):
    """On 10-12 random sites with one and two UAVs the search's plan is worth exactly the
    optimum by enumeration (Held-Karp over every subset, PyVRP's integer units)."""
    assert_optimal_on_small_instances(
        lambda dist, prizes, vehicles, max_dist, seed: solve_orienteering(
            dist, prizes, vehicles, max_dist, 300, seed), seed)


@pytest.mark.parametrize("vehicles", [1, 2, 3])
def test_plans_stay_within_the_range_and_repeat_for_a_seed(vehicles):
    """50 sites: every route within the range, no site twice, something sensed; the same
    seed gives the same routes, call after call."""
    _, _, dist, prizes, max_dist = random_instance(50, 11 + vehicles, vehicles)
    routes = solve_orienteering(dist, prizes, vehicles, max_dist, 400, 5)
    assert check_plan(routes, dist, prizes, vehicles, max_dist) > 0
    assert routes == solve_orienteering(dist, prizes, vehicles, max_dist, 400, 5)


def test_more_iterations_and_fresh_starts_never_lose_value_here():
    """On 40-site instances the best plan after 800 iterations is worth at least the one
    after 100 (the same seed runs the same first 100), and the start alone (0 iterations)
    is a feasible plan worth no more."""
    for seed in range(3):
        _, _, dist, prizes, max_dist = random_instance(40, 100 + seed)
        start = plan_profit(dist, prizes, solve_orienteering(dist, prizes, 2, max_dist, 0))
        short = plan_profit(dist, prizes, solve_orienteering(dist, prizes, 2, max_dist, 100))
        long = plan_profit(dist, prizes, solve_orienteering(dist, prizes, 2, max_dist, 800))
        assert start <= short <= long


def test_a_far_rich_cluster_is_found_by_a_fresh_start():
    """A trap for insertion: near sites that each pay more than any one site of a far
    cluster, and a far cluster that pays more as a whole. The best insertion start takes
    the near sites and the range is spent; the search with fresh starts reaches the
    cluster (the optimum by enumeration), as on the 50-site round where the search missed
    most (docs/routing.md)."""
    near = [[0.1 * np.cos(a), 0.1 * np.sin(a)] for a in np.linspace(0, 2 * np.pi, 7)[:-1]]
    far = [[0.6 + dx, dy] for dx, dy in ((0, 0), (0.03, 0.03), (0.03, -0.03), (0.06, 0))]
    pos = np.array(near + far)
    values = np.array([0.5] * 6 + [1.0] * 4)
    problem = SensingProblem(pos, values, ("uav",), 1.4)
    inst = sensing_instance(problem)
    dist, prizes, max_dist = sensing_arrays(inst.data)
    exact = exact_sensing_solution(inst.data, dist, 1, max_dist)
    optimum = plan_profit(dist, prizes, [[v.idx for v in r if v.is_client()]
                                          for r in exact.routes()])
    start = solve_orienteering(dist, prizes, 1, max_dist, 0)
    assert set(start[0]) <= set(range(6)) and plan_profit(dist, prizes, start) < optimum
    found = solve_orienteering(dist, prizes, 1, max_dist, 300, 0, restart_after=20)
    assert plan_profit(dist, prizes, found) == optimum
    assert set(range(6, 10)) <= set(found[0])


def test_nothing_worth_a_trip_gives_empty_routes_and_stops_early():
    """Prizes below any round trip: every route empty, with or without empty_patience; no
    clients at all: empty routes."""
    _, _, dist, prizes, max_dist = random_instance(20, 7)
    tiny = np.ones_like(prizes)
    for patience in (None, 5):
        routes = solve_orienteering(dist, tiny, 2, max_dist, 200, 0, empty_patience=patience)
        assert routes == [[], []]
    assert solve_orienteering(np.zeros((1, 1), dtype=np.int64), np.zeros(0, dtype=np.int64),
                              3, 100, 10) == [[], [], []]


def test_bad_input_is_refused_with_a_precise_error():
    """Shapes that do not match, floats, negatives, no vehicle, negative budgets."""
    _, _, dist, prizes, max_dist = random_instance(8, 1)
    cases = [
        ((dist[:-1], prizes, 2, max_dist, 10), "must be \\(n \\+ 1\\) x \\(n \\+ 1\\)"),
        ((dist.astype(float), prizes, 2, max_dist, 10), "must be integers"),
        ((dist, -prizes, 2, max_dist, 10), "must be >= 0"),
        ((dist, prizes, 0, max_dist, 10), "vehicles must be >= 1"),
        ((dist, prizes, 2, max_dist, -1), "must be >= 0"),
    ]
    for args, message in cases:
        with pytest.raises(RoutingError, match=message):
            solve_orienteering(*args)
    with pytest.raises(RoutingError, match="empty_patience must be >= 1"):
        solve_orienteering(dist, prizes, 2, max_dist, 10, empty_patience=0)
    with pytest.raises(ValidationError, match="runtime_s"):
        ILSSettings(runtime_s=1.0)
    with pytest.raises(ValidationError, match="iterations"):
        ILSSettings(iterations=None)
    with pytest.raises(ValidationError, match="solver"):
        ILSSettings(solver="greedy")
    with pytest.raises(ValidationError, match="restart_after"):
        ILSSettings(restart_after=-1)


def test_solve_sensing_with_the_search_gives_a_checked_plan(monkeypatch):
    """``solver="ils"`` (the default until issue 28) through solve_sensing: a feasible plan whose objective is its value
    less its length; several starts give the same plan on one thread as on two, and no
    worse than their first start alone."""
    problem, _, _, _, _ = random_instance(45, 21)
    plan = solve_sensing(problem, ILS)
    assert plan.feasible and all(r.distance_km <= 1.5 + 1e-9 for r in plan.routes)
    km = sum(r.distance_km for r in plan.routes)
    assert plan.objective == pytest.approx(problem.values[list(plan.visited)].sum() - km)
    three = ils(300, 3, starts=3)
    monkeypatch.setenv("HAZFLEET_SOLVER_THREADS", "1")
    one_thread = solve_sensing(problem, three)
    monkeypatch.setenv("HAZFLEET_SOLVER_THREADS", "2")
    assert solve_sensing(problem, three) == one_thread
    first = solve_sensing(problem, ils(300, 3))
    assert one_thread.objective >= first.objective - 1e-9
