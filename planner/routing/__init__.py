"""The two vehicle routing problems with profits, solved with PyVRP (METHOD.md, VRPP).

Objective of both: ``max sum_i pi_i x_i - c sum_ij d_ij z_ij``; every route
starts and ends at the depot (the origin).

* Sensing (UAVs): visit value ``S~_i``, at most one vehicle per site, route
  length at most ``D_m``.
* Cleaning (UGVs): visit value ``mu_i R_i`` and demand ``R_i`` against the
  capacity ``Q_m``. A site with ``mu_i > Q_unit`` may be served by several
  UGVs: it becomes copies with decreasing demand
  ``min(Q_unit, mu_i - (k-1) Q_unit)``. No UGV may take two copies of one site:
  each copy of a multi-copy site belongs to one UGV, and each UGV routes in its
  own PyVRP profile where the copies of other UGVs are unreachable
  (notes/PYVRP.md). A single-copy site is reachable by every UGV. Large fleets
  (``SolverSettings.split_cleaning_from`` UGVs or more) assign the loads first
  and route each UGV on its own copies (:func:`solve_cleaning`).

The sensing search is, by default, a team-orienteering ILS compiled with numba
(:mod:`planner.routing.ils`, ``SolverSettings.solver = "ils"``), or PyVRP's
own; PyVRP's search (the cleaning VRPP's always) is run by
:func:`iterated_local_search` (the same routes as ``pyvrp.solve``, less
bookkeeping); a layout's distances are computed once (:func:`site_distances`).

Problems are frozen dataclasses validated on construction (precise errors);
:func:`solve_sensing` and :func:`solve_cleaning` are pure functions of the
problem and :class:`SolverSettings` (iteration-based stops and a seed, so the
same input gives the same routes in any process).

PyVRP works in integers: distances are scaled by :data:`DIST_SCALE` per km and
rounded up (an integer-feasible route is feasible in km), prizes by the same
factor over the cost per km, loads by :data:`LOAD_SCALE` (demands up, capacity down).
"""

from __future__ import annotations

import logging
import math
import os
import sys
import threading
import warnings
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Literal, TypeVar

import highspy
import numpy as np
from pyvrp import (
    Client,
    Depot,
    Location,
    ProblemData,
    RandomNumberGenerator,
    SolveParams,
    VehicleType,
)
from pyvrp import Route as PyVRPRoute
from pyvrp import Solution as PyVRPSolution
from pyvrp.exceptions import PenaltyBoundWarning
from pyvrp.IteratedLocalSearch import IteratedLocalSearchParams
from pyvrp.PenaltyManager import PenaltyManager, PenaltyParams
from pyvrp.search import (
    LocalSearch,
    NeighbourhoodParams,
    PerturbationManager,
    PerturbationParams,
    compute_neighbours,
)
from pyvrp.stop import MaxIterations, MaxRuntime, MultipleCriteria, NoImprovement

from planner.errors import RoutingError

log = logging.getLogger(__name__)
_T = TypeVar("_T")

# The sensing search (penalties updated every 50 registrations) can hold the distance
# penalty at PyVRP's maximum while it explores beyond the range, and PyVRP then warns
# that it "struggles to find a feasible solution"; the plans it returns are checked
# (Plan.feasible), so the warning says nothing to a user of hazfleet.
warnings.filterwarnings("ignore", category=PenaltyBoundWarning)

DIST_SCALE = 10_000  # integer distance units per km
LOAD_SCALE = 1_000  # integer load units per hazard unit
_UNREACHABLE = 10**12  # distance of an edge a vehicle's profile may not use
_INFINITE = 2**61  # an integer cost above any sum of distances and prizes

_highs_banner_lock = threading.Lock()
_highs_banner_done = False


def _new_highs() -> highspy.Highs:
    """A HiGHS instance, without the copyright banner HiGHS writes to fd 1.

    HiGHS prints the banner from C++ the first time a process constructs an
    instance, before any option (``output_flag``) can be set, so the first
    construction runs with file descriptor 1 pointed at /dev/null (about 0.2 ms).
    Later constructions print nothing.
    """
    global _highs_banner_done
    with _highs_banner_lock:
        if _highs_banner_done:
            return highspy.Highs()
        try:
            sys.stdout.flush()
        except (AttributeError, ValueError):  # no stdout, or closed
            pass
        try:
            saved = os.dup(1)
        except OSError:  # no fd 1 at all: nothing to protect
            _highs_banner_done = True
            return highspy.Highs()
        try:
            with open(os.devnull, "wb") as devnull:
                os.dup2(devnull.fileno(), 1)
                try:
                    return highspy.Highs()
                finally:
                    os.dup2(saved, 1)
        finally:
            os.close(saved)
            _highs_banner_done = True


