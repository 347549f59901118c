"""The two VRPPs on PyVRP: constraints hold on solved plans, inputs are validated."""

import numpy as np
import pytest
from pydantic import ValidationError

from hazmodel.routing import CleaningSettings, PyVRPSettings
from planner.errors import RoutingError
from planner.routing.cleaning import solve_cleaning
from planner.routing.problems import CleaningProblem, SensingProblem
from planner.routing.sensing import solve_sensing
from planner.routing.starts import Seeded


def plain(iterations: int = 1000, seed: int = 0, **keys) -> Seeded[PyVRPSettings]:
    """PyVRP's sensing search with PyVRP's own parameters (10 neighbours, a history of
    100, perturbations up to 25, penalties updated every 500) and none of the scenarios'
    additions (no early stop, PyVRP's first penalty, no exact solve, no drop-add), unless
    ``keys`` set them."""
    base = dict(iterations=iterations, neighbours=10, history_length=100,
                max_perturbations=25, penalty_updates=500, empty_patience=0,
                penalty_scale=0.0, exact_max_sites=0, drop_add=False)
    return Seeded(PyVRPSettings(**{**base, **keys}), seed)


def cleaning(iterations: int = 1000, seed: int = 0, **keys) -> Seeded[CleaningSettings]:
    """The cleaning search; one PyVRP instance for the whole fleet unless ``keys`` set
    ``split_from_ugvs``."""
    return Seeded(CleaningSettings(**{"iterations": iterations, "split_from_ugvs": 64,
                                      **keys}), seed)


FAST = plain(300, 1)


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
    plan = solve_cleaning(problem, cleaning(150, seed))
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
    plan = solve_cleaning(CleaningProblem(pos, mu, ("g1", "g2"), 45.0, 25.0), cleaning(300, 1))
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
    """Zero capacity, negative mu and stops other than a number of iterations are rejected
    (a solve stops after its iterations only: a time limit would not repeat under load)."""
    with pytest.raises(RoutingError, match="capacity must be > 0"):
        CleaningProblem(np.zeros((1, 2)), [1.0], ("a",), 0.0, 25.0)
    with pytest.raises(RoutingError, match=r"mu\[0\] is negative"):
        CleaningProblem(np.zeros((1, 2)), [-1.0], ("a",), 10.0, 25.0)
    for model in (PyVRPSettings, CleaningSettings):
        with pytest.raises(ValidationError, match="runtime_s"):
            model(iterations=10, runtime_s=1.0)
        with pytest.raises(ValidationError, match="iterations"):
            model(iterations=0)


def test_a_cleaning_solve_writes_nothing_to_stdout_in_a_fresh_process():
    """HiGHS's first-instance banner is kept off fd 1 (the TUI and piped output stay clean)."""
    import subprocess
    import sys

    code = (
        "import numpy as np\n"
        "from hazmodel.routing import CleaningSettings\n"
        "from planner.routing.cleaning import solve_cleaning\n"
        "from planner.routing.problems import CleaningProblem\n"
        "from planner.routing.starts import Seeded\n"
        "rng = np.random.default_rng(3)\n"
        "pos = rng.uniform(-0.5, 0.5, (30, 2)); mu = rng.uniform(10, 100, 30)\n"
        "plan = solve_cleaning(CleaningProblem(pos, mu, ('g1', 'g2'), 100.0, 25.0),\n"
        "                      Seeded(CleaningSettings(iterations=20), 0))\n"
        "import sys; sys.stderr.write(f'feasible={plan.feasible}\\n')\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "feasible=True" in done.stderr  # the MIP path ran (30 sites cannot all fit in 200)
    assert done.stdout == ""


def _sensing_instance_args(seed: int, n: int = 40):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-0.5, 0.5, (n, 2))
    values = rng.uniform(1, 200, n)
    values[rng.choice(n, 5, replace=False)] = 0.0
    return SensingProblem(pos, values, ("a", "b"), 1.5)


