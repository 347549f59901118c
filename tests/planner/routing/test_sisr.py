"""The sensing VRPP's ruin and recreate search (planner/routing/sisr.py), the default, and
its use by solve_sensing (planner/routing/sensing_sisr.py): plans within the range, the
optimum where it can be enumerated, the same routes for the same seed, the iterations by
the sites offered, every scenario file on it, bad input refused."""

from pathlib import Path

import numpy as np
import pytest

from hazmodel.routing import SISRSettings
from hazmodel.scenario import load_scenario
from planner.errors import RoutingError
from planner.routing.sensing import solve_sensing
from planner.routing.sisr import solve_strings
from planner.routing.starts import Seeded, start_seed
from tests.planner.routing.orienteering import (
    assert_optimal_on_small_instances,
    check_plan,
    random_instance,
)

ROOT = Path(__file__).resolve().parents[3]


@pytest.mark.parametrize("seed", range(6))
def test_the_search_finds_the_optimum_of_small_instances(seed):
    """On 10-12 random sites with one and two UAVs the search's plan is worth exactly the
    optimum by enumeration (Held-Karp over every subset, PyVRP's integer units)."""
    assert_optimal_on_small_instances(
        lambda dist, prizes, vehicles, max_dist, seed: solve_strings(
            dist, prizes, vehicles, max_dist, 1000, seed), seed)


@pytest.mark.parametrize("vehicles", [1, 2, 3])
def test_plans_stay_within_the_range_and_repeat_for_a_seed(vehicles):
    """50 sites: every route within the range, no site twice, something sensed; the same
    seed gives the same routes, call after call; the start alone (0 iterations) is a
    feasible plan worth no more than the search's."""
    _, _, dist, prizes, max_dist = random_instance(50, 11 + vehicles, vehicles)
    routes = solve_strings(dist, prizes, vehicles, max_dist, 2000, 5)
    value = check_plan(routes, dist, prizes, vehicles, max_dist)
    assert value > 0
    assert routes == solve_strings(dist, prizes, vehicles, max_dist, 2000, 5)
    start = solve_strings(dist, prizes, vehicles, max_dist, 0, 5)
    assert check_plan(start, dist, prizes, vehicles, max_dist) <= value


def test_a_thousand_sites_and_forty_uavs_plan_within_the_range():
    """The 1,000-site scenario's shape (40 UAVs, 4.47 km square, 6.708 km range): every
    route within the range, no site twice, and the plan worth more than its start."""
    _, _, dist, prizes, max_dist = random_instance(1000, 3, 40, 6.708, 2.236)
    start = solve_strings(dist, prizes, 40, max_dist, 0, 1)
    routes = solve_strings(dist, prizes, 40, max_dist, 3000, 1)
    assert (check_plan(routes, dist, prizes, 40, max_dist)
            > check_plan(start, dist, prizes, 40, max_dist))


def test_nothing_worth_a_trip_gives_empty_routes_and_stops_early():
    """Prizes below any round trip: every route empty, with or without empty_patience; no
    clients at all, or one: empty routes, or the one site if it pays."""
    _, _, dist, prizes, max_dist = random_instance(20, 7)
    tiny = np.ones_like(prizes)
    for patience in (None, 5):
        routes = solve_strings(dist, tiny, 2, max_dist, 200, 0, empty_patience=patience)
        assert routes == [[], []]
    assert solve_strings(np.zeros((1, 1), dtype=np.int64), np.zeros(0, dtype=np.int64),
                         3, 100, 10) == [[], [], []]
    one = np.array([[0, 10], [10, 0]], dtype=np.int64)
    assert solve_strings(one, np.array([50], dtype=np.int64), 2, 100, 10) == [[0], []]
    assert solve_strings(one, np.array([15], dtype=np.int64), 2, 100, 10) == [[], []]


def test_bad_input_is_refused_with_a_precise_error():
    """Shapes that do not match, floats, negatives, no vehicle, negative budgets, empty
    neighbourhoods."""
    _, _, dist, prizes, max_dist = random_instance(8, 1)
    cases = [
        ((dist[:-1], prizes, 2, max_dist, 10), {}, "must be \\(n \\+ 1\\) x \\(n \\+ 1\\)"),
        ((dist.astype(float), prizes, 2, max_dist, 10), {}, "must be integers"),
        ((dist, -prizes, 2, max_dist, 10), {}, "must be >= 0"),
        ((dist, prizes, 0, max_dist, 10), {}, "vehicles must be >= 1"),
        ((dist, prizes, 2, max_dist, -1), {}, "must be >= 0"),
        ((dist, prizes, 2, max_dist, 10), {"neighbours": 0}, "neighbours, max_string"),
        ((dist, prizes, 2, max_dist, 10), {"empty_patience": 0}, "empty_patience must be"),
    ]
    for args, keys, message in cases:
        with pytest.raises(RoutingError, match=message):
            solve_strings(*args, **keys)


