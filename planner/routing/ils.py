"""The sensing VRPP as a team orienteering problem, by an iterated local search compiled
with numba (the sensing default: ``[routing.sensing] solver = "ils"``, run by
``planner/routing/sensing_ils.py``).

The problem (docs/method.md, VRPP, sensing): ``K`` routes from the depot and back, each at
most ``L`` long, at most one visit per site; maximise the prizes of the sites visited
less the distance flown. Everything is in PyVRP's integer units (the instance
:func:`planner.routing.sensing_instance.sensing_instance` builds): ``dist`` is
``(n + 1) x (n + 1)`` with node 0 the depot and node ``i + 1`` client ``i``; ``prizes``
are the clients'.

The search (:func:`solve_orienteering`):

* a start by best insertion (prize less detour, within the range) and the local search;
* every iteration, a shake: ``S`` consecutive visits out of each route from a random
  position (``S`` grows by one each iteration without a new best, back to one past half
  the shortest route or on a new best, as in Vansteenwegen et al.'s ILS for the team
  orienteering problem, 2009), and the local search again, the shaken sites held out
  of its first insertions;
* the local search: best insertions until none pays, 2-opt within a route, a site moved
  to its cheapest place in any route (distance), sites whose detour exceeds their prize
  dropped; on every new best also exchanges of two sites between routes and the best
  replacement of a visited site by an unvisited one anywhere in its route (drop-add);
* after ``restart_after`` iterations without a new best, a fresh start: each route from
  one random site, then the local search (the best plan so far is kept). The searches
  that miss a 50-site round by most end in another region of the area than the best
  plan (docs/routing.md); the fresh starts reach it.

Iteration-based and seeded (xorshift64, its state in an array): the same input gives the
same routes on any machine, in any process. Compiled once per machine (numba's cache in
``planner/__pycache__``; a few seconds the first time) and run without the GIL, so
several searches run side by side on threads.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from planner.errors import RoutingError
from planner.routing.granular import checked_instance, randint, seed_state, two_opt

_BIG = np.int64(1) << np.int64(60)  # above any detour
_FLAGS_CHAIN = 0  # the iterations' local search: insert, 2-opt, relocate, drop
_SWAP, _REPLACE, _PAIR = 1, 2, 4  # added on a new best
_FLAGS_BEST = _SWAP | _REPLACE | _PAIR


@njit(cache=True, nogil=True)
def _route_length(D, route, k, rlen):
    m = rlen[k]
    if m == 0:
        return np.int64(0)
    s = D[0, route[k, 0]]
    for p in range(1, m):
        s += D[route[k, p - 1], route[k, p]]
    return s + D[route[k, m - 1], 0]


@njit(cache=True, nogil=True)
def _cheapest_place(D, route, k, rlen, j, skip):
    """The cheapest insertion of node ``j`` into route ``k`` with its position ``skip`` left
    out (-1: none): (added distance, position in the route without ``skip``)."""
    best = _BIG
    at = -1
    prev = 0
    q = 0
    for p in range(rlen[k]):
        if p == skip:
            continue
        node = route[k, p]
        extra = D[prev, j] + D[j, node] - D[prev, node]
        if extra < best:
            best, at = extra, q
        prev = node
        q += 1
    extra = D[prev, j] + D[j, 0] - D[prev, 0]
    if extra < best:
        best, at = extra, q
    return best, at


@njit(cache=True, nogil=True)
def _saving(D, route, k, rlen, p):
    """The distance saved by taking position ``p`` out of route ``k``."""
    a = route[k, p - 1] if p > 0 else 0
    b = route[k, p + 1] if p + 1 < rlen[k] else 0
    i = route[k, p]
    return D[a, i] + D[i, b] - D[a, b]


@njit(cache=True, nogil=True)
def _put(route, rlen, where, k, p, j):
    for q in range(rlen[k], p, -1):
        route[k, q] = route[k, q - 1]
    route[k, p] = j
    rlen[k] += 1
    where[j] = k


@njit(cache=True, nogil=True)
def _take(route, rlen, where, k, p):
    j = route[k, p]
    for q in range(p, rlen[k] - 1):
        route[k, q] = route[k, q + 1]
    rlen[k] -= 1
    where[j] = -1
    return j


@njit(cache=True, nogil=True)
def _two_opt(D, route, k, rlen, length):
    """2-opt within route ``k`` (first improvement) until none shortens it."""
    delta = two_opt(D, route, k, rlen[k])
    length[k] += delta
    return delta < 0


@njit(cache=True, nogil=True)
def _insert_best(D, P, L, route, rlen, length, where, held):
    """Best insertions (largest prize less detour, within the range; not ``held``) until
    none pays. Each site's cheapest place per route is kept, and only the route that
    changed is searched again after an insertion."""
    K = route.shape[0]
    n = P.shape[0]
    extra = np.empty((n, K), dtype=np.int64)
    at = np.empty((n, K), dtype=np.int64)
    for j in range(1, n):
        if where[j] < 0 and not held[j]:
            for k in range(K):
                extra[j, k], at[j, k] = _cheapest_place(D, route, k, rlen, j, -1)
    changed = False
    while True:
        gain = np.int64(0)
        bj, bk = -1, -1
        for j in range(1, n):
            if where[j] >= 0 or held[j]:
                continue
            for k in range(K):
                if length[k] + extra[j, k] <= L and P[j] - extra[j, k] > gain:
                    gain = P[j] - extra[j, k]
                    bj, bk = j, k
        if bj < 0:
            return changed
        _put(route, rlen, where, bk, at[bj, bk], bj)
        length[bk] += extra[bj, bk]
        changed = True
        for j in range(1, n):
            if where[j] < 0 and not held[j]:
                extra[j, bk], at[j, bk] = _cheapest_place(D, route, bk, rlen, j, -1)


@njit(cache=True, nogil=True)
def _insert_pair(D, P, L, route, rlen, length, where):
    """The best insertion of two unvisited sites side by side on one edge, if it pays:
    two sites that each cost more than they pay alone can pay together (first of all
    into an empty route)."""
    K = route.shape[0]
    n = P.shape[0]
    gain = np.int64(0)
    bk, bp, bi, bj, be = -1, -1, -1, -1, np.int64(0)
    for k in range(K):
        for p in range(rlen[k] + 1):
            a = route[k, p - 1] if p > 0 else 0
            b = route[k, p] if p < rlen[k] else 0
            room = L - length[k] + D[a, b]
            for i in range(1, n):
                if where[i] >= 0 or D[a, i] > room:
                    continue
                for j in range(1, n):
                    if j == i or where[j] >= 0 or P[i] + P[j] <= gain:
                        continue
                    extra = D[a, i] + D[i, j] + D[j, b] - D[a, b]
                    if length[k] + extra <= L and P[i] + P[j] - extra > gain:
                        gain = P[i] + P[j] - extra
                        bk, bp, bi, bj, be = k, p, i, j, extra
    if bk < 0:
        return False
    _put(route, rlen, where, bk, bp, bi)
    _put(route, rlen, where, bk, bp + 1, bj)
    length[bk] += be
    return True


@njit(cache=True, nogil=True)
def _replace_best(D, P, L, route, rlen, length, where):
    """The best replacement of a visited site by an unvisited one at its cheapest place
    in the same route, if it pays (drop-add)."""
    K = route.shape[0]
    gain = np.int64(0)
    bk, bp, bj, bq, bdelta = -1, -1, -1, -1, np.int64(0)
    for k in range(K):
        for p in range(rlen[k]):
            i = route[k, p]
            s = _saving(D, route, k, rlen, p)
            for j in range(1, P.shape[0]):
                if where[j] >= 0 or P[j] - P[i] + s <= gain:
                    continue  # visited, or cannot pay more even with no detour
                extra, q = _cheapest_place(D, route, k, rlen, j, p)
                if length[k] - s + extra <= L and P[j] - P[i] + s - extra > gain:
                    gain = P[j] - P[i] + s - extra
                    bk, bp, bj, bq, bdelta = k, p, j, q, extra - s
    if bk < 0:
        return False
    _take(route, rlen, where, bk, bp)
    _put(route, rlen, where, bk, bq, bj)
    length[bk] += bdelta
    return True


@njit(cache=True, nogil=True)
def _drop_unpaid(D, P, route, rlen, length, where):
    """Take out every visit whose detour exceeds its prize."""
    changed = False
    for k in range(route.shape[0]):
        p = 0
        while p < rlen[k]:
            s = _saving(D, route, k, rlen, p)
            if s > P[route[k, p]]:
                _take(route, rlen, where, k, p)
                length[k] -= s
                changed = True
            else:
                p += 1
    return changed


@njit(cache=True, nogil=True)
def _relocate(D, L, route, rlen, length, where):
    """Move one visit to its cheapest place in any route, its own included, if that
    shortens the plan (first improvement)."""
    K = route.shape[0]
    for k in range(K):
        for p in range(rlen[k]):
            i = route[k, p]
            s = _saving(D, route, k, rlen, p)
            for r in range(K):
                extra, q = _cheapest_place(D, route, r, rlen, i, p if r == k else -1)
                if extra < s and (r == k or length[r] + extra <= L):
                    _take(route, rlen, where, k, p)
                    _put(route, rlen, where, r, q, i)
                    length[k] -= s
                    length[r] += extra
                    return True
    return False


@njit(cache=True, nogil=True)
def _exchange(D, L, route, rlen, length, where):
    """Exchange two visits of different routes in place if that shortens the plan
    (first improvement)."""
    K = route.shape[0]
    for k in range(K):
        for r in range(k + 1, K):
            for p in range(rlen[k]):
                i = route[k, p]
                a = route[k, p - 1] if p > 0 else 0
                b = route[k, p + 1] if p + 1 < rlen[k] else 0
                for q in range(rlen[r]):
                    j = route[r, q]
                    c = route[r, q - 1] if q > 0 else 0
                    d = route[r, q + 1] if q + 1 < rlen[r] else 0
                    dk = D[a, j] + D[j, b] - D[a, i] - D[i, b]
                    dr = D[c, i] + D[i, d] - D[c, j] - D[j, d]
                    if dk + dr < 0 and length[k] + dk <= L and length[r] + dr <= L:
                        route[k, p], route[r, q] = j, i
                        where[i], where[j] = r, k
                        length[k] += dk
                        length[r] += dr
                        return True
    return False


@njit(cache=True, nogil=True)
def _local_search(D, P, L, route, rlen, length, where, held, flags):
    """Insertions first (the ``held`` sites left out), then every move until none pays."""
    _insert_best(D, P, L, route, rlen, length, where, held)
    held[:] = False
    while True:
        changed = False
        for k in range(route.shape[0]):
            changed |= _two_opt(D, route, k, rlen, length)
        while _relocate(D, L, route, rlen, length, where):
            changed = True
        while flags & _SWAP and _exchange(D, L, route, rlen, length, where):
            changed = True
        changed |= _drop_unpaid(D, P, route, rlen, length, where)
        changed |= _insert_best(D, P, L, route, rlen, length, where, held)
        if flags & _REPLACE:
            changed |= _replace_best(D, P, L, route, rlen, length, where)
        if not changed and flags & _PAIR:
            changed |= _insert_pair(D, P, L, route, rlen, length, where)
        if not changed:
            return


@njit(cache=True, nogil=True)
def _profit(P, route, rlen, length):
    s = np.int64(0)
    for k in range(route.shape[0]):
        for p in range(rlen[k]):
            s += P[route[k, p]]
        s -= length[k]
    return s


@njit(cache=True, nogil=True)
def _fresh_start(D, L, route, rlen, length, where, state):
    """Empty every route, then put one random site that fits in each."""
    n = where.shape[0]
    rlen[:] = 0
    length[:] = 0
    where[:] = -1
    for k in range(route.shape[0]):
        for _ in range(20):  # a few draws: sites beyond the range are dropped by the check
            j = 1 + randint(state, n - 1)
            if where[j] < 0 and D[0, j] + D[j, 0] <= L:
                _put(route, rlen, where, k, 0, j)
                length[k] = D[0, j] + D[j, 0]
                break


@njit(cache=True, nogil=True)
def _search(D, P, K, L, iterations, seed, restart_after, empty_patience):
    n = P.shape[0]
    route = np.zeros((K, n), dtype=np.int64)
    rlen = np.zeros(K, dtype=np.int64)
    length = np.zeros(K, dtype=np.int64)
    where = np.full(n, -1, dtype=np.int64)
    held = np.zeros(n, dtype=np.bool_)
    state = seed_state(seed)
    _local_search(D, P, L, route, rlen, length, where, held, _FLAGS_BEST)
    best_route, best_rlen = route.copy(), rlen.copy()
    best = _profit(P, route, rlen, length)
    size = 1
    stale = 0
    for it in range(iterations):
        if empty_patience > 0 and it >= empty_patience and best_rlen.sum() == 0:
            break  # nothing has paid: nothing will
        for k in range(K):  # the shake
            m = rlen[k]
            if m == 0:
                continue
            start = randint(state, m)
            for _ in range(min(size, m)):
                held[_take(route, rlen, where, k, start if start < rlen[k] else 0)] = True
            length[k] = _route_length(D, route, k, rlen)
        _local_search(D, P, L, route, rlen, length, where, held, _FLAGS_CHAIN)
        value = _profit(P, route, rlen, length)
        if value > best:  # a new best: the full local search on it
            _local_search(D, P, L, route, rlen, length, where, held, _FLAGS_BEST)
            value = _profit(P, route, rlen, length)
            best = value
            best_route[:, :] = route
            best_rlen[:] = rlen
            size = 1
            stale = 0
            continue
        stale += 1
        size += 1
        if size > max(1, rlen.min() // 2):
            size = 1
        if restart_after > 0 and stale % restart_after == 0:
            _fresh_start(D, L, route, rlen, length, where, state)
            _local_search(D, P, L, route, rlen, length, where, held, _FLAGS_CHAIN)
            size = 1
    return best_route, best_rlen


def solve_orienteering(dist, prizes, vehicles: int, max_distance: int, iterations: int,
                       seed: int = 0, restart_after: int = 25,
                       empty_patience: int | None = None) -> list[list[int]]:
    """The best plan found in ``iterations`` iterations: one route per vehicle, each a list
    of client indices (0-based; node ``i + 1`` of ``dist``), every route within
    ``max_distance``. Pure: the same arguments give the same routes.

    ``restart_after``: iterations without a new best before a fresh start (0: never).
    ``empty_patience``: stop once the best plan has visited nothing for that many
    iterations (None: never). Raises :class:`~planner.errors.RoutingError` on bad input.
    """
    D, p = checked_instance(dist, prizes, vehicles, max_distance, empty_patience)
    n = p.shape[0]
    if iterations < 0 or restart_after < 0:
        raise RoutingError("iterations, restart_after and max_distance must be >= 0 (got "
                           f"{iterations}, {restart_after}, {max_distance})")
    if n == 0:
        return [[] for _ in range(vehicles)]
    route, rlen = _search(np.ascontiguousarray(D, dtype=np.int64),
                          np.concatenate([[0], p]).astype(np.int64), int(vehicles),
                          np.int64(max_distance), int(iterations), int(seed) & (2**63 - 1),
                          int(restart_after), int(empty_patience or 0))
    return [[int(x) - 1 for x in route[k, :rlen[k]]] for k in range(vehicles)]


def warm_up() -> None:
    """Compile the search now (or load it from numba's cache): a tiny instance solved once,
    so that the first real solve, or a process started right after, does not wait for the
    compiler (a few seconds on a fresh install)."""
    dist = np.array([[0, 2, 3], [2, 0, 2], [3, 2, 0]], dtype=np.int64)
    solve_orienteering(dist, np.array([5, 5], dtype=np.int64), 2, 8, 2, 0, 1, 1)
