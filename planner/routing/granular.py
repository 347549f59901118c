"""Shared pieces of the compiled sensing searches (``planner/routing/sisr.py``,
``planner/routing/ils.py``): the seeded random stream, and the candidate lists that keep
the moves of a search near each site (granular neighbourhoods).

:func:`checked_instance` refuses what neither search can take. The stream is xorshift64 (13, 7, 17) started from splitmix64 of the seed
(:func:`seed_state`): every draw comes from the seed, so a search repeats exactly on any
machine and in any process.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from planner.errors import RoutingError

BIG = np.int64(1) << np.int64(60)  # above any detour


@njit(cache=True, nogil=True)
def draw(state):
    """xorshift64 (13, 7, 17): the next state, which is also the draw."""
    x = state[0]
    x ^= x << np.uint64(13)
    x ^= x >> np.uint64(7)
    x ^= x << np.uint64(17)
    state[0] = x
    return x


@njit(cache=True, nogil=True)
def randint(state, n):
    return np.int64(draw(state) % np.uint64(n))


@njit(cache=True, nogil=True)
def uniform(state):
    """A draw in (0, 1]."""
    return (np.float64(draw(state) >> np.uint64(11)) + 1.0) / 9007199254740992.0


@njit(cache=True, nogil=True)
def chain_order(D):
    """The clients in nearest-neighbour chain order from the depot: relabelled in that
    order, sites near each other are near each other in memory."""
    n = D.shape[0] - 1
    left = np.ones(n + 1, dtype=np.bool_)
    left[0] = False
    order = np.empty(n, dtype=np.int64)
    cur = 0
    for i in range(n):
        best = BIG
        bj = -1
        for j in range(1, n + 1):
            if left[j] and D[cur, j] < best:
                best = D[cur, j]
                bj = j
        order[i] = bj
        left[bj] = False
        cur = bj
    return order


@njit(cache=True, nogil=True)
def nearest_clients(D, g):
    """The ``g`` nearest clients of every client, nearest first (row 0 unused)."""
    n = D.shape[0] - 1
    nb = np.zeros((n + 1, g), dtype=np.int64)
    dd = np.empty(g, dtype=np.int64)
    for i in range(1, n + 1):
        cnt = 0
        for j in range(1, n + 1):
            if j == i:
                continue
            d = D[i, j]
            if cnt == g and d >= dd[g - 1]:
                continue
            q = cnt if cnt < g else g - 1
            while q > 0 and dd[q - 1] > d:
                dd[q] = dd[q - 1]
                nb[i, q] = nb[i, q - 1]
                q -= 1
            dd[q] = d
            nb[i, q] = j
            if cnt < g:
                cnt += 1
    return nb


@njit(cache=True, nogil=True)
def reverse_lists(nb, n):
    """For every client, the clients whose neighbour lists hold it (CSR: start, items)."""
    g = nb.shape[1]
    start = np.zeros(n + 2, dtype=np.int64)
    for w in range(1, n + 1):
        for t in range(g):
            start[nb[w, t] + 1] += 1
    for v in range(1, n + 2):
        start[v] += start[v - 1]
    fill = start.copy()
    rev = np.zeros(max(1, n * g), dtype=np.int64)
    for w in range(1, n + 1):
        for t in range(g):
            v = nb[w, t]
            rev[fill[v]] = w
            fill[v] += 1
    return start, rev


@njit(cache=True, nogil=True)
def seed_state(seed):
    """A one-element xorshift state from ``seed`` (splitmix64: non-zero, well mixed)."""
    state = np.zeros(1, dtype=np.uint64)
    z = np.uint64(seed) + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    state[0] = (z ^ (z >> np.uint64(31))) | np.uint64(1)
    return state


@njit(cache=True, nogil=True)
def two_opt(D, R, k, m):
    """2-opt within route ``k`` of ``m`` visits (rows of ``R``, the depot at both ends;
    first improvement) until none shortens it: the change of its length (< 0 if any)."""
    total = np.int64(0)
    again = True
    while again:
        again = False
        for a in range(-1, m - 1):
            na = 0 if a < 0 else R[k, a]
            nb = R[k, a + 1]
            for c in range(a + 1, m):
                nc = R[k, c]
                nd = 0 if c + 1 >= m else R[k, c + 1]
                delta = D[na, nc] + D[nb, nd] - D[na, nb] - D[nc, nd]
                if delta < 0:
                    lo, hi = a + 1, c
                    while lo < hi:
                        R[k, lo], R[k, hi] = R[k, hi], R[k, lo]
                        lo += 1
                        hi -= 1
                    total += delta
                    again = True
                    break
            if again:
                break
    return total


def checked_instance(dist, prizes, vehicles: int, max_distance: int,
                     empty_patience: int | None) -> tuple[np.ndarray, np.ndarray]:
    """``dist`` and ``prizes`` as arrays, after the checks both searches make: an
    ``(n + 1) x (n + 1)`` matrix for ``n`` prizes, integers >= 0, a vehicle, a range >= 0,
    ``empty_patience`` None or >= 1. Raises :class:`~planner.errors.RoutingError`."""
    D = np.asarray(dist)
    p = np.asarray(prizes)
    n = p.shape[0] if p.ndim == 1 else -1
    if n < 0 or D.shape != (n + 1, n + 1):
        raise RoutingError(f"dist must be (n + 1) x (n + 1) for n = len(prizes) clients "
                           f"(got {D.shape} and {p.shape})")
    if not (np.issubdtype(D.dtype, np.integer) and np.issubdtype(p.dtype, np.integer)):
        raise RoutingError("dist and prizes must be integers (PyVRP's units)")
    if (D < 0).any() or (p < 0).any():
        raise RoutingError("dist and prizes must be >= 0")
    if vehicles < 1:
        raise RoutingError(f"vehicles must be >= 1 (got {vehicles})")
    if max_distance < 0:
        raise RoutingError(f"max_distance must be >= 0 (got {max_distance})")
    if empty_patience is not None and empty_patience < 1:
        raise RoutingError(f"empty_patience must be >= 1 (got {empty_patience})")
    return D, p