def test_solve_sensing_runs_the_iterations_of_the_sites_offered(monkeypatch):
    """Through solve_sensing the search gets ``iterations_per_site`` iterations per site
    offered (at most ``max_iterations``, or a fixed ``iterations``), in each of two
    searches on this small instance (one with ``small_starts = 1``), and the settings'
    neighbourhood; the plan is feasible, its objective its value less its length, and
    several starts give the same plan on one thread as on two."""
    import planner.routing.sisr as sisr

    problem, inst, _, _, _ = random_instance(45, 21)
    offered = inst.data.num_clients
    calls = []
    real = sisr.solve_strings

    def spy(*args):
        calls.append((args[4], args[6]))
        return real(*args)

    monkeypatch.setattr(sisr, "solve_strings", spy)
    plan = solve_sensing(problem, Seeded(SISRSettings(), 3))
    solve_sensing(problem, Seeded(SISRSettings(iterations_per_site=7, candidates=9), 3))
    solve_sensing(problem, Seeded(SISRSettings(max_iterations=100), 3))
    solve_sensing(problem, Seeded(SISRSettings(iterations=77), 3))
    # at most 100 sites offered: two searches a start
    assert calls == [(60 * offered, 20)] * 2 + [(7 * offered, 9)] * 2 + [(100, 20)] * 2 \
        + [(77, 20)] * 2
    calls.clear()
    solve_sensing(problem, Seeded(SISRSettings(small_starts=1), 3))
    assert calls == [(60 * offered, 20)]
    assert plan.feasible and all(r.distance_km <= 1.5 + 1e-9 for r in plan.routes)
    km = sum(r.distance_km for r in plan.routes)
    assert plan.objective == pytest.approx(problem.values[list(plan.visited)].sum() - km)
    three = Seeded(SISRSettings(iterations=300, starts=3), 3)
    monkeypatch.setenv("HAZFLEET_SOLVER_THREADS", "1")
    one_thread = solve_sensing(problem, three)
    monkeypatch.setenv("HAZFLEET_SOLVER_THREADS", "2")
    assert solve_sensing(problem, three) == one_thread


def test_where_the_range_binds_on_more_than_100_sites_a_second_search_runs(monkeypatch):
    """A solve over more than 100 sites whose first plan leaves sites out (2 UAVs of
    scenario 2's range for 120 sites) runs a second search from the second start's seed
    with 70% of the iterations and plans as the better of the two; over 90 such sites no
    search is added (the two searches of a small instance), over 120 that 40 UAVs nearly
    all visit (over 99%) one search, the plan of 1 start."""
    import planner.routing.sisr as sisr

    calls = []
    real = sisr.solve_strings

    def spy(*args):
        calls.append((args[4], args[5]))
        return real(*args)

    monkeypatch.setattr(sisr, "solve_strings", spy)
    monkeypatch.setenv("HAZFLEET_SOLVER_THREADS", "1")  # the calls in start order

    def plans(problem):
        calls.clear()
        plan = solve_sensing(problem, Seeded(SISRSettings(iterations=300), 4))
        searches = list(calls)
        one = solve_sensing(problem, Seeded(SISRSettings(iterations=300, bound_starts=1), 4))
        second = solve_sensing(problem, Seeded(SISRSettings(iterations=210, bound_starts=1),
                                               start_seed(4, 1)))
        return plan, searches, one, second

    bound = random_instance(120, 8)[0]
    plan, searches, one, second = plans(bound)
    assert searches == [(300, 4), (210, start_seed(4, 1))]
    assert plan == max(one, second, key=lambda p: p.objective)
    assert len(one.visited) < 0.99 * 120
    small = random_instance(90, 8)[0]
    plan, searches, one, _ = plans(small)
    assert searches == [(300, 4), (300, start_seed(4, 1))]  # a small one's two, none added
    assert len(plan.visited) < 0.99 * 90
    wide = random_instance(120, 8, 40, 3.0)[0]
    plan, searches, one, _ = plans(wide)
    assert len(searches) == 1 and plan == one and len(plan.visited) > 0.99 * 120


def test_a_small_instance_runs_two_polished_searches_a_start(monkeypatch):
    """At most 100 sites offered (45 here): two searches of all the iterations from the
    solve's seed and the next derived one, each polished, the plan the better of the
    two (each solved alone with one search from its seed); with ``starts = 2``, four.
    Over 100 sites (120 that 40 UAVs nearly all visit): one search, not polished (no
    search added where the range binds: ``bound_starts = 1``). ``small_starts = 1`` and
    ``polish_max_sites = 0`` are the search before: one search, not polished."""
    import planner.routing.sisr as sisr

    calls = []
    real = sisr.solve_strings

    def spy(*args):
        calls.append((args[4], args[5], args[10]))
        return real(*args)

    monkeypatch.setattr(sisr, "solve_strings", spy)
    monkeypatch.setenv("HAZFLEET_SOLVER_THREADS", "1")  # the calls in start order
    problem = random_instance(45, 21)[0]
    plan = solve_sensing(problem, Seeded(SISRSettings(iterations=200), 3))
    assert calls == [(200, 3, True), (200, start_seed(3, 1), True)]
    alone = [solve_sensing(problem, Seeded(SISRSettings(iterations=200, small_starts=1), s))
             for s in (3, start_seed(3, 1))]
    assert plan == max(alone, key=lambda p: p.objective)
    calls.clear()
    solve_sensing(problem, Seeded(SISRSettings(iterations=200, starts=2), 3))
    assert calls == [(200, start_seed(3, j), True) for j in range(4)]
    calls.clear()
    solve_sensing(problem, Seeded(SISRSettings(iterations=200, small_starts=1,
                                               polish_max_sites=0), 3))
    assert calls == [(200, 3, False)]
    calls.clear()
    wide = random_instance(120, 8, 40, 3.0)[0]
    solve_sensing(wide, Seeded(SISRSettings(iterations=400, bound_starts=1), 3))
    assert calls == [(400, 3, False)]


def test_every_scenario_file_senses_with_the_default_search():
    """Scenarios 1-3 and the 200-, 500- and 1,000-site ones: ruin and recreate with its
    defaults, no per-scenario pins."""
    for name in ("scenario1", "scenario2", "scenario3", "scenario200", "scenario500",
                 "scenario1000"):
        sensing = load_scenario(ROOT / "missions" / f"{name}.toml").routing.sensing
        assert sensing == SISRSettings(), name
