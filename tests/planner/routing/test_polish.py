"""Polishing a sensing plan (planner/routing/polish.py): the move ruin and recreate lacks
(one site out, two in) made, never a plan made worse, the same plan for the same input,
and the polish on the plans of solve_strings."""

import numpy as np
import pytest

from planner.routing.polish import polish_plan
from planner.routing.sensing_ils import plan_profit
from planner.routing.sisr import solve_strings
from tests.planner.routing.orienteering import check_plan, random_instance


def _layout(routes, n_clients):
    """Routes of 0-based clients as polish_plan's arrays (nodes, 0 the depot)."""
    route = np.zeros((len(routes), n_clients + 1), dtype=np.int64)
    rlen = np.zeros(len(routes), dtype=np.int64)
    for k, r in enumerate(routes):
        route[k, :len(r)] = [c + 1 for c in r]
        rlen[k] = len(r)
    return route, rlen


def _polished(dist, prizes, routes, max_dist):
    route, rlen = _layout(routes, len(prizes))
    P = np.concatenate([[0], prizes]).astype(np.int64)
    value = polish_plan(np.ascontiguousarray(dist, dtype=np.int64), P, np.int64(max_dist),
                        route, rlen)
    out = [[int(x) - 1 for x in route[k, :rlen[k]]] for k in range(len(routes))]
    return out, int(value)


def test_one_site_out_and_two_in_where_the_range_binds():
    """One UAV, range 10: the plan that flies to A (prize 100, 10 out and back) leaves no
    room for B and C (70 each, 10 for the two); no replacement of A by one site pays (B
    alone: 62), and no pair fits beside A: the polish takes A out and puts B and C in
    (130 against 90)."""
    dist = np.array([[0, 5, 4, 5], [5, 0, 6, 7], [4, 6, 0, 1], [5, 7, 1, 0]], dtype=np.int64)
    prizes = np.array([100, 70, 70], dtype=np.int64)
    start = [[0]]
    assert check_plan(start, dist, prizes, 1, 10) == 90
    routes, value = _polished(dist, prizes, start, 10)
    assert sorted(routes[0]) == [1, 2]
    assert value == check_plan(routes, dist, prizes, 1, 10) == 140 - 10  # B, C: 4 + 1 + 5


@pytest.mark.parametrize("seed", range(5))
def test_the_polish_never_makes_a_plan_worse_and_repeats(seed):
    """Plans of ruin and recreate cut short (0, 20, 200 iterations) on 30-60 random sites
    with 1-3 UAVs: the polished plan within the range, no site twice, worth at least the
    plan it started from (its returned value is its profit), and the same for the same
    input."""
    rng = np.random.default_rng(seed)
    n, vehicles = int(rng.integers(30, 61)), int(rng.integers(1, 4))
    _, _, dist, prizes, max_dist = random_instance(n, 100 + seed, vehicles)
    for iterations in (0, 20, 200):
        routes = solve_strings(dist, prizes, vehicles, max_dist, iterations, seed)
        before = check_plan(routes, dist, prizes, vehicles, max_dist)
        polished, value = _polished(dist, prizes, routes, max_dist)
        assert value == check_plan(polished, dist, prizes, vehicles, max_dist) >= before
        assert _polished(dist, prizes, routes, max_dist) == (polished, value)


def test_solve_strings_polishes_its_best_plan_when_asked():
    """solve_strings(..., polish=True) is the search's plan polished: worth at least the
    unpolished plan, and better on some of 20 random 50-site instances searched briefly
    (the start alone: the moves the start lacks)."""
    gains = 0
    for seed in range(20):
        _, _, dist, prizes, max_dist = random_instance(50, 200 + seed, 2)
        plain = solve_strings(dist, prizes, 2, max_dist, 0, seed)
        polished = solve_strings(dist, prizes, 2, max_dist, 0, seed, polish=True)
        a = check_plan(plain, dist, prizes, 2, max_dist)
        b = check_plan(polished, dist, prizes, 2, max_dist)
        assert b >= a
        assert b == plan_profit(dist, prizes, _polished(dist, prizes, plain, max_dist)[0])
        gains += b > a
    assert gains > 0