@dataclass(frozen=True)
class SolverSettings:
    """How PyVRP is run. ``iterations`` (reproducible) or ``runtime_s`` (not, under load)."""

    iterations: int | None = 1000
    runtime_s: float | None = None
    seed: int = 0
    num_neighbours: int = 10
    no_improvement: int | None = None  # also stop after this many iterations without gain
    history_length: int = 100  # ILS acceptance history (PyVRP's default 300 suits long runs)
    max_perturbations: int = 25  # PyVRP's default; larger escapes poor basins in orienteering
    load_penalty_factor: float = 2.0  # cleaning: max load penalty / best prize per load unit
    # cleaning with this many UGVs or more: loads assigned first, then one route per UGV
    # (see solve_cleaning); None = always one PyVRP instance for the whole fleet
    split_cleaning_from: int | None = None
    mip_max_columns: int = 1000  # larger load assignments: tank by tank, not the MIP
    # independent searches from seeds derived from ``seed``, the best kept (ties: the
    # first); they run on up to :func:`solver_threads` threads, with the same routes
    # whatever the number of threads (PyVRP's search releases the GIL)
    starts: int = 1
    penalty_updates: int | None = None  # PyVRP's solutions_between_updates (None: 500)
    # stop a search whose best solution still visits no client after this many
    # iterations (None: never): an instance where nothing pays is given up early, one
    # where something pays is found on the first iterations and runs its course
    empty_patience: int | None = None
    # sensing: after the search, drop-add moves until none pays (:func:`drop_add`)
    drop_add: bool = False
    # sensing with one or two vehicles and at most this many sites offered: the optimum
    # by enumeration (:func:`exact_sensing_solution`) instead of a search; None = never
    exact_max_sites: int | None = None
    # sensing: the search's first distance penalty (per unit of distance beyond the range)
    # as this multiple of the largest prize per unit of the range, instead of PyVRP's
    # fixed midpoint (50,000 whatever the prizes); None = PyVRP's
    penalty_scale: float | None = None
    # sensing: "pyvrp" (PyVRP's search, :func:`iterated_local_search`) or "ils" (the
    # team-orienteering search of :mod:`planner.routing.ils`; iterations only, and of
    # the fields above it reads ``starts``, ``empty_patience`` and ``exact_max_sites``)
    solver: Literal["pyvrp", "ils"] = "pyvrp"
    restart_after: int = 25  # "ils": iterations without a new best before a fresh start

    def __post_init__(self):
        if (self.iterations is None) == (self.runtime_s is None):
            raise RoutingError("give exactly one of iterations and runtime_s")
        if self.iterations is not None and self.iterations < 1:
            raise RoutingError(f"iterations must be >= 1 (got {self.iterations})")
        if self.runtime_s is not None and not self.runtime_s > 0:
            raise RoutingError(f"runtime_s must be > 0 (got {self.runtime_s})")
        if self.max_perturbations < 1:
            raise RoutingError(f"max_perturbations must be >= 1 (got {self.max_perturbations})")
        if self.history_length < 1:
            raise RoutingError(f"history_length must be >= 1 (got {self.history_length})")
        if self.num_neighbours < 1:
            raise RoutingError(f"num_neighbours must be >= 1 (got {self.num_neighbours})")
        if self.starts < 1:
            raise RoutingError(f"starts must be >= 1 (got {self.starts})")
        if self.penalty_updates is not None and self.penalty_updates < 1:
            raise RoutingError(f"penalty_updates must be >= 1 (got {self.penalty_updates})")
        if self.empty_patience is not None and self.empty_patience < 1:
            raise RoutingError(f"empty_patience must be >= 1 (got {self.empty_patience})")
        if self.exact_max_sites is not None and not 1 <= self.exact_max_sites <= 16:
            raise RoutingError(f"exact_max_sites must be within 1..16 (got {self.exact_max_sites})")
        if self.penalty_scale is not None and not self.penalty_scale > 0:
            raise RoutingError(f"penalty_scale must be > 0 (got {self.penalty_scale})")
        if self.solver not in ("pyvrp", "ils"):
            raise RoutingError(f"solver must be 'pyvrp' or 'ils' (got {self.solver!r})")
        if self.solver == "ils" and self.iterations is None:
            raise RoutingError("solver 'ils' stops after its iterations: give iterations, "
                               "not runtime_s")
        if self.restart_after < 0:
            raise RoutingError(f"restart_after must be >= 0 (got {self.restart_after})")

    def start_seed(self, start: int) -> int:
        """The PyVRP seed of search ``start`` (0: ``seed`` itself)."""
        if start == 0:
            return self.seed
        ss = np.random.SeedSequence([self.seed, start])
        return int(ss.generate_state(1, np.uint32)[0] & 0x7FFFFFFF)

    def stop(self):
        main = (MaxIterations(self.iterations) if self.iterations is not None
                else MaxRuntime(self.runtime_s))
        if self.no_improvement is None:
            return main
        return MultipleCriteria([main, NoImprovement(self.no_improvement)])


@dataclass(frozen=True)
class Route:
    """One vehicle's route: the ordered sites it visits (depot to depot)."""

    vehicle: str
    sites: tuple[int, ...]
    distance_km: float
    loads: tuple[float, ...] = ()  # cleaning: planned load per visit, same order as sites


@dataclass(frozen=True)
class Plan:
    """A solved VRPP: routes per vehicle, the objective and whether it is feasible."""

    phase: Literal["sensing", "cleaning"]
    routes: tuple[Route, ...]
    objective: float  # sum of collected visit values - c * total km
    feasible: bool
    round: int = 0

    def route_of(self, vehicle: str) -> Route:
        for route in self.routes:
            if route.vehicle == vehicle:
                return route
        raise KeyError(vehicle)

    @property
    def visited(self) -> tuple[int, ...]:
        """Every site visited by any vehicle, in vehicle order (with repeats for copies)."""
        return tuple(s for r in self.routes for s in r.sites)


