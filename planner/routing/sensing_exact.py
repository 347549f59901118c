"""The exact solve of small sensing instances: Held-Karp over every subset of the sites.

With one or two UAVs and at most ``exact_max_sites`` sites offered (a key of every
sensing solver's settings, ``hazmodel/routing.py``; 0 = never), the optimum costs a
few milliseconds and replaces the search (``planner/routing/sensing.py``).
"""

from __future__ import annotations

import numpy as np
from pyvrp import ProblemData
from pyvrp import Solution as PyVRPSolution

from hazmodel.routing import SensingSettings
from planner.errors import RoutingError
from planner.routing.problems import Plan
from planner.routing.pyvrp_data import INFINITE, client_prizes
from planner.routing.sensing_instance import SensingInstance, sensing_arrays


def exact_applies(instance: SensingInstance, settings: SensingSettings) -> bool:
    """Whether ``instance`` is small enough for the exact solve under ``settings``."""
    limit = settings.exact_max_sites
    return bool(limit) and instance.data.num_clients <= limit and instance.vehicles <= 2


class ExactSensing:
    """The optimum by enumeration (:func:`exact_sensing_solution`); the seed is not used."""

    def solve(self, instance: SensingInstance, settings: SensingSettings, seed: int) -> Plan:
        dist, _, max_dist = sensing_arrays(instance.data)
        return instance.decode(exact_sensing_solution(instance.data, dist, instance.vehicles,
                                                      max_dist))


def _subset_paths(dist: np.ndarray) -> np.ndarray:
    """Held-Karp: ``paths[mask, j]``, the shortest path from the depot (node 0) through
    the clients in ``mask`` (bit ``i`` = node ``i + 1``) ending at client ``j``."""
    n = len(dist) - 1
    full = 1 << n
    paths = np.full((full, n), INFINITE, dtype=np.int64)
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
        via[[i for i in range(n) if not rest >> i & 1]] = INFINITE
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
    13-site round, round 22 of seed 5 in a benchmark sample: docs/routing.md);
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
    prizes = client_prizes(data)
    masks = np.arange(full)
    collected = (((masks[:, None] >> np.arange(n)[None, :]) & 1) * prizes[None, :]).sum(axis=1)
    profit = np.where(tours <= max_distance, collected - tours, -INFINITE)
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