@pytest.mark.parametrize("seed", range(3))
def test_the_lean_search_loop_returns_what_pyvrp_solve_returns(seed):
    """iterated_local_search is PyVRP's solve without its bookkeeping: the same best solution
    for sensing (random start) and cleaning (the MIP warm start), whatever the penalties do
    (a 300-iteration budget crosses a penalty update at 500 registrations only with 600)."""
    import pyvrp
    from pyvrp.stop import MaxIterations

    from planner.routing.cleaning import cleaning_instance
    from planner.routing.pyvrp_search import iterated_local_search, search_params
    from planner.routing.sensing_instance import sensing_instance

    params = search_params(neighbours=15, history_length=20, max_perturbations=25)
    inst = sensing_instance(_sensing_instance_args(seed))
    ref = pyvrp.solve(inst.data, MaxIterations(600), seed=seed, collect_stats=False,
                      params=params).best
    assert iterated_local_search(inst.data, MaxIterations(600), seed, params) == ref
    rng = np.random.default_rng(seed)
    clean = CleaningProblem(rng.uniform(-0.5, 0.5, (30, 2)), rng.uniform(5, 90, 30),
                            ("g1", "g2"), 100.0, 25.0)
    inst = cleaning_instance(clean, CleaningSettings(iterations=600, neighbours=15,
                                                     history_length=20))
    ref = pyvrp.solve(inst.data, MaxIterations(600), seed=seed, collect_stats=False,
                      params=inst.params, initial_solution=inst.initial).best
    assert iterated_local_search(inst.data, MaxIterations(600), seed, inst.params,
                                 inst.initial) == ref


def test_site_distances_are_computed_once_per_layout_and_match_a_fresh_matrix():
    """The per-layout matrix gives the integers a round's own points would give."""
    from planner.routing.pyvrp_data import (
        distance_matrix,
        int_distances,
        site_distances,
        sub_distances,
    )

    p = _sensing_instance_args(7)
    full = site_distances(p.positions_km, p.depot_km)
    assert site_distances(p.positions_km.copy(), p.depot_km) is full  # kept, not rebuilt
    assert not full.flags.writeable
    sites = np.array([3, 1, 1, 20])
    fresh = int_distances(distance_matrix(np.vstack([[0.0, 0.0], p.positions_km[sites]])))
    assert np.array_equal(sub_distances(p, sites), fresh)


def _big_cleaning(seed: int, n: int = 120, ugvs: int = 6):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-1.0, 1.0, (n, 2))
    mu = rng.uniform(0, 120, n)
    mu[rng.choice(n, 10, replace=False)] = 0.0
    return CleaningProblem(pos, mu, tuple(f"g{i + 1}" for i in range(ugvs)), 100.0, 25.0)


@pytest.mark.parametrize("seed", range(2))
def test_split_cleaning_keeps_every_constraint_and_packs_the_tanks(seed):
    """A large fleet (6 UGVs, split from 4): loads assigned first (tank by tank), one
    route per UGV. Tanks within Q_m, no site twice on a UGV,
    owned copies on their owner only, planned loads within mu, nearly every tank full (the
    instance holds far more hazard than the fleet's 600), and the same plan twice."""
    problem = _big_cleaning(seed)
    settings = cleaning(50, 3, split_from_ugvs=4)
    plan = solve_cleaning(problem, settings)
    assert plan.feasible and [r.vehicle for r in plan.routes] == list(problem.vehicles)
    planned = np.zeros(len(problem.mu))
    owners = {(c.site, c.owner) for c in problem.copies}
    for v, route in enumerate(plan.routes):
        assert len(route.sites) == len(set(route.sites))
        assert sum(route.loads) <= 100.0 + 1e-9
        assert route.distance_km == pytest.approx(_route_km(problem.positions_km, route.sites))
        for s, load in zip(route.sites, route.loads):
            assert (s, None) in owners or (s, v) in owners
            planned[s] += load
    assert np.all(planned <= problem.mu + 1e-9)
    assert planned.sum() > 0.97 * 600
    assert plan == solve_cleaning(problem, settings)