def _as_points(name: str, values, n: int | None = None) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise RoutingError(f"{name} must have shape (n, 2), got {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise RoutingError(f"{name} has {arr.shape[0]} rows, expected {n}")
    if not np.all(np.isfinite(arr)):
        raise RoutingError(f"{name} contains a non-finite coordinate")
    return arr


def _as_values(name: str, values, n: int) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.shape != (n,):
        raise RoutingError(f"{name} must have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise RoutingError(f"{name} contains a non-finite value")
    if np.any(arr < 0):
        i = int(np.flatnonzero(arr < 0)[0])
        raise RoutingError(f"{name}[{i}] is negative ({arr[i]})")
    return arr


def _check_vehicles(vehicles: tuple[str, ...]) -> None:
    if not vehicles:
        raise RoutingError("at least one vehicle is needed")
    if len(set(vehicles)) != len(vehicles):
        raise RoutingError(f"vehicle names must be unique: {vehicles}")


@dataclass(frozen=True)
class SensingProblem:
    """The UAV sensing VRPP. Sites with value 0 are not offered to the solver."""

    positions_km: np.ndarray  # (N, 2), depot at the origin
    values: np.ndarray  # (N,) visit values S~_i >= 0
    vehicles: tuple[str, ...]
    max_distance_km: float  # D_m
    cost_per_km: float = 1.0  # c
    depot_km: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self):
        pos = _as_points("positions_km", self.positions_km)
        object.__setattr__(self, "positions_km", pos)
        object.__setattr__(self, "values", _as_values("values", self.values, len(pos)))
        object.__setattr__(self, "vehicles", tuple(self.vehicles))
        _check_vehicles(self.vehicles)
        if not self.max_distance_km > 0:
            raise RoutingError(f"max_distance_km must be > 0 (got {self.max_distance_km})")
        if not self.cost_per_km > 0:
            raise RoutingError(f"cost_per_km must be > 0 (got {self.cost_per_km})")


@dataclass(frozen=True)
class CleaningProblem:
    """The UGV cleaning VRPP, from the belief means ``mu`` (0 = not offered)."""

    positions_km: np.ndarray  # (N, 2)
    mu: np.ndarray  # (N,) belief means
    vehicles: tuple[str, ...]
    capacity: float  # Q_m
    unit_removal: float  # Q_unit
    cost_per_km: float = 1.0
    copy_prize: Literal["site", "remaining"] = "site"
    depot_km: tuple[float, float] = (0.0, 0.0)
    copies: tuple[CleaningCopy, ...] = field(init=False, repr=False)

    def __post_init__(self):
        pos = _as_points("positions_km", self.positions_km)
        object.__setattr__(self, "positions_km", pos)
        object.__setattr__(self, "mu", _as_values("mu", self.mu, len(pos)))
        object.__setattr__(self, "vehicles", tuple(self.vehicles))
        _check_vehicles(self.vehicles)
        for name in ("capacity", "unit_removal", "cost_per_km"):
            if not getattr(self, name) > 0:
                raise RoutingError(f"{name} must be > 0 (got {getattr(self, name)})")
        object.__setattr__(self, "copies", tuple(self._make_copies()))

    def _make_copies(self):
        n_veh = len(self.vehicles)
        q = self.unit_removal
        for site in np.flatnonzero(self.mu > 0):
            mu = float(self.mu[site])
            n_copies = min(n_veh, math.ceil(mu / q))
            for k in range(1, n_copies + 1):
                demand = min(q, mu - (k - 1) * q)  # decreasing demand
                if demand <= 0:
                    break
                mean = mu if self.copy_prize == "site" else mu - (k - 1) * q
                owner = None if n_copies == 1 else (site + k - 1) % n_veh
                yield CleaningCopy(int(site), k, demand, mean * demand, owner)


@dataclass(frozen=True)
class CleaningCopy:
    """Copy ``k`` of a site: planned load (demand), visit value, owning vehicle (None = any)."""

    site: int
    k: int
    demand: float
    value: float
    owner: int | None


def _distance_matrix(points: np.ndarray) -> np.ndarray:
    diff = points[:, None, :] - points[None, :, :]
    return np.sqrt((diff**2).sum(axis=-1))


def _int_distances(km: np.ndarray) -> np.ndarray:
    return np.ceil(km * DIST_SCALE - 1e-9).astype(np.int64)


_site_matrix_lock = threading.Lock()
_site_matrices: dict[bytes, np.ndarray] = {}  # a few layouts (positions do not move)


def site_distances(positions_km: np.ndarray, depot_km) -> np.ndarray:
    """PyVRP's integer distances between the depot (index 0) and every site (site s at
    s + 1), computed once per layout and kept (the last few layouts): a round's instance
    takes its rows and columns from it, which gives the same integers as computing them
    for the round's points."""
    depot = np.asarray(depot_km, dtype=float)
    key = depot.tobytes() + np.ascontiguousarray(positions_km, dtype=float).tobytes()
    with _site_matrix_lock:
        found = _site_matrices.get(key)
        if found is not None:
            return found
    full = _int_distances(_distance_matrix(np.vstack([depot, positions_km])))
    full.setflags(write=False)
    with _site_matrix_lock:
        while len(_site_matrices) >= 4:
            _site_matrices.pop(next(iter(_site_matrices)))
        _site_matrices[key] = full
    return full


def _sub_distances(problem, sites: np.ndarray) -> np.ndarray:
    """The integer distance matrix of the depot and ``sites`` (repeats allowed)."""
    idx = np.concatenate([[0], np.asarray(sites, dtype=np.int64) + 1])
    return site_distances(problem.positions_km, problem.depot_km)[np.ix_(idx, idx)]


def _prize(value: float, cost_per_km: float) -> int:
    return max(int(round(value / cost_per_km * DIST_SCALE)), 0)


def _params(settings: SolverSettings, penalty: PenaltyParams | None = None) -> SolveParams:
    kwargs = {
        "neighbourhood": NeighbourhoodParams(num_neighbours=settings.num_neighbours),
        "ils": IteratedLocalSearchParams(history_length=settings.history_length),
        "perturbation": PerturbationParams(1, settings.max_perturbations),
    }
    if penalty is None and settings.penalty_updates is not None:
        penalty = PenaltyParams(solutions_between_updates=settings.penalty_updates)
    elif penalty is not None and settings.penalty_updates is not None:
        penalty = PenaltyParams(solutions_between_updates=settings.penalty_updates,
                                max_penalty=penalty.max_penalty)
    if penalty is not None:
        kwargs["penalty"] = penalty
    return SolveParams(**kwargs)


def _route_km(points: np.ndarray, sequence: list[int], depot: np.ndarray) -> float:
    if not sequence:
        return 0.0
    path = np.vstack([depot, points[sequence], depot])
    return float(np.sqrt((np.diff(path, axis=0) ** 2).sum(axis=1)).sum())


@dataclass(frozen=True)
class Instance:
    """A VRPP as PyVRP sees it, with the way back from a PyVRP solution to a :class:`Plan`."""

    data: ProblemData
    decode: Callable[[PyVRPSolution], Plan]
    params: SolveParams
    initial: PyVRPSolution | None = None
    penalties: tuple[list[float], float, float] | None = None  # None: PyVRP's midpoint
    # applied to each search's best solution before it is decoded (None: nothing)
    finish: Callable[[PyVRPSolution], PyVRPSolution] | None = None

    def solve(self, settings: SolverSettings) -> Plan:
        def search(start: int) -> PyVRPSolution:
            # a stop per search: NoImprovement (and MaxRuntime) keep state
            best = iterated_local_search(self.data, settings.stop(), settings.start_seed(start),
                                         self.params, self.initial, settings.empty_patience,
                                         self.penalties)
            return best if self.finish is None else self.finish(best)

        if settings.starts == 1:
            return self.decode(search(0))
        plans = [self.decode(sol) for sol in _map_starts(search, settings.starts)]
        return max(plans, key=lambda plan: (plan.feasible, plan.objective))  # first of ties


_pool_lock = threading.Lock()
_pool: tuple[int, ThreadPoolExecutor] | None = None


def solver_threads() -> int:
    """Threads for a solve's independent searches: ``HAZFLEET_SOLVER_THREADS``, or the
    machine's cores. Only the time changes with it, never the routes."""
    env = os.environ.get("HAZFLEET_SOLVER_THREADS", "").strip()
    if env:
        try:
            return max(1, int(env))
        except ValueError:
            raise RoutingError(f"HAZFLEET_SOLVER_THREADS must be an integer (got {env!r})") \
                from None
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
               else (os.cpu_count() or 1))


def _map_starts(search: Callable[[int], _T], starts: int) -> list[_T]:
    """``[search(0), ..., search(starts - 1)]``, on a shared thread pool when there are
    threads to spare (results in start order, whatever order they finish in)."""
    global _pool
    threads = min(solver_threads(), starts)
    if threads == 1 or threading.current_thread().name.startswith("hazfleet-solve"):
        return [search(j) for j in range(starts)]
    with _pool_lock:
        if _pool is None or _pool[0] != threads:
            if _pool is not None:
                _pool[1].shutdown(wait=False)
            _pool = (threads, ThreadPoolExecutor(threads, thread_name_prefix="hazfleet-solve"))
        pool = _pool[1]
    return list(pool.map(search, range(starts)))


