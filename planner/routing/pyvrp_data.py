"""The VRPPs in PyVRP's integer units: distances, prizes and loads.

PyVRP works in integers: distances are scaled by :data:`DIST_SCALE` per km and rounded
up (an integer-feasible route is feasible in km), prizes by the same factor over the
cost per km (:func:`prize_units`), loads by :data:`LOAD_SCALE` (demands up,
:func:`demand_units`; capacity down, :func:`capacity_units`). A layout's distances are
computed once (:func:`site_distances`) and each round's instance takes its rows.
"""

from __future__ import annotations

import math
import threading

import numpy as np
from pyvrp import ProblemData

DIST_SCALE = 10_000  # integer distance units per km
LOAD_SCALE = 1_000  # integer load units per hazard unit
UNREACHABLE = 10**12  # distance of an edge a vehicle's profile may not use
INFINITE = 2**61  # an integer cost above any sum of distances and prizes


def distance_matrix(points: np.ndarray) -> np.ndarray:
    """Euclidean distances (km) between every pair of ``points``."""
    diff = points[:, None, :] - points[None, :, :]
    return np.sqrt((diff**2).sum(axis=-1))


def int_distances(km: np.ndarray) -> np.ndarray:
    """Distances in PyVRP's units, rounded up."""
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
    full = int_distances(distance_matrix(np.vstack([depot, positions_km])))
    full.setflags(write=False)
    with _site_matrix_lock:
        while len(_site_matrices) >= 4:
            _site_matrices.pop(next(iter(_site_matrices)))
        _site_matrices[key] = full
    return full


def sub_distances(problem, sites: np.ndarray) -> np.ndarray:
    """The integer distance matrix of the depot and ``sites`` (repeats allowed): rows of
    the problem's travel matrix (paths around no-go zones) when it has one."""
    idx = np.concatenate([[0], np.asarray(sites, dtype=np.int64) + 1])
    if problem.travel is not None:
        return problem.travel.units[np.ix_(idx, idx)]
    return site_distances(problem.positions_km, problem.depot_km)[np.ix_(idx, idx)]


def sub_km(problem, sites: np.ndarray) -> np.ndarray | None:
    """The km matrix of the depot and ``sites`` on the problem's travel (None without one:
    straight lines, computed where they are needed, as before)."""
    if problem.travel is None:
        return None
    idx = np.concatenate([[0], np.asarray(sites, dtype=np.int64) + 1])
    return problem.travel.km[np.ix_(idx, idx)]


def route_length(problem, sequence: list[int]) -> float:
    """The length (km) of a route of ``problem`` through the sites ``sequence``: on its
    travel matrix, or the straight legs (:func:`route_km`)."""
    if problem.travel is not None:
        return problem.travel.route_km(sequence)
    return route_km(problem.positions_km, sequence, np.asarray(problem.depot_km, dtype=float))


def prize_units(value: float, cost_per_km: float) -> int:
    """A visit value as a PyVRP prize: in units of distance at ``cost_per_km``."""
    return max(int(round(value / cost_per_km * DIST_SCALE)), 0)


def client_prizes(data: ProblemData) -> np.ndarray:
    """The prizes of an instance's clients, in client order."""
    return np.array([c.prize for c in data.clients()], dtype=np.int64)


def demand_units(demand: float) -> int:
    """A planned load in PyVRP's units, rounded up."""
    return int(math.ceil(demand * LOAD_SCALE - 1e-9))


def capacity_units(capacity: float) -> int:
    """A tank in PyVRP's units, rounded down."""
    return int(math.floor(capacity * LOAD_SCALE + 1e-9))


def route_km(points: np.ndarray, sequence: list[int], depot: np.ndarray) -> float:
    """The length (km) of the route from ``depot`` through ``points[sequence]`` and back."""
    if not sequence:
        return 0.0
    path = np.vstack([depot, points[sequence], depot])
    return float(np.sqrt((np.diff(path, axis=0) ** 2).sum(axis=1)).sum())
