"""Polishing a sensing plan: the team-orienteering local search, then drop-and-refill.

Run on the plan each search of ruin and recreate (``planner/routing/sisr.py``) ends with,
on small instances (``[routing.sensing] polish_max_sites``). Ruin and recreate ends now
and then one move short of a better plan where the range binds: one site out, two in
(a 50-site round of the routing benchmark: 1.7% below the reference, docs/routing.md).
The polish makes the moves it lacks, until none pays:

* the local search of ``planner/routing/ils.py`` with every move (best insertions,
  2-opt, relocations, exchanges between routes, drops, replacements of a visited site
  by an unvisited one, pairs of sites inserted side by side);
* drop-and-refill: a visited site taken out and the local search run with it held out
  of the first insertions; kept where the plan gains (first improvement, routes and
  visits in order).

Deterministic (no random choice): the same plan gives the same polished plan. Its local
search scans every route for each move, so it grows with the square of the sites: it
runs on small instances only.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from planner.routing.ils import (
    _FLAGS_BEST,
    _FLAGS_CHAIN,
    _local_search,
    _profit,
    _route_length,
    _saving,
    _take,
)


@njit(cache=True, nogil=True)
def polish_plan(D, P, L, route, rlen):
    """Polish the plan ``route[k, :rlen[k]]`` (nodes of ``D``, 0 the depot; ``P`` the
    nodes' prizes, ``P[0] = 0``; every route within ``L``) in place; returns its profit.
    Never makes the plan worse: every move kept gains."""
    K = route.shape[0]
    n = P.shape[0]
    where = np.full(n, -1, dtype=np.int64)
    length = np.zeros(K, dtype=np.int64)
    for k in range(K):
        for p in range(rlen[k]):
            where[route[k, p]] = k
        length[k] = _route_length(D, route, k, rlen)
    held = np.zeros(n, dtype=np.bool_)
    _local_search(D, P, L, route, rlen, length, where, held, _FLAGS_BEST)
    cur = _profit(P, route, rlen, length)
    r2 = route.copy()
    l2 = rlen.copy()
    len2 = length.copy()
    w2 = where.copy()
    improved = True
    while improved:
        improved = False
        for k in range(K):
            for p in range(rlen[k]):
                r2[:, :] = route
                l2[:] = rlen
                len2[:] = length
                w2[:] = where
                s = _saving(D, r2, k, l2, p)
                held[:] = False
                held[_take(r2, l2, w2, k, p)] = True
                len2[k] -= s
                _local_search(D, P, L, r2, l2, len2, w2, held, _FLAGS_CHAIN)
                value = _profit(P, r2, l2, len2)
                if value > cur:
                    route[:, :] = r2
                    rlen[:] = l2
                    length[:] = len2
                    where[:] = w2
                    _local_search(D, P, L, route, rlen, length, where, held, _FLAGS_BEST)
                    cur = _profit(P, route, rlen, length)
                    improved = True
                    break
            if improved:
                break
    return cur