def iterated_local_search(
    data: ProblemData, stop, seed: int, params: SolveParams,
    initial: PyVRPSolution | None = None, empty_patience: int | None = None,
    penalties: tuple[list[float], float, float] | None = None,
) -> PyVRPSolution:
    """PyVRP 0.14's ``solve`` (its IteratedLocalSearch.run), without its per-iteration overhead.

    The same objects in the same order (random number generator, neighbours,
    local search, penalty manager, initial solution), the same late-acceptance
    loop and the same calls to the local search, so the best solution is the one
    ``pyvrp.solve(data, stop, seed, params=params, initial_solution=initial)``
    returns (tested). What it leaves out is bookkeeping our stops never read:
    statistics, progress printing, callbacks, a new cost evaluator and four
    penalised costs every iteration (the penalties change only once every
    ``solutions_between_updates`` registrations; the costs are kept until then).

    One addition: with ``empty_patience``, the search gives up once its best
    solution has visited no client for that many iterations. Where a route pays,
    the first iterations find one and the search runs its full course (the same
    routes); where nothing pays (a stalled baseline's tiny scores, most of a
    Table 5 sweep's rounds) it ends after ``empty_patience`` iterations instead of
    all of them. ``penalties`` (load, duration, distance) replace PyVRP's midpoint
    penalties as the penalty manager's start (:func:`initial_penalties`).
    """
    rng = RandomNumberGenerator(seed=seed)
    neighbours = compute_neighbours(data, params.neighbourhood)
    ls = LocalSearch(data, rng, neighbours, PerturbationManager(params.perturbation))
    for op in params.operators:
        if op.supports(data):
            ls.add_operator(op(data))
    pm = PenaltyManager(penalties or params.penalty.midpoint_penalties(data), params.penalty)
    init = initial
    if init is None:
        init = ls(PyVRPSolution.make_random(data, rng), pm.max_cost_evaluator(), exhaustive=True)
    ils = params.ils
    between = params.penalty.solutions_between_updates
    size = ils.history_length
    history: list[PyVRPSolution | None] = [None] * size
    hist_cost: list[int] = [0] * size  # penalised cost of each entry under `version`
    hist_version: list[int] = [-1] * size
    h_idx = 0
    best = curr = init
    cost_eval = pm.cost_evaluator()
    version, registered = 0, 0
    best_cost = cost_eval.cost(best)
    curr_cost = cost_eval.penalised_cost(curr)
    init_cost = curr_cost if curr is init else cost_eval.penalised_cost(init)
    no_improvement = 0
    iteration = 0
    while not stop(best_cost):
        if empty_patience is not None and iteration >= empty_patience \
                and best.num_clients() == 0:
            break  # nothing has paid yet: nothing will
        iteration += 1
        if no_improvement == ils.num_iters_no_improvement:
            history = [None] * size
            hist_version = [-1] * size
            h_idx = 0
            curr = best
            curr_cost = cost_eval.penalised_cost(curr)
            no_improvement = 0
        if registered and registered % between == 0 and registered // between != version:
            version = registered // between  # the penalties were updated: new costs
            cost_eval = pm.cost_evaluator()
            curr_cost = cost_eval.penalised_cost(curr)
            init_cost = cost_eval.penalised_cost(init)
        cand = ls(curr, cost_eval, exhaustive=False)
        pm.register(cand)
        registered += 1
        no_improvement += 1
        cand_true = cost_eval.cost(cand)
        if cand_true < best_cost:
            best, best_cost = cand, cand_true
            no_improvement = 0
            if ils.exhaustive_on_best:
                cand = ls(cand, cost_eval, exhaustive=True)
                if cand.is_feasible():
                    best, best_cost = cand, cost_eval.cost(cand)
        cand_cost = cost_eval.penalised_cost(cand)
        slot = h_idx % size
        late = history[slot]
        if late is None:
            late_cost = init_cost
        else:
            if hist_version[slot] != version:
                hist_cost[slot] = cost_eval.penalised_cost(late)
                hist_version[slot] = version
            late_cost = hist_cost[slot]
        if cand_cost < late_cost or cand_cost < curr_cost:
            curr, curr_cost = cand, cand_cost
        if curr_cost < late_cost or late is None:
            history[slot], hist_cost[slot], hist_version[slot] = curr, curr_cost, version
        h_idx += 1
    return best


def sensing_instance(
    problem: SensingProblem, settings: SolverSettings, round_index: int = 0
) -> Instance | None:
    """The sensing VRPP in PyVRP's terms, or None when no site is worth offering."""
    offered = np.flatnonzero(problem.values > 0)
    depot = np.asarray(problem.depot_km, dtype=float)
    pts = problem.positions_km[offered]
    # drop sites no vehicle can reach and return from within the range
    reach = 2 * np.sqrt(((pts - depot) ** 2).sum(axis=1)) <= problem.max_distance_km
    offered, pts = offered[reach], pts[reach]
    if not offered.size:
        return None
    all_pts = np.vstack([depot, pts])
    dist = _sub_distances(problem, offered)
    clients = [
        Client(location=i + 1, prize=_prize(problem.values[s], problem.cost_per_km), required=False)
        for i, s in enumerate(offered)
    ]
    max_dist = int(math.floor(problem.max_distance_km * DIST_SCALE + 1e-9))
    data = ProblemData(
        locations=[Location(float(x), float(y)) for x, y in all_pts], clients=clients,
        depots=[Depot(location=0)],
        vehicle_types=[VehicleType(num_available=len(problem.vehicles), max_distance=max_dist)],
        distance_matrices=[dist], duration_matrices=[np.zeros_like(dist)],
    )

    def decode(sol: PyVRPSolution) -> Plan:
        routes = [[int(offered[a.idx]) for a in r if a.is_client()] for r in sol.routes()]
        routes += [[] for _ in range(len(problem.vehicles) - len(routes))]
        out = tuple(
            Route(v, tuple(seq), _route_km(problem.positions_km, seq, depot))
            for v, seq in zip(problem.vehicles, routes)
        )
        collected = sum(float(problem.values[s]) for r in out for s in r.sites)
        km = sum(r.distance_km for r in out)
        feasible = bool(sol.is_feasible()) and all(
            r.distance_km <= problem.max_distance_km + 1e-9 for r in out
        )
        return Plan("sensing", out, collected - problem.cost_per_km * km, feasible, round_index)

    params = _params(settings)
    penalties = None
    if settings.penalty_scale is not None:
        penalties = initial_penalties(data, settings.penalty_scale, max_dist, params.penalty)
    finish = None
    if settings.drop_add:
        prizes = _client_prizes(data)

        def finish(sol: PyVRPSolution) -> PyVRPSolution:
            if not sol.is_feasible():
                return sol
            routes = [[a.idx for a in r if a.is_client()] for r in sol.routes()]
            routes += [[] for _ in range(len(problem.vehicles) - len(routes))]
            better = drop_add(dist, prizes, routes, max_dist)
            return sol if better is None else PyVRPSolution(data, [r for r in better if r])
    return Instance(data, decode, params, penalties=penalties, finish=finish)


def _client_prizes(data: ProblemData) -> np.ndarray:
    return np.array([c.prize for c in data.clients()], dtype=np.int64)


def drop_add(dist: np.ndarray, prizes: np.ndarray, routes: list[list[int]],
             max_distance: int) -> list[list[int]] | None:
    """Improve a sensing plan by drop-add moves until none pays; None if none did.

    A move takes at most one client out of a route and puts one unvisited client in
    at its cheapest position in that route, within the range; the best move (largest
    gain in PyVRP's units: prize in, less the detour, less the value of what went
    out) is made first. PyVRP's operators replace a client only in place, so a route
    at its range that should trade one site for another elsewhere on it stays as it
    is (README, "Routing speed": the worst instance of a benchmark sample). Routes are
    lists of client indices (0-based; node ``i + 1`` in ``dist``); ties go to the
    first route, the first client taken out (none first) and the first client put in.
    """
    routes = [list(r) for r in routes]
    changed = False
    while True:
        visited = np.zeros(len(prizes), dtype=bool)
        visited[[c for r in routes for c in r]] = True
        free = np.flatnonzero(~visited)
        if not free.size:
            break
        nodes = free + 1
        best_gain, move = 0, None
        for ri, route in enumerate(routes):
            seq = np.array([0, *(c + 1 for c in route), 0])
            length = int(dist[seq[:-1], seq[1:]].sum())
            for out in range(-1, len(route)):  # -1: nothing out
                kept = seq if out < 0 else np.delete(seq, out + 1)
                legs = dist[kept[:-1], kept[1:]]
                kept_length = int(legs.sum())
                lost = 0 if out < 0 else int(prizes[route[out]]) - (length - kept_length)
                detour = (dist[kept[:-1][None, :], nodes[:, None]]
                          + dist[nodes[:, None], kept[1:][None, :]] - legs[None, :])
                at = detour.argmin(axis=1)
                cheapest = detour[np.arange(len(nodes)), at]
                gain = prizes[free] - cheapest - lost
                gain[kept_length + cheapest > max_distance] = -_INFINITE
                j = int(np.argmax(gain))
                if gain[j] > best_gain:
                    best_gain, move = int(gain[j]), (ri, out, int(free[j]), int(at[j]))
        if move is None:
            break
        ri, out, client, at = move
        kept = [c for i, c in enumerate(routes[ri]) if i != out]
        routes[ri] = kept[:at] + [client] + kept[at:]
        changed = True
    return routes if changed else None