def test_split_cleaning_is_as_good_as_one_instance_for_the_whole_fleet():
    """On fleets small enough for both, the split solve's objective is within 0.5% of the
    one-instance solve's (the assignment holds the value; each route is short)."""
    for seed in range(3):
        problem = _big_cleaning(seed, n=60, ugvs=4)
        whole = solve_cleaning(problem, cleaning(150, seed))
        split = solve_cleaning(problem, cleaning(50, seed, split_from_ugvs=4))
        assert whole.feasible and split.feasible
        assert split.objective >= 0.995 * whole.objective


def test_the_lean_search_loop_matches_pyvrp_across_frequent_penalty_updates():
    """With the sensing default's penalty update every 50 registrations, 300 iterations
    cross six updates: the lean loop still returns pyvrp.solve's best."""
    import pyvrp
    from pyvrp.stop import MaxIterations

    from planner.routing.pyvrp_search import iterated_local_search
    from planner.routing.sensing_instance import sensing_instance
    from planner.routing.sensing_pyvrp import sensing_params

    for seed in range(2):
        params = sensing_params(PyVRPSettings(iterations=300, neighbours=15, history_length=20,
                                              penalty_updates=50, max_perturbations=40))
        inst = sensing_instance(_sensing_instance_args(seed))
        ref = pyvrp.solve(inst.data, MaxIterations(300), seed=seed, collect_stats=False,
                          params=params).best
        assert iterated_local_search(inst.data, MaxIterations(300), seed, params) == ref


def test_several_starts_keep_the_best_and_give_the_same_routes_on_any_number_of_threads(
        monkeypatch):
    """``starts`` independent searches: the first uses ``seed`` itself, so the best of
    several is never worse than one; the plan is the same on one thread or four."""
    from planner.routing.starts import start_seed

    problem = _sensing_instance_args(3, n=45)
    one = solve_sensing(problem, plain(80, 5))
    plans = {}
    for threads in ("1", "4"):
        monkeypatch.setenv("HAZFLEET_SOLVER_THREADS", threads)
        plans[threads] = solve_sensing(problem, plain(80, 5, starts=3))
    assert plans["1"] == plans["4"]
    assert plans["1"].feasible and plans["1"].objective >= one.objective
    seeds = [start_seed(5, j) for j in range(3)]
    assert seeds[0] == 5 and len(set(seeds)) == 3


def test_starts_and_solver_threads_are_checked(monkeypatch):
    """Zero starts or a non-integer HAZFLEET_SOLVER_THREADS: a precise RoutingError."""
    from hazmodel.routing import ILSSettings
    from planner.routing.starts import solver_threads

    for model in (PyVRPSettings, ILSSettings):
        for bad in (0, 65):
            with pytest.raises(ValidationError, match="starts"):
                model(starts=bad)
    with pytest.raises(ValidationError, match="penalty_updates"):
        PyVRPSettings(penalty_updates=0)
    monkeypatch.setenv("HAZFLEET_SOLVER_THREADS", "two")
    with pytest.raises(RoutingError, match="HAZFLEET_SOLVER_THREADS"):
        solver_threads()


def _copy_value(copies, owner) -> float:
    return sum(c.value for c, o in zip(copies, owner) if o >= 0)


