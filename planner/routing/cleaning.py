"""Solving the cleaning VRPP: the loads assigned first, PyVRP's search on the routes.

Each UGV routes in its own PyVRP profile where the copies of other UGVs are
unreachable (docs/routing.md), so no UGV takes two copies of one site. The search
(``planner/routing/pyvrp_search.py``) starts from the load assignment
(``planner/routing/loads.py``) with each route by cheapest insertion, and reads
:class:`~hazmodel.routing.CleaningSettings`: ``iterations``, ``neighbours``,
``history_length``, ``mip_max_columns``; fleets of ``split_from_ugvs`` UGVs or more
assign the loads first and route each UGV on its own copies (:func:`solve_cleaning`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pyvrp import Client, Depot, Location, ProblemData, SolveParams, VehicleType
from pyvrp import Route as PyVRPRoute
from pyvrp import Solution as PyVRPSolution
from pyvrp.PenaltyManager import PenaltyParams
from pyvrp.stop import MaxIterations

from hazmodel.routing import CleaningSettings
from planner.routing.loads import assign_all_if_they_fit, assign_loads, assign_loads_tanks
from planner.routing.problems import CleaningCopy, CleaningProblem, Plan, Route
from planner.routing.pyvrp_data import (
    UNREACHABLE,
    capacity_units,
    demand_units,
    prize_units,
    route_length,
    sub_distances,
    sub_km,
)
from planner.routing.pyvrp_search import iterated_local_search, search_params
from planner.routing.starts import Seeded

MAX_PERTURBATIONS = 25  # PyVRP's default
LOAD_PENALTY_FACTOR = 2.0  # the largest load penalty over the best prize per load unit


def cleaning_params(settings: CleaningSettings, penalty: PenaltyParams) -> SolveParams:
    """PyVRP's parameters of one cleaning search, with its load ``penalty``."""
    return search_params(settings.neighbours, settings.history_length, MAX_PERTURBATIONS,
                         None, penalty)


def load_penalty(prizes, demands) -> PenaltyParams:
    """A load penalty a little above the best prize per unit of load: it keeps the search
    near feasibility (docs/routing.md)."""
    ratio = max(p / d for p, d in zip(prizes, demands) if d > 0)
    return PenaltyParams(max_penalty=max(LOAD_PENALTY_FACTOR * ratio, 1.0))


@dataclass(frozen=True)
class CleaningInstance:
    """A cleaning VRPP as PyVRP sees it, its search's parameters and its warm start, with
    the way back from a PyVRP solution to a :class:`~planner.routing.problems.Plan`."""

    data: ProblemData
    decode: Callable[[PyVRPSolution], Plan]
    params: SolveParams
    initial: PyVRPSolution | None = None


def _insertion_routes(owner: np.ndarray, n_veh: int, points: np.ndarray,
                      km: np.ndarray | None = None) -> list[list[int]]:
    """Each UGV's copies (``owner``) in a route by cheapest insertion (points[0]: depot;
    ``km``: the distances between those points around no-go zones, None: straight)."""
    if km is not None:
        return _insertion_routes_km(owner, n_veh, km)
    routes: list[list[int]] = []
    for v in range(n_veh):
        seq: list[int] = []
        for c in (int(c) for c in np.flatnonzero(owner == v)):
            p = points[c + 1]
            stops = [points[0]] + [points[i + 1] for i in seq] + [points[0]]
            extra = [np.hypot(*(a - p)) + np.hypot(*(p - b)) - np.hypot(*(a - b))
                     for a, b in zip(stops[:-1], stops[1:])]
            seq.insert(int(np.argmin(extra)), c)
        routes.append(seq)
    return routes


def _insertion_routes_km(owner: np.ndarray, n_veh: int, km: np.ndarray) -> list[list[int]]:
    """:func:`_insertion_routes` on a distance matrix (node 0 the depot, copy c at c + 1)."""
    routes: list[list[int]] = []
    for v in range(n_veh):
        seq: list[int] = []
        for c in (int(c) for c in np.flatnonzero(owner == v)):
            stops = [0, *(i + 1 for i in seq), 0]
            extra = [km[a, c + 1] + km[c + 1, b] - km[a, b] for a, b in zip(stops[:-1],
                                                                             stops[1:])]
            seq.insert(int(np.argmin(extra)), c)
        routes.append(seq)
    return routes