def initial_penalties(data: ProblemData, scale: float, max_distance: int,
                      penalty: PenaltyParams | None = None,
                      ) -> tuple[list[float], float, float]:
    """The penalty manager's start for a range-limited VRPP: PyVRP's midpoint for load
    and duration, and for distance beyond the range ``scale`` times the largest prize per
    unit of the range (both in PyVRP's integer units).

    PyVRP's midpoint (50,000 per unit) is fixed, whatever the prizes: a few hundred
    times the prize per unit of range for BUCB's early rounds, tens of thousands of
    times for a baseline's 0-1 scores. Tied to the prizes, the search starts at the
    same balance between prize and excess distance on every instance (README,
    "Routing speed": on 90 captured 50-site instances, one search of 400 iterations at
    scale 60, the scenarios' default, has the mean gap of two searches of 300 from
    PyVRP's start, the previous default).
    """
    loads, duration, _ = (penalty or PenaltyParams()).midpoint_penalties(data)
    top = max((c.prize for c in data.clients()), default=0)
    return loads, duration, scale * top / max(max_distance, 1)


def solve_sensing(problem: SensingProblem, settings: SolverSettings, round_index: int = 0) -> Plan:
    """Solve the sensing VRPP. Pure: same problem and settings, same plan."""
    instance = sensing_instance(problem, settings, round_index)
    if instance is None:
        empty = tuple(Route(v, (), 0.0) for v in problem.vehicles)
        return Plan("sensing", empty, 0.0, True, round_index)
    if (settings.exact_max_sites is not None and instance.data.num_clients
            <= settings.exact_max_sites and len(problem.vehicles) <= 2):
        dist, _, max_dist = sensing_arrays(instance.data)
        return instance.decode(exact_sensing_solution(instance.data, dist,
                                                      len(problem.vehicles), max_dist))
    if settings.solver == "ils":
        return instance.decode(_orienteering_solution(instance, len(problem.vehicles),
                                                      settings))
    return instance.solve(settings)


def _orienteering_solution(instance: Instance, vehicles: int,
                           settings: SolverSettings) -> PyVRPSolution:
    """The sensing instance solved by :func:`planner.routing.ils.solve_orienteering`: with
    several starts, independent searches from :meth:`SolverSettings.start_seed` (on
    threads: the search runs without the GIL), the most profitable plan kept (ties: the
    first start)."""
    # imported here: numba (about a second to import, and its compiled search) is loaded
    # by the processes that solve, not by every command that imports the planner
    from planner.routing.ils import solve_orienteering

    dist, prizes, max_dist = sensing_arrays(instance.data)

    def search(start: int) -> list[list[int]]:
        return solve_orienteering(dist, prizes, vehicles, max_dist, settings.iterations,
                                  settings.start_seed(start), settings.restart_after,
                                  settings.empty_patience)

    if settings.starts == 1:
        routes = search(0)
    else:
        found = _map_starts(search, settings.starts)
        profits = [_plan_profit(dist, prizes, r) for r in found]
        routes = found[profits.index(max(profits))]  # the first of ties
    return PyVRPSolution(instance.data, [r for r in routes if r])


def sensing_arrays(data: ProblemData) -> tuple[np.ndarray, np.ndarray, int]:
    """A sensing instance's integer distances (node 0 the depot), its clients' prizes and
    the range, as the exact solve and the team-orienteering search take them."""
    return (np.asarray(data.distance_matrix(0), dtype=np.int64), _client_prizes(data),
            data.vehicle_type(0).max_distance)


def _plan_profit(dist: np.ndarray, prizes: np.ndarray, routes: list[list[int]]) -> int:
    """Prizes visited less distance travelled, in PyVRP's units (clients 0-based)."""
    total = 0
    for route in routes:
        if route:
            seq = np.array([0, *(c + 1 for c in route), 0])
            total += int(prizes[route].sum()) - int(dist[seq[:-1], seq[1:]].sum())
    return total


def _subset_paths(dist: np.ndarray) -> np.ndarray:
    """Held-Karp: ``paths[mask, j]``, the shortest path from the depot (node 0) through
    the clients in ``mask`` (bit ``i`` = node ``i + 1``) ending at client ``j``."""
    n = len(dist) - 1
    full = 1 << n
    paths = np.full((full, n), _INFINITE, dtype=np.int64)
    clients = np.arange(n)
    paths[1 << clients, clients] = dist[0, 1:]
    between = dist[1:, 1:]
    masks = np.arange(full)
    size = np.zeros(full, dtype=np.int64)
    for bit in clients:
        size += (masks >> bit) & 1
    for count in range(1, n):
        layer = masks[size == count]
        # cheapest way to go on to client k from each path through `layer` (one source
        # mask per target mask and k, so a plain assignment)
        onward = (paths[layer][:, :, None] + between[None, :, :]).min(axis=1)
        row, k = np.nonzero(((layer[:, None] >> clients[None, :]) & 1) == 0)
        paths[layer[row] | (1 << k), k] = onward[row, k]
    return paths


def _tour(paths: np.ndarray, dist: np.ndarray, mask: int) -> list[int]:
    """The clients of ``mask`` (0-based) in the order of a shortest depot tour."""
    n = paths.shape[1]
    back = dist[1:, 0]
    j = int(np.argmin(paths[mask] + back))
    order = [j]
    while mask & (mask - 1):  # more than one client left
        rest = mask ^ (1 << j)
        via = paths[rest] + dist[1:, j + 1]  # through `rest`, ending at i, then i -> j
        via[[i for i in range(n) if not rest >> i & 1]] = _INFINITE
        mask, j = rest, int(np.argmin(via))
        order.append(j)
    return order[::-1]