@pytest.mark.parametrize("seed", [3, 6, 9])
def test_the_load_mip_starts_from_the_tank_by_tank_assignment_and_never_ends_below_it(seed):
    """The hard case of the cleaning MIP: two identical tanks, nearly the same value per
    unit of load at every site (small sites, one copy each, more hazard than the tanks
    hold). From HiGHS's own start, 200 nodes end below the tank-by-tank knapsacks on
    these seeds (2022.2 against 2037.5 on seed 3); started from that assignment, the
    MIP's plan is worth at least as much, and every tank holds its loads."""
    import math

    from planner.routing.loads import assign_loads_mip, assign_loads_tanks
    from planner.routing.pyvrp_data import LOAD_SCALE

    rng = np.random.default_rng(seed)
    pos = rng.uniform(-1, 1, (30, 2))
    problem = CleaningProblem(pos, rng.uniform(5, 12, 30), ("g1", "g2"), 100.0, 25.0)
    copies = problem.copies
    weights = np.array([math.ceil(c.demand * LOAD_SCALE - 1e-9) for c in copies])
    capacity = int(100 * LOAD_SCALE)
    owner = assign_loads_mip(copies, weights, capacity, 2)
    tanks = assign_loads_tanks(copies, 100.0, 2)
    assert _copy_value(copies, owner) >= _copy_value(copies, tanks) - 1e-9
    for v in range(2):
        assert weights[owner == v].sum() <= capacity
    for c, o in zip(copies, owner):
        assert c.owner in (None, o) or o == -1


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_the_load_mip_is_skipped_only_where_its_start_is_provably_within_its_gap(
        seed, monkeypatch):
    """The load MIP's shortcut: HiGHS is not run when the tank-by-tank start is within
    the MIP's relative gap of ``pooled_load_bound`` (the tanks as one knapsack's LP), and
    then the assignment is the start; elsewhere HiGHS runs. The bound is never below the
    MIP's optimum (HiGHS to the end, small instances), and on both kinds of instance the
    shortcut's assignment is exactly HiGHS's."""
    import math

    import planner.routing.loads as loads
    from planner.routing.loads import assign_loads_mip, assign_loads_tanks, pooled_load_bound
    from planner.routing.pyvrp_data import LOAD_SCALE

    runs = []
    new_highs = loads._new_highs

    def counted():
        runs.append(1)
        return new_highs()

    monkeypatch.setattr(loads, "_new_highs", counted)

    def inputs(mu):
        problem = CleaningProblem(rng.uniform(-1, 1, (len(mu), 2)), mu, ("g1", "g2"),
                                  100.0, 25.0)
        copies = problem.copies
        weights = np.array([math.ceil(c.demand * LOAD_SCALE - 1e-9) for c in copies])
        return copies, weights, int(100 * LOAD_SCALE)

    rng = np.random.default_rng(seed)
    # easy: ten 25-unit sites (one copy each) for eight places in two tanks: the tank
    # start fills both, which is the bound
    easy = inputs(np.full(10, 25.0))
    # hard: small sites of nearly equal value per unit, more than the tanks hold
    hard = inputs(rng.uniform(5, 12, 30))
    for (copies, weights, capacity), skipped in ((easy, True), (hard, False)):
        runs.clear()
        owner = assign_loads_mip(copies, weights, capacity, 2)
        assert (len(runs) == 0) is skipped
        monkeypatch.setattr(loads, "_within_gap", lambda *a: False)
        assert (assign_loads_mip(copies, weights, capacity, 2) == owner).all()
        monkeypatch.undo()
        monkeypatch.setattr(loads, "_new_highs", counted)
        if skipped:
            assert (owner == assign_loads_tanks(copies, 100.0, 2)).all()
        for v in range(2):
            assert weights[owner == v].sum() <= capacity
    for _ in range(5):  # the bound is an upper bound: HiGHS solved to the end
        copies, weights, capacity = inputs(rng.uniform(5, 40, 8))
        best = assign_loads_mip(copies, weights, capacity, 2, rel_gap=0.0,
                                node_limit=10**6)
        value = sum(c.value for c, o in zip(copies, best) if o >= 0)
        assert pooled_load_bound(copies, weights, capacity, 2) >= value - 1e-6