def _warm_start_cleaning(
    copies: tuple[CleaningCopy, ...], weights: list[int], capacity: int, n_veh: int,
    points: np.ndarray, max_columns: int = 1000, km: np.ndarray | None = None,
) -> list[list[int]]:
    """A warm start for PyVRP: the loads per UGV, each route by cheapest insertion.

    Cleaning prizes dwarf travel costs, so the cleaning VRPP is nearly a
    multiple knapsack, and PyVRP's local search alone packs the tanks poorly
    within a short budget (about 1% off after 150 iterations, measured; the
    knapsack start brings it within 0.02%). PyVRP then improves the routes.
    """
    owner = assign_loads(copies, weights, capacity, n_veh, max_columns)
    return _insertion_routes(owner, n_veh, points, km)



def _solve_cleaning_split(
    problem: CleaningProblem, solve: Seeded[CleaningSettings], round_index: int
) -> Plan:
    """Cleaning for a large fleet: the loads assigned to UGVs first (every copy if all
    fit, else tank by tank: :func:`assign_loads_tanks`), then each UGV's route on
    its own copies by PyVRP (one vehicle, its copies optional, from the cheapest-insertion
    route). Not the knapsack MIP: with eight identical tanks or more its branch and bound
    meets the tanks' symmetry (measured: 5-17 s for some rounds of the 200-site scenario). One PyVRP
    instance for the whole fleet needs one distance matrix per UGV over every copy (docs/routing.md: the profiles that
    keep a UGV off other UGVs' copies), about n_UGV x n_copies^2 integers: 20 UGVs and
    1,500 copies are 360 MB a round. The assignment is where the value is (a unit of load
    is worth about 25 km); PyVRP still orders each route and may drop a visit not worth
    its detour. No UGV gets two copies of a site: owned copies go to their owner only."""
    settings, seed = solve.settings, solve.seed
    depot = np.asarray(problem.depot_km, dtype=float)
    n_veh = len(problem.vehicles)
    copies = problem.copies
    sites = np.array([c.site for c in copies])
    all_pts = np.vstack([depot, problem.positions_km[sites]])
    demands = [demand_units(c.demand) for c in copies]
    cap = capacity_units(problem.capacity)
    owner = assign_all_if_they_fit(copies, np.asarray(demands, dtype=np.int64), cap, n_veh)
    if owner is None:  # the MIP is for small fleets: with many identical tanks it stalls
        owner = assign_loads_tanks(copies, problem.capacity, n_veh)
    starts = _insertion_routes(owner, n_veh, all_pts, sub_km(problem, sites))
    sequences, feasible = [], True
    for v, start in enumerate(starts):
        seq = start
        if len(start) > 1:
            mine = np.array(start)
            prizes = [prize_units(copies[c].value, problem.cost_per_km) for c in mine]
            data = ProblemData(
                locations=[Location(float(x), float(y)) for x, y in all_pts[np.r_[0, mine + 1]]],
                clients=[Client(location=i + 1, delivery=[demands[c]], prize=p, required=False)
                         for i, (c, p) in enumerate(zip(mine, prizes))],
                depots=[Depot(location=0)],
                vehicle_types=[VehicleType(num_available=1, capacity=[cap])],
                distance_matrices=[sub_distances(problem, sites[mine])],
                duration_matrices=[np.zeros((len(mine) + 1, len(mine) + 1), dtype=np.int64)],
            )
            penalty = load_penalty(prizes, [demands[c] for c in mine])
            initial = PyVRPSolution(data, [PyVRPRoute(data, list(range(len(mine))), 0)])
            best = iterated_local_search(data, MaxIterations(settings.iterations), seed + v,
                                         cleaning_params(settings, penalty), initial)
            routes = best.routes()
            seq = [int(mine[a.idx]) for a in routes[0] if a.is_client()] if routes else []
            feasible = feasible and bool(best.is_feasible())
        sequences.append(seq)
    return _cleaning_plan(problem, sequences, depot, feasible, round_index)


