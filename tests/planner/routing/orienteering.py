"""Random sensing instances and the plan check shared by the tests of the two compiled
sensing searches (test_ils.py, test_sisr.py)."""

import numpy as np

from planner.routing.problems import SensingProblem
from planner.routing.sensing_exact import exact_sensing_solution
from planner.routing.sensing_ils import plan_profit
from planner.routing.sensing_instance import sensing_arrays, sensing_instance


def random_instance(n: int, seed: int, vehicles: int = 2, range_km: float = 1.5,
                    half_width: float = 0.5):
    """A random sensing instance (scenario 2's area by default), in PyVRP's integer
    units: (problem, instance, dist, prizes, range)."""
    rng = np.random.default_rng(seed)
    problem = SensingProblem(rng.uniform(-half_width, half_width, (n, 2)),
                             rng.uniform(0.05, 1.0, n),
                             tuple(f"uav{k}" for k in range(vehicles)), range_km)
    inst = sensing_instance(problem)
    return (problem, inst, *sensing_arrays(inst.data))


def check_plan(routes, dist, prizes, vehicles, max_dist):
    """One route per vehicle, each within the range, no client twice; the plan's profit."""
    assert len(routes) == vehicles
    seen = [c for r in routes for c in r]
    assert len(seen) == len(set(seen)) and all(0 <= c < len(prizes) for c in seen)
    for r in routes:
        seq = [0, *(c + 1 for c in r), 0]
        assert sum(int(dist[a, b]) for a, b in zip(seq, seq[1:])) <= max_dist
    return plan_profit(dist, prizes, routes)


def assert_optimal_on_small_instances(solve, seed: int) -> None:
    """On 10-12 random sites with one and two UAVs, ``solve(dist, prizes, vehicles, range,
    seed)``'s plan is worth exactly the optimum by enumeration (Held-Karp over every
    subset, PyVRP's integer units)."""
    for vehicles in (1, 2):
        _, inst, dist, prizes, max_dist = random_instance(10 + seed % 3, seed, vehicles)
        routes = solve(dist, prizes, vehicles, max_dist, seed)
        exact = exact_sensing_solution(inst.data, dist, vehicles, max_dist)
        best = [[v.idx for v in r if v.is_client()] for r in exact.routes()]
        assert (check_plan(routes, dist, prizes, vehicles, max_dist)
                == plan_profit(dist, prizes, best))