def test_a_search_where_nothing_pays_gives_up_after_its_patience_and_changes_nothing_else(
        monkeypatch):
    """``empty_patience``: a sensing search whose best plan still visits no site after that
    many iterations stops (a stalled baseline's round: scores far below any trip's cost);
    where sites pay, the plan is the one the full search gives; 0 turns it off."""
    import planner.routing.sensing_pyvrp as sensing_pyvrp
    from planner.routing.pyvrp_search import iterated_local_search
    from planner.routing.sensing_instance import sensing_instance
    from planner.routing.sensing_pyvrp import sensing_params

    class CountingStop:
        def __init__(self, n):
            self.n, self.calls = n, 0

        def __call__(self, best_cost):
            self.calls += 1
            return self.calls > self.n

    rng = np.random.default_rng(0)
    pos = rng.uniform(-0.5, 0.5, (30, 2))
    poor = SensingProblem(pos, rng.uniform(0.001, 0.01, 30), ("a", "b"), 1.5)
    params = sensing_params(plain(300, 2).settings)
    inst = sensing_instance(poor)
    for patience, calls in ((None, 301), (10, 11)):
        stop = CountingStop(300)
        best = iterated_local_search(inst.data, stop, 2, params, None, patience)
        assert best.num_clients() == 0 and stop.calls == calls
    for seed in range(3):
        rich = _sensing_instance_args(seed)
        full = solve_sensing(rich, plain(200, seed, starts=2))
        patient = solve_sensing(rich, plain(200, seed, starts=2, empty_patience=10))
        assert patient == full and any(r.sites for r in full.routes)
    stops = []  # the solver's own patience: 0 = never, else that many iterations
    real = sensing_pyvrp.iterated_local_search

    def spy(*args):
        stops.append(args[5])
        return real(*args)

    monkeypatch.setattr(sensing_pyvrp, "iterated_local_search", spy)
    assert solve_sensing(poor, plain(30, 2)) == solve_sensing(poor, plain(30, 2,
                                                                         empty_patience=10))
    assert stops == [None, 10]
    with pytest.raises(ValidationError, match="empty_patience"):
        PyVRPSettings(empty_patience=-1)


def test_the_sensing_penalty_start_is_tied_to_the_prizes_and_reaches_the_search(monkeypatch):
    """``penalty_scale``: the sensing search's first distance penalty is that multiple of the
    largest prize per unit of the range (PyVRP's midpoint for load and duration), so it
    moves with the prizes where PyVRP's fixed midpoint does not; the penalty manager starts
    from it, the midpoint passed explicitly is the default exactly, and the plans stay
    feasible and reproducible. The scenario key sets it (default 60; 0: PyVRP's midpoint,
    as the 200- and 500-site scenarios ran until issue 28)."""
    from pyvrp.PenaltyManager import PenaltyParams
    from pyvrp.stop import MaxIterations

    import planner.routing.pyvrp_search as pyvrp_search
    from planner.routing.pyvrp_search import iterated_local_search
    from planner.routing.sensing_instance import sensing_instance
    from planner.routing.sensing_pyvrp import initial_penalties, sensing_params

    problem = _sensing_instance_args(4)
    settings = plain(200, 4, penalty_scale=60.0, penalty_updates=50)
    inst = sensing_instance(problem)
    params = sensing_params(settings.settings)
    penalties = initial_penalties(inst.data, 60.0, inst.max_distance, params.penalty)
    top = max(c.prize for c in inst.data.clients())
    max_dist = inst.data.vehicle_type(0).max_distance
    assert inst.max_distance == max_dist
    loads, duration, _ = PenaltyParams().midpoint_penalties(inst.data)
    assert penalties == (loads, duration, pytest.approx(60.0 * top / max_dist))
    assert 0 < penalties[2] < 50_000  # BUCB-sized prizes: below PyVRP's fixed start
    scaled = SensingProblem(problem.positions_km, problem.values * 1000, ("a", "b"), 1.5)
    big = initial_penalties(sensing_instance(scaled).data, 60.0, max_dist, params.penalty)[2]
    assert big == pytest.approx(1000 * penalties[2], rel=1e-3)
    assert initial_penalties(inst.data, 1.0, max_dist)[2] == pytest.approx(top / max_dist)

    starts = []

    class Recording(pyvrp_search.PenaltyManager):
        def __init__(self, initial, params):
            starts.append(initial)
            super().__init__(initial, params)

    monkeypatch.setattr(pyvrp_search, "PenaltyManager", Recording)
    tied = iterated_local_search(inst.data, MaxIterations(200), 4, params, None, None,
                                 penalties)
    fixed = iterated_local_search(inst.data, MaxIterations(200), 4, params)
    midpoint = params.penalty.midpoint_penalties(inst.data)
    explicit = iterated_local_search(inst.data, MaxIterations(200), 4, params, None, None,
                                     midpoint)
    assert starts == [penalties, midpoint, midpoint]
    assert explicit == fixed and tied.is_feasible()
    starts.clear()  # the solver starts from the tied penalty, or PyVRP's with scale 0
    solve_sensing(problem, settings)
    solve_sensing(problem, plain(200, 4, penalty_scale=0.0, penalty_updates=50))
    assert starts == [penalties, midpoint]
    monkeypatch.undo()

    plan = solve_sensing(problem, settings)
    assert plan == solve_sensing(problem, settings) and plan.feasible
    assert all(r.distance_km <= 1.5 + 1e-9 for r in plan.routes)
    with pytest.raises(ValidationError, match="penalty_scale"):
        PyVRPSettings(penalty_scale=-1.0)

    default = PyVRPSettings()  # PyVRP's, if chosen: from scale 60
    assert (default.penalty_scale, default.starts, default.iterations) == (60.0, 1, 800)