def exact_sensing_solution(data: ProblemData, dist: np.ndarray, vehicles: int,
                           max_distance: int) -> PyVRPSolution:
    """The optimum of a small sensing VRPP (one or two vehicles), by enumeration.

    Every subset of the clients gets its shortest depot tour (Held-Karp) and, if that
    is within the range, its profit (prizes less the tour, PyVRP's objective); with two
    vehicles the best subset within each complement (a max over subsets) pairs with it.
    On a dozen sites the local search can stay in a poor arrangement (a 7.5% gap on a
    13-site round, round 22 of seed 5 in a benchmark sample: README, "Routing speed");
    there the optimum costs a few milliseconds. Ties go to the lowest subset, so the plan
    is a function of the data.
    """
    if vehicles not in (1, 2):
        raise RoutingError(f"exact sensing is for one or two vehicles (got {vehicles})")
    n = data.num_clients
    full = 1 << n
    paths = _subset_paths(dist)
    tours = (paths + dist[1:, 0][None, :]).min(axis=1)
    tours[0] = 0
    prizes = _client_prizes(data)
    masks = np.arange(full)
    collected = (((masks[:, None] >> np.arange(n)[None, :]) & 1) * prizes[None, :]).sum(axis=1)
    profit = np.where(tours <= max_distance, collected - tours, -_INFINITE)
    profit[0] = 0
    if vehicles == 1:
        chosen = [int(np.argmax(profit))]
    else:
        within, arg = profit.copy(), masks.copy()  # best subset of each mask, and which
        for bit in range(n):
            has = masks[(masks >> bit) & 1 == 1]
            better = within[has ^ (1 << bit)] > within[has]
            within[has[better]] = within[has[better] ^ (1 << bit)]
            arg[has[better]] = arg[has[better] ^ (1 << bit)]
        first = int(np.argmax(profit + within[(full - 1) ^ masks]))
        chosen = [first, int(arg[(full - 1) ^ first])]
    routes = [_tour(paths, dist, mask) for mask in chosen if mask]
    return PyVRPSolution(data, routes)


def assign_loads_mip(
    copies: tuple[CleaningCopy, ...], weights: np.ndarray, capacity: int, n_veh: int,
    rel_gap: float = 2e-4, node_limit: int = 200,
) -> np.ndarray | None:
    """Which UGV takes which copy, as a multiple-knapsack MIP solved by HiGHS.

    ``max sum value_c x_cv`` s.t. each copy at most once, each tank within
    ``capacity`` (integer loads, as PyVRP sees them), copies only on the UGV
    that may take them. Travel is left out (a unit of load is worth ~25 km of
    travel); PyVRP adds the routes. Deterministic: one thread, a node limit and
    no time limit. HiGHS starts from the tank-by-tank assignment
    (:func:`assign_loads_tanks`) when it fits the integer tanks: measured on 352
    scenario 1-3 cleaning instances (BUCB and ``best``, seeds 200-204), plans as
    good or better in every group (by 0.00-0.25% on average) at 10-45% less time
    than from HiGHS's own start. When that start is provably within ``rel_gap`` of the
    optimum already (:func:`pooled_load_bound`), HiGHS is not run (:func:`_within_gap`).
    Returns the UGV per copy (-1 = none), or None if HiGHS found no solution.
    """
    pairs = [(c, v) for c, cp in enumerate(copies) for v in range(n_veh) if cp.owner in (None, v)]
    n = len(pairs)
    copy_of = np.array([c for c, _ in pairs])
    veh_of = np.array([v for _, v in pairs])
    start = _tank_start(copies, weights, capacity, n_veh, copy_of, veh_of)
    if start is not None and _within_gap(start, copies, copy_of, weights, capacity, n_veh,
                                         rel_gap):
        return _owners(start, len(copies), copy_of, veh_of)
    h = _new_highs()
    # RINS, RENS and the root reduced-cost heuristic took ~60% of the time on the hard
    # (symmetric, near-uniform value per load) 2-UGV cases, in sub-MIPs at the root.
    # Without them the MIP takes half the time (scenario 3: 31.7 against 62.9 ms a call,
    # worst 250 against 471 ms) at a small cost in value (30 captured scenario-2 cleaning
    # plans: 0.10% mean, 2.3% worst, against 0.00% with them); the node limit stays at
    # 200: at 5000 the same values as with them, but calls of up to 1.6 s (README)
    for option, value in (("output_flag", False), ("threads", 1), ("mip_rel_gap", rel_gap),
                          ("mip_max_nodes", node_limit), ("mip_heuristic_run_rins", False),
                          ("mip_heuristic_run_rens", False),
                          ("mip_heuristic_run_root_reduced_cost", False)):
        h.setOptionValue(option, value)
    lp = highspy.HighsLp()
    lp.num_col_, lp.num_row_ = n, n_veh + len(copies)
    lp.sense_ = highspy.ObjSense.kMaximize
    lp.col_cost_ = np.array([copies[c].value for c in copy_of], dtype=float)
    lp.col_lower_, lp.col_upper_ = np.zeros(n), np.ones(n)
    lp.row_lower_ = np.full(lp.num_row_, -highspy.kHighsInf)
    lp.row_upper_ = np.concatenate([np.full(n_veh, float(capacity)), np.ones(len(copies))])
    # column j has two entries: its load in its UGV's tank row, 1 in its copy's row
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.start_ = np.arange(0, 2 * n + 1, 2, dtype=np.int32)
    lp.a_matrix_.index_ = np.column_stack([veh_of, n_veh + copy_of]).ravel().astype(np.int32)
    lp.a_matrix_.value_ = np.column_stack(
        [np.asarray(weights, dtype=float)[copy_of], np.ones(n)]).ravel()
    lp.integrality_ = [highspy.HighsVarType.kInteger] * n
    h.passModel(lp)
    if start is not None:
        incumbent = highspy.HighsSolution()
        incumbent.col_value = start.tolist()
        incumbent.value_valid = True
        h.setSolution(incumbent)
    h.run()
    if h.getInfo().primal_solution_status != 2:  # 2 = kSolutionStatusFeasible
        return None
    return _owners(np.array(h.getSolution().col_value), len(copies), copy_of, veh_of)


def _owners(x, n_copies: int, copy_of: np.ndarray, veh_of: np.ndarray) -> np.ndarray:
    """The MIP's 0/1 columns as the UGV per copy (-1 = none)."""
    taken = np.round(np.asarray(x, dtype=float)).astype(bool)
    owner = np.full(n_copies, -1)
    owner[copy_of[taken]] = veh_of[taken]
    return owner


def pooled_load_bound(copies, weights, capacity: int, n_veh: int) -> float:
    """An upper bound on the load MIP's value that needs no MIP: the LP of one knapsack of
    ``n_veh * capacity`` (Dantzig's bound: copies by value per unit of load, the first that
    does not fit taken in part). Dropping the owners, the split into tanks and integrality
    only loosens the MIP, so no assignment is worth more."""
    values = np.array([c.value for c in copies], dtype=float)
    w = np.asarray(weights, dtype=float)
    order = np.lexsort((np.arange(len(copies)), -values / np.maximum(w, 1e-12)))
    filled = np.cumsum(w[order])
    room = float(n_veh * capacity)
    whole = filled <= room  # a prefix of the order
    bound = float(values[order][whole].sum())
    rest = np.flatnonzero(~whole)
    if rest.size:
        first = order[rest[0]]
        bound += values[first] * (room - float(filled[rest[0]] - w[first])) / w[first]
    return bound