def _cleaning_plan(problem: CleaningProblem, sequences, depot, solver_feasible: bool,
                   round_index: int) -> Plan:
    """The cleaning Plan of per-UGV copy-index sequences; feasible only if the solver said
    so and every route is acceptable (no blocked copy, no two copies of one site, within
    the tank)."""
    copies = problem.copies
    out, feasible, collected = [], solver_feasible, 0.0
    for v, seq in enumerate(sequences):
        seq_sites = [copies[c].site for c in seq]
        ok = len(set(seq_sites)) == len(seq) and all(copies[c].owner in (None, v) for c in seq)
        loads = tuple(copies[c].demand for c in seq)
        feasible = feasible and ok and sum(loads) <= problem.capacity + 1e-9
        collected += sum(copies[c].value for c in seq)
        out.append(Route(problem.vehicles[v], tuple(seq_sites),
                         route_length(problem, seq_sites), loads))
    km = sum(r.distance_km for r in out)
    return Plan("cleaning", tuple(out), collected - problem.cost_per_km * km, feasible,
                round_index)


def cleaning_instance(
    problem: CleaningProblem, settings: CleaningSettings, round_index: int = 0,
    warm_start: bool = True,
) -> CleaningInstance | None:
    """The cleaning VRPP in PyVRP's terms (per-UGV profiles), or None with nothing to clean."""
    depot = np.asarray(problem.depot_km, dtype=float)
    n_veh = len(problem.vehicles)
    copies = problem.copies
    if not copies:
        return None
    sites = np.array([c.site for c in copies])
    all_pts = np.vstack([depot, problem.positions_km[sites]])
    base = sub_distances(problem, sites)
    matrices = []
    for v in range(n_veh):
        m = base.copy()
        blocked = [i + 1 for i, c in enumerate(copies) if c.owner is not None and c.owner != v]
        if blocked:
            m[blocked, :] = UNREACHABLE
            m[:, blocked] = UNREACHABLE
            m[blocked, blocked] = 0
        matrices.append(m)
    demands = [demand_units(c.demand) for c in copies]
    prizes = [prize_units(c.value, problem.cost_per_km) for c in copies]
    clients = [
        Client(location=i + 1, delivery=[d], prize=p, required=False)
        for i, (d, p) in enumerate(zip(demands, prizes))
    ]
    cap = capacity_units(problem.capacity)
    data = ProblemData(
        locations=[Location(float(x), float(y)) for x, y in all_pts], clients=clients,
        depots=[Depot(location=0)],
        vehicle_types=[VehicleType(num_available=1, capacity=[cap], profile=v)
                       for v in range(n_veh)],
        distance_matrices=matrices,
        duration_matrices=[np.zeros_like(base)] * n_veh,
    )
    penalty = load_penalty(prizes, demands)
    initial = None
    if warm_start:
        warm = _warm_start_cleaning(copies, demands, cap, n_veh, all_pts,
                                    settings.mip_max_columns, sub_km(problem, sites))
        initial = PyVRPSolution(
            data, [PyVRPRoute(data, seq, v) for v, seq in enumerate(warm) if seq]
        )

    def decode(sol: PyVRPSolution) -> Plan:
        per_vehicle: list[list[int]] = [[] for _ in range(n_veh)]
        for r in sol.routes():
            per_vehicle[r.vehicle_type()] = [a.idx for a in r if a.is_client()]
        return _cleaning_plan(problem, per_vehicle, depot, bool(sol.is_feasible()),
                              round_index)

    return CleaningInstance(data, decode, cleaning_params(settings, penalty), initial)


def solve_cleaning(problem: CleaningProblem, solve: Seeded[CleaningSettings],
                   round_index: int = 0) -> Plan:
    """Solve the cleaning VRPP: the loads' warm start, then PyVRP, with ``solve``'s settings
    and seed. Pure: same input, same plan.

    With ``split_from_ugvs`` UGVs or more, the loads are assigned first and each UGV's
    route is solved on its own (:func:`_solve_cleaning_split`)."""
    settings = solve.settings
    if len(problem.vehicles) >= settings.split_from_ugvs and problem.copies:
        return _solve_cleaning_split(problem, solve, round_index)
    instance = cleaning_instance(problem, settings, round_index)
    if instance is None:
        empty = tuple(Route(v, (), 0.0, ()) for v in problem.vehicles)
        return Plan("cleaning", empty, 0.0, True, round_index)
    best = iterated_local_search(instance.data, MaxIterations(settings.iterations), solve.seed,
                                 instance.params, instance.initial)
    return instance.decode(best)