def _brute_force_sensing(problem: SensingProblem) -> float:
    """The optimum by trying every assignment of sites to UAVs and every visiting order."""
    import itertools

    sites = [int(s) for s in np.flatnonzero(problem.values > 0)]
    best = 0.0
    for owners in itertools.product(range(len(problem.vehicles) + 1), repeat=len(sites)):
        total = 0.0
        for v in range(1, len(problem.vehicles) + 1):
            mine = [s for s, o in zip(sites, owners) if o == v]
            km = min(_route_km(problem.positions_km, order)
                     for order in itertools.permutations(mine)) if mine else 0.0
            if km > problem.max_distance_km:
                total = -np.inf
                break
            total += problem.values[mine].sum() - problem.cost_per_km * km
        best = max(best, total)
    return best


@pytest.mark.parametrize("seed", range(4))
def test_small_sensing_instances_are_solved_to_the_optimum(seed):
    """``exact_max_sites``: with one or two UAVs and few sites the plan is the optimum of
    an enumeration over every assignment and order (to PyVRP's integer rounding), within
    the range, never below the search's plan, and the same plan every time."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-0.5, 0.5, (6, 2))
    values = rng.uniform(0.05, 1.0, 6)
    for vehicles in (("a",), ("a", "b")):
        problem = SensingProblem(pos, values, vehicles, 1.5)
        exact = solve_sensing(problem, plain(10, exact_max_sites=13))
        assert exact.feasible and all(r.distance_km <= 1.5 + 1e-9 for r in exact.routes)
        assert exact.objective == pytest.approx(_brute_force_sensing(problem), abs=2e-3)
        searched = solve_sensing(problem, plain(300, seed))
        assert exact.objective >= searched.objective - 1e-3
        assert exact == solve_sensing(problem, plain(10, exact_max_sites=13))
        visited = exact.visited
        assert len(visited) == len(set(visited))


def test_the_exact_sensing_solve_is_used_only_where_it_applies(monkeypatch):
    """Above ``exact_max_sites`` sites, with three UAVs, or unset (0), the search runs,
    for either solver; a bad limit is refused; the scenarios' default is 13 (0 = never)."""
    import planner.routing.sensing_exact as sensing_exact
    from hazmodel.routing import ILSSettings

    calls = []
    real = sensing_exact.exact_sensing_solution

    def spy(*args):
        calls.append(args[0].num_clients)
        return real(*args)

    monkeypatch.setattr(sensing_exact, "exact_sensing_solution", spy)
    rng = np.random.default_rng(0)
    pos, values = rng.uniform(-0.5, 0.5, (9, 2)), rng.uniform(0.05, 1.0, 9)
    settings = plain(20, exact_max_sites=9)
    solve_sensing(SensingProblem(pos, values, ("a", "b"), 1.5), settings)
    assert calls == [9]
    solve_sensing(SensingProblem(pos, values, ("a", "b", "c"), 1.5), settings)
    solve_sensing(SensingProblem(pos, values, ("a", "b"), 1.5), plain(20, exact_max_sites=8))
    solve_sensing(SensingProblem(pos, values, ("a", "b"), 1.5), plain(20))
    assert calls == [9]
    solve_sensing(SensingProblem(pos, values, ("a", "b"), 1.5),
                  Seeded(ILSSettings(iterations=20, exact_max_sites=9)))
    solve_sensing(SensingProblem(pos, values, ("a", "b"), 1.5),
                  Seeded(ILSSettings(iterations=20, exact_max_sites=0)))
    assert calls == [9, 9]
    for model in (PyVRPSettings, ILSSettings):
        for bad in (-1, 17):
            with pytest.raises(ValidationError, match="exact_max_sites"):
                model(exact_max_sites=bad)
    with pytest.raises(RoutingError, match="one or two vehicles"):
        real(None, np.zeros((2, 2), dtype=np.int64), 3, 10)

    from pathlib import Path

    from hazmodel.scenario import load_scenario

    scenario = load_scenario(Path(__file__).resolve().parents[3] / "missions" / "scenario2.toml")
    assert scenario.routing.sensing.exact_max_sites == 13