def _within_gap(x: np.ndarray, copies, copy_of: np.ndarray, weights, capacity: int,
                n_veh: int, rel_gap: float) -> bool:
    """Whether the assignment ``x`` (the MIP's columns) is provably within ``rel_gap`` of
    the MIP's optimum (HiGHS's own stopping rule: bound - value <= rel_gap * value) by
    :func:`pooled_load_bound`. Then HiGHS, started from ``x``, would stop at its root, and
    it is not run: on 98 of 270 assignments captured from scenarios 1-3 the shortcut
    holds, and there HiGHS returned ``x`` itself every time (those 98 took 12% of the
    MIP's time)."""
    values = np.array([c.value for c in copies], dtype=float)
    value = float((np.asarray(x, dtype=float) * values[copy_of]).sum())
    bound = pooled_load_bound(copies, weights, capacity, n_veh)
    return value > 0 and bound - value <= rel_gap * value


def _tank_start(copies, weights, capacity: int, n_veh: int, copy_of: np.ndarray,
                veh_of: np.ndarray) -> np.ndarray | None:
    """The tank-by-tank assignment as the MIP's columns (0/1), or None if, in the
    MIP's integer loads, it overfills a tank (its knapsacks round loads to 1/100)."""
    owner = assign_loads_tanks(copies, capacity / LOAD_SCALE, n_veh)
    x = (owner[copy_of] == veh_of).astype(float)
    loads = np.bincount(veh_of, weights=x * np.asarray(weights, dtype=float)[copy_of],
                        minlength=n_veh)
    return x if (loads <= capacity).all() else None


def assign_all_if_they_fit(
    copies: tuple[CleaningCopy, ...], weights: np.ndarray, capacity: int, n_veh: int
) -> np.ndarray | None:
    """Every copy on some UGV by first-fit decreasing, or None if that fails.

    When every copy fits, taking them all is the knapsack optimum, and the MIP
    is not needed (common in the last rounds, when only small residues remain).
    """
    room = np.full(n_veh, int(capacity), dtype=np.int64)
    owner = np.full(len(copies), -1)
    for c, cp in enumerate(copies):  # owned copies can only go to their owner
        if cp.owner is not None:
            room[cp.owner] -= weights[c]
            owner[c] = cp.owner
    if (room < 0).any():
        return None
    shared = sorted((c for c, cp in enumerate(copies) if cp.owner is None),
                    key=lambda c: (-weights[c], c))
    for c in shared:
        v = int(np.argmax(room))
        if room[v] < weights[c]:
            return None
        room[v] -= weights[c]
        owner[c] = v
    return owner


def knapsack(values: np.ndarray, weights: np.ndarray, capacity: int) -> list[int]:
    """Indices of a 0/1 knapsack optimum (integer weights), by dynamic programming."""
    best = np.zeros(capacity + 1)
    take = np.zeros((len(values), capacity + 1), dtype=bool)
    for i, (v, w) in enumerate(zip(values, weights)):
        if w > capacity:
            continue
        cand = np.full(capacity + 1, -np.inf)
        cand[w:] = best[: capacity + 1 - w] + v
        take[i] = cand > best + 1e-9
        best = np.where(take[i], cand, best)
    chosen, c = [], capacity
    for i in range(len(values) - 1, -1, -1):
        if take[i, c]:
            chosen.append(i)
            c -= int(weights[i])
    return chosen[::-1]


def assign_loads_greedy(copies: tuple[CleaningCopy, ...], capacity: float, n_veh: int) -> np.ndarray:
    """The fallback assignment: each tank filled by knapsack in turn, then refilled once."""
    resolution = 100  # knapsack weights in 1/100 load units, rounded up
    weights = np.array([math.ceil(c.demand * resolution - 1e-9) for c in copies])
    values = np.array([c.value for c in copies])
    cap = int(math.floor(capacity * resolution + 1e-9))
    owner_ok = np.array([[c.owner in (None, v) for c in copies] for v in range(n_veh)])
    assigned = np.full(len(copies), -1)
    for _ in range(2):
        for v in range(n_veh):
            assigned[assigned == v] = -1
            allowed = np.flatnonzero((assigned < 0) & owner_ok[v])
            chosen = [int(allowed[i]) for i in knapsack(values[allowed], weights[allowed], cap)]
            assigned[chosen] = v
    return assigned


def assign_loads_tanks(
    copies: tuple[CleaningCopy, ...], capacity: float, n_veh: int, depth: float = 3.0,
) -> np.ndarray:
    """The load assignment for large fleets: each tank filled by an exact 0/1 knapsack in
    turn, then each refilled once (as :func:`assign_loads_greedy`), each knapsack over the
    copies it may take, best value per unit of load first, until their loads add up to
    ``depth`` tanks (the rest could only enter an optimal tank in place of a better copy).
    Measured on the 200-site scenario (8 UGVs): plans within 0.03% of the MIP's (node
    limit 20) at 16 ms, where first fit by value per unit of load was 2% off and the MIP
    (node limit 200) took up to 17 s."""
    resolution = 100  # knapsack weights in 1/100 load units, rounded up
    weights = np.array([math.ceil(c.demand * resolution - 1e-9) for c in copies])
    values = np.array([c.value for c in copies])
    cap = int(math.floor(capacity * resolution + 1e-9))
    density = values / np.maximum(weights, 1)
    order = np.lexsort((np.arange(len(copies)), -density))  # best first, ties by index
    owners = np.array([-1 if c.owner is None else c.owner for c in copies])
    assigned = np.full(len(copies), -1)
    for _ in range(2):
        for v in range(n_veh):
            assigned[assigned == v] = -1
            free = order[(assigned[order] < 0) & ((owners[order] < 0) | (owners[order] == v))]
            reach = np.searchsorted(np.cumsum(weights[free]), depth * cap) + 1
            allowed = np.sort(free[:reach])
            chosen = [int(allowed[i]) for i in knapsack(values[allowed], weights[allowed], cap)]
            assigned[chosen] = v
    return assigned


def _assign_loads(
    copies: tuple[CleaningCopy, ...], weights, capacity: int, n_veh: int, max_columns: int,
) -> np.ndarray:
    """Which UGV takes which copy: all of them if they fit, else the knapsack MIP (HiGHS),
    or, beyond ``max_columns`` (copy, UGV) pairs, tank by tank (:func:`assign_loads_tanks`)."""
    weights = np.asarray(weights, dtype=np.int64)  # PyVRP's integer loads: same feasibility
    owner = assign_all_if_they_fit(copies, weights, capacity, n_veh)
    if owner is not None:
        return owner
    columns = sum(1 if c.owner is not None else n_veh for c in copies)
    if columns > max_columns:
        return assign_loads_tanks(copies, capacity / LOAD_SCALE, n_veh)
    owner = assign_loads_mip(copies, weights, capacity, n_veh)
    if owner is None:
        log.warning("cleaning MIP found no solution; using the greedy knapsack start")
        owner = assign_loads_greedy(copies, capacity / LOAD_SCALE, n_veh)
    return owner


def _insertion_routes(owner: np.ndarray, n_veh: int, points: np.ndarray) -> list[list[int]]:
    """Each UGV's copies (``owner``) in a route by cheapest insertion (points[0]: depot)."""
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


def _warm_start_cleaning(
    copies: tuple[CleaningCopy, ...], weights: list[int], capacity: int, n_veh: int,
    points: np.ndarray, max_columns: int = 1000,
) -> list[list[int]]:
    """A warm start for PyVRP: the loads per UGV, each route by cheapest insertion.

    Cleaning prizes dwarf travel costs, so the cleaning VRPP is nearly a
    multiple knapsack, and PyVRP's local search alone packs the tanks poorly
    within a short budget (about 1% off after 150 iterations, measured; the
    knapsack start brings it within 0.02%). PyVRP then improves the routes.
    """
    owner = _assign_loads(copies, weights, capacity, n_veh, max_columns)
    return _insertion_routes(owner, n_veh, points)


