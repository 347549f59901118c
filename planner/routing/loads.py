"""Which UGV takes which cleaning copy: the load assignment of the cleaning VRPP.

Cleaning prizes dwarf travel costs (a unit of load is worth about 25 km), so the
cleaning VRPP is nearly a multiple knapsack. :func:`assign_loads` chooses the method:

* every copy, when all fit (:func:`assign_all_if_they_fit`, first fit decreasing);
* the multiple-knapsack MIP (:func:`assign_loads_mip`, HiGHS), started from the
  tank-by-tank assignment and not run when that start is provably within its gap
  (:func:`pooled_load_bound`);
* tank by tank (:func:`assign_loads_tanks`: an exact 0/1 :func:`knapsack` per tank) beyond
  ``[routing.cleaning] mip_max_columns`` (copy, UGV) pairs, and for large fleets;
* the greedy knapsacks (:func:`assign_loads_greedy`) if HiGHS finds nothing.

Loads are in PyVRP's integer units (``planner/routing/pyvrp_data.py``) where the routes
must be feasible as PyVRP sees them; the knapsacks round loads to 1/100.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import threading

import highspy
import numpy as np

from planner.routing.problems import CleaningCopy
from planner.routing.pyvrp_data import LOAD_SCALE

log = logging.getLogger(__name__)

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
    # 200: at 5000 the same values as with them, but calls of up to 1.6 s (benchmarks/routing.py)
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


def assign_loads(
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