def test_drop_add_trades_a_site_for_a_better_one_elsewhere_on_a_route_at_its_range():
    """``drop_add``: a route at its range (A then B, 40 of 40) while C (the best prize)
    lies beside the depot: C does not fit as well, and B out alone loses value (its prize
    25 against the 20 it saves), but B out and C in before A gains 40 - 17 - 5 = 18, more
    than C alone on the empty route (40 - 30); then nothing pays, and a plan with no
    paying move comes back as None."""
    from planner.routing.drop_add import drop_add

    #                 depot  A   B   C
    dist = np.array([[0, 10, 20, 15],
                     [10, 0, 10, 12],
                     [20, 10, 0, 20],
                     [15, 12, 20, 0]], dtype=np.int64)
    prizes = np.array([30, 25, 40], dtype=np.int64)  # A, B, C (clients 0, 1, 2)
    assert drop_add(dist, prizes, [[0, 1], []], max_distance=40) == [[2, 0], []]
    assert drop_add(dist, prizes, [[2, 0], []], max_distance=40) is None
    assert drop_add(dist, np.zeros(3, dtype=np.int64), [[], []], max_distance=40) is None


def test_pyvrps_sensing_default_finishes_each_search_with_drop_add(monkeypatch):
    """PyVRP's search, chosen with its defaults, runs ``drop_add`` after the search; the
    plan is never worse than the search's alone, and with it off the plan is the
    search's."""
    from pathlib import Path

    import planner.routing.sensing_pyvrp as sensing_pyvrp
    from hazmodel.scenario import load_scenario

    root = Path(__file__).resolve().parents[3]
    scenario2 = load_scenario(root / "missions" / "scenario2.toml")
    pyvrp = scenario2.with_overrides(routing={"sensing": {"solver": "pyvrp"}})
    assert pyvrp.routing.sensing.drop_add
    calls = []
    real = sensing_pyvrp.drop_add

    def spy(*args):
        calls.append(len(args[2]))
        return real(*args)

    monkeypatch.setattr(sensing_pyvrp, "drop_add", spy)
    for seed in range(3):
        problem = _sensing_instance_args(seed, n=45)
        alone = solve_sensing(problem, plain(60, seed))
        finished = solve_sensing(problem, plain(60, seed, drop_add=True))
        assert finished.feasible and finished.objective >= alone.objective - 1e-9
        assert all(r.distance_km <= 1.5 + 1e-9 for r in finished.routes)
    assert calls == [2, 2, 2]  # once per search, with a route per UAV