def _solve_cleaning_split(
    problem: CleaningProblem, settings: SolverSettings, round_index: int
) -> Plan:
    """Cleaning for a large fleet: the loads assigned to UGVs first (every copy if all
    fit, else tank by tank: :func:`assign_loads_tanks`), then each UGV's route on
    its own copies by PyVRP (one vehicle, its copies optional, from the cheapest-insertion
    route). Not the knapsack MIP: with eight identical tanks or more its branch and bound
    meets the tanks' symmetry (measured: 5-17 s for some rounds of the 200-site scenario). One PyVRP instance for the whole fleet
    needs one distance matrix per UGV over every copy (notes/PYVRP.md: the profiles that
    keep a UGV off other UGVs' copies), about n_UGV x n_copies^2 integers: 20 UGVs and
    1,500 copies are 360 MB a round. The assignment is where the value is (a unit of load
    is worth about 25 km); PyVRP still orders each route and may drop a visit not worth
    its detour. No UGV gets two copies of a site: owned copies go to their owner only."""
    depot = np.asarray(problem.depot_km, dtype=float)
    n_veh = len(problem.vehicles)
    copies = problem.copies
    sites = np.array([c.site for c in copies])
    all_pts = np.vstack([depot, problem.positions_km[sites]])
    demands = [int(math.ceil(c.demand * LOAD_SCALE - 1e-9)) for c in copies]
    cap = int(math.floor(problem.capacity * LOAD_SCALE + 1e-9))
    owner = assign_all_if_they_fit(copies, np.asarray(demands, dtype=np.int64), cap, n_veh)
    if owner is None:  # the MIP is for small fleets: with many identical tanks it stalls
        owner = assign_loads_tanks(copies, problem.capacity, n_veh)
    starts = _insertion_routes(owner, n_veh, all_pts)
    sequences, feasible = [], True
    for v, start in enumerate(starts):
        seq = start
        if len(start) > 1:
            mine = np.array(start)
            prizes = [_prize(copies[c].value, problem.cost_per_km) for c in mine]
            data = ProblemData(
                locations=[Location(float(x), float(y)) for x, y in all_pts[np.r_[0, mine + 1]]],
                clients=[Client(location=i + 1, delivery=[demands[c]], prize=p, required=False)
                         for i, (c, p) in enumerate(zip(mine, prizes))],
                depots=[Depot(location=0)],
                vehicle_types=[VehicleType(num_available=1, capacity=[cap])],
                distance_matrices=[_sub_distances(problem, sites[mine])],
                duration_matrices=[np.zeros((len(mine) + 1, len(mine) + 1), dtype=np.int64)],
            )
            ratio = max(p / demands[c] for c, p in zip(mine, prizes) if demands[c] > 0)
            penalty = PenaltyParams(max_penalty=max(settings.load_penalty_factor * ratio, 1.0))
            initial = PyVRPSolution(data, [PyVRPRoute(data, list(range(len(mine))), 0)])
            best = iterated_local_search(data, settings.stop(), settings.seed + v,
                                         _params(settings, penalty), initial)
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
                         _route_km(problem.positions_km, seq_sites, depot), loads))
    km = sum(r.distance_km for r in out)
    return Plan("cleaning", tuple(out), collected - problem.cost_per_km * km, feasible,
                round_index)


def cleaning_instance(
    problem: CleaningProblem, settings: SolverSettings, round_index: int = 0,
    warm_start: bool = True,
) -> Instance | None:
    """The cleaning VRPP in PyVRP's terms (per-UGV profiles), or None with nothing to clean."""
    depot = np.asarray(problem.depot_km, dtype=float)
    n_veh = len(problem.vehicles)
    copies = problem.copies
    if not copies:
        return None
    sites = np.array([c.site for c in copies])
    all_pts = np.vstack([depot, problem.positions_km[sites]])
    base = _sub_distances(problem, sites)
    matrices = []
    for v in range(n_veh):
        m = base.copy()
        blocked = [i + 1 for i, c in enumerate(copies) if c.owner is not None and c.owner != v]
        if blocked:
            m[blocked, :] = _UNREACHABLE
            m[:, blocked] = _UNREACHABLE
            m[blocked, blocked] = 0
        matrices.append(m)
    demands = [int(math.ceil(c.demand * LOAD_SCALE - 1e-9)) for c in copies]
    prizes = [_prize(c.value, problem.cost_per_km) for c in copies]
    clients = [
        Client(location=i + 1, delivery=[d], prize=p, required=False)
        for i, (d, p) in enumerate(zip(demands, prizes))
    ]
    cap = int(math.floor(problem.capacity * LOAD_SCALE + 1e-9))
    data = ProblemData(
        locations=[Location(float(x), float(y)) for x, y in all_pts], clients=clients,
        depots=[Depot(location=0)],
        vehicle_types=[VehicleType(num_available=1, capacity=[cap], profile=v)
                       for v in range(n_veh)],
        distance_matrices=matrices,
        duration_matrices=[np.zeros_like(base)] * n_veh,
    )
    # a load penalty a little above the best prize per unit of load keeps the
    # search near feasibility (notes/PYVRP.md)
    ratio = max(p / d for p, d in zip(prizes, demands) if d > 0)
    penalty = PenaltyParams(max_penalty=max(settings.load_penalty_factor * ratio, 1.0))
    initial = None
    if warm_start:
        warm = _warm_start_cleaning(copies, demands, cap, n_veh, all_pts,
                                    settings.mip_max_columns)
        initial = PyVRPSolution(
            data, [PyVRPRoute(data, seq, v) for v, seq in enumerate(warm) if seq]
        )

    def decode(sol: PyVRPSolution) -> Plan:
        per_vehicle: list[list[int]] = [[] for _ in range(n_veh)]
        for r in sol.routes():
            per_vehicle[r.vehicle_type()] = [a.idx for a in r if a.is_client()]
        return _cleaning_plan(problem, per_vehicle, depot, bool(sol.is_feasible()),
                              round_index)

    return Instance(data, decode, _params(settings, penalty), initial)


def solve_cleaning(problem: CleaningProblem, settings: SolverSettings, round_index: int = 0) -> Plan:
    """Solve the cleaning VRPP: knapsack-MIP warm start, then PyVRP. Pure: same input, same plan.

    With ``settings.split_cleaning_from`` UGVs or more, the loads are assigned first and
    each UGV's route is solved on its own (:func:`_solve_cleaning_split`)."""
    split = settings.split_cleaning_from
    if split is not None and len(problem.vehicles) >= split and problem.copies:
        return _solve_cleaning_split(problem, settings, round_index)
    instance = cleaning_instance(problem, settings, round_index)
    if instance is None:
        empty = tuple(Route(v, (), 0.0, ()) for v in problem.vehicles)
        return Plan("cleaning", empty, 0.0, True, round_index)
    return instance.solve(settings)
