"""The sensing VRPP as a team orienteering problem, by ruin and recreate with string
removals (the sensing default: ``[routing.sensing] solver = "sisr"``, run by
``planner/routing/sensing_sisr.py``).

The problem (docs/method.md, VRPP, sensing): ``K`` routes from the depot and back, each
at most ``L`` long, at most one visit per site; maximise the prizes of the sites visited
less the distance flown. Everything is in PyVRP's integer units (the instance
:func:`planner.routing.sensing_instance.sensing_instance` builds): ``dist`` is
``(n + 1) x (n + 1)`` with node 0 the depot and node ``i + 1`` client ``i``.

The search (:func:`solve_strings`), after Christiaens and Vanden Berghe's slack induction
by string removals (SISR, Transportation Science 2020), made for prizes:

* a start by best insertion (prize less detour, within the range), each site's
  cheapest place looked for next to its ``neighbours`` nearest sites only;
* every iteration, a ruin: strings of consecutive visits (on average ``mean_removed``
  sites, at most ``max_string`` in one string) out of the routes that visit the sites
  nearest a random site; a recreate: the removed sites and the unvisited sites near the
  seed, by prize, at random or nearest the seed first, each at its cheapest place next
  to a visited neighbour (or an empty route, or the depot) if its prize pays for the
  detour, else with an unvisited neighbour in an empty route if the two pay for the
  round trip; 2-opt on every route it changed, and a second insertion pass;
* the change accepted by simulated annealing (the temperature from 3 to 0.3 times the
  mean prize, geometric over the iterations), the best plan kept.

Every iteration touches only the routes near its seed, and every insertion looks only at
the places next to a site's neighbours: an iteration costs about the same at 50 sites as
at 1,000, so the iterations the solver gives it (``planner/routing/sensing_sisr.py``)
scale with the sites. (The iterated local search of ``planner/routing/ils.py`` runs
first-improvement moves over every route, restarted from the first route after each
move: its local search grows with the square of the sites and the routes, 17 s for
its start alone on a 1,000-site round with 40 UAVs.)

Iteration-based and seeded (xorshift64, its state in an array): the same input gives the
same routes on any machine, in any process. Compiled once per machine (numba's cache in
``planner/__pycache__``) and run without the GIL, so several searches run on threads.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from planner.errors import RoutingError
from planner.routing.granular import (
    BIG,
    chain_order,
    checked_instance,
    nearest_clients,
    randint,
    reverse_lists,
    seed_state,
    two_opt,
    uniform,
)

_T_START, _T_END = 3.0, 0.3  # the annealing temperatures, in mean prizes
_BLINK = 0.01  # the chance that an insertion skips a place it looks at (SISR's blinks)


@njit(cache=True, nogil=True)
def _refresh(D, P, R, rlen, rdist, rprize, where, pos, k):
    """Route ``k``'s length, prize and its sites' places, from its sequence."""
    s = np.int64(0)
    prize = np.int64(0)
    prev = 0
    for p in range(rlen[k]):
        j = R[k, p]
        s += D[prev, j]
        where[j] = k
        pos[j] = p
        prize += P[j]
        prev = j
    rdist[k] = s + D[prev, 0]
    rprize[k] = prize


@njit(cache=True, nogil=True)
def _best_place(D, L, R, rlen, rdist, where, pos, nb, w, near_depot, state, blink):
    """The cheapest feasible insertion of client ``w`` next to a visited neighbour, next to
    the depot (if ``w`` is nearer it than its farthest neighbour) or into an empty route:
    (added distance, route, position); route -1 when none fits."""
    K = R.shape[0]
    be, bk, bp = BIG, -1, -1
    for t in range(nb.shape[1]):
        v = nb[w, t]
        k = where[v]
        if k < 0:
            continue
        p = pos[v]
        a = R[k, p - 1] if p > 0 else 0
        b = R[k, p + 1] if p + 1 < rlen[k] else 0
        e = D[a, w] + D[w, v] - D[a, v]
        if e < be and rdist[k] + e <= L and (blink <= 0 or uniform(state) > blink):
            be, bk, bp = e, k, p
        e = D[v, w] + D[w, b] - D[v, b]
        if e < be and rdist[k] + e <= L and (blink <= 0 or uniform(state) > blink):
            be, bk, bp = e, k, p + 1
    empty = True
    for k in range(K):
        m = rlen[k]
        if m == 0:
            if empty:  # one empty route is as good as another
                empty = False
                e = D[0, w] + D[w, 0]
                if e < be and e <= L:
                    be, bk, bp = e, k, 0
            continue
        if not near_depot[w]:
            continue
        f = R[k, 0]
        e = D[0, w] + D[w, f] - D[0, f]
        if e < be and rdist[k] + e <= L:
            be, bk, bp = e, k, 0
        f = R[k, m - 1]
        e = D[f, w] + D[w, 0] - D[f, 0]
        if e < be and rdist[k] + e <= L:
            be, bk, bp = e, k, m
    return be, bk, bp


@njit(cache=True, nogil=True)
def _put(R, rlen, k, p, j):
    for q in range(rlen[k], p, -1):
        R[k, q] = R[k, q - 1]
    R[k, p] = j
    rlen[k] += 1


@njit(cache=True, nogil=True)
def _two_opt(D, R, rlen, k):
    """2-opt within route ``k`` (first improvement) until none shortens it."""
    return two_opt(D, R, k, rlen[k]) < 0


@njit(cache=True, nogil=True)
def _touch(R, rlen, rdist, rprize, k, touched, tlist, nt, BR, Blen, Bval):
    """Note route ``k`` as changed by this iteration, with a copy to roll back to."""
    if not touched[k]:
        touched[k] = True
        tlist[nt] = k
        nt += 1
        Blen[k] = rlen[k]
        Bval[k] = rprize[k] - rdist[k]
        for p in range(rlen[k]):
            BR[k, p] = R[k, p]
    return nt


@njit(cache=True, nogil=True)
def _best_pair(D, P, L, rlen, where, nb, w):
    """The best route of ``w`` and an unvisited neighbour into an empty route: two sites
    that each cost more than a round trip pays alone can pay together. (route, first,
    second); route -1 when there is no empty route or no pair pays."""
    empty = -1
    for r in range(rlen.shape[0]):
        if rlen[r] == 0:
            empty = r
            break
    bg, b1, b2 = np.int64(0), -1, -1
    if empty < 0:
        return -1, b1, b2
    for t in range(nb.shape[1]):
        v = nb[w, t]
        if where[v] >= 0 or v == w:
            continue
        e = D[0, w] + D[w, v] + D[v, 0]
        if e <= L and P[w] + P[v] - e > bg:
            bg, b1, b2 = P[w] + P[v] - e, w, v
    return (empty if b1 >= 0 else -1), b1, b2


@njit(cache=True, nogil=True)
def _insert_list(D, P, L, R, rlen, rdist, rprize, where, pos, nb, near_depot, cand, nc,
                 touched, tlist, nt, BR, Blen, Bval, state, blink):
    """Each unvisited candidate in turn at its cheapest feasible place if it pays, else
    with a neighbour in an empty route if the two pay."""
    for i in range(nc):
        w = cand[i]
        if where[w] >= 0:
            continue
        e, k, p = _best_place(D, L, R, rlen, rdist, where, pos, nb, w, near_depot, state,
                              blink)
        if k >= 0 and P[w] > e:
            nt = _touch(R, rlen, rdist, rprize, k, touched, tlist, nt, BR, Blen, Bval)
            _put(R, rlen, k, p, w)
            _refresh(D, P, R, rlen, rdist, rprize, where, pos, k)
            continue
        r, first, second = _best_pair(D, P, L, rlen, where, nb, w)
        if r >= 0:
            nt = _touch(R, rlen, rdist, rprize, r, touched, tlist, nt, BR, Blen, Bval)
            _put(R, rlen, r, 0, first)
            _put(R, rlen, r, 1, second)
            _refresh(D, P, R, rlen, rdist, rprize, where, pos, r)
    return nt


@njit(cache=True, nogil=True)
def _greedy(D, P, L, R, rlen, rdist, rprize, where, pos, nb, rev_start, rev, near_depot,
            state):
    """The start: the best insertion (prize less detour) of any site, until none pays;
    after each, only the sites whose best place may have changed are looked at again."""
    n = P.shape[0] - 1
    ce = np.empty(n + 1, dtype=np.int64)
    ck = np.empty(n + 1, dtype=np.int64)
    cp = np.empty(n + 1, dtype=np.int64)
    for w in range(1, n + 1):
        ce[w], ck[w], cp[w] = _best_place(D, L, R, rlen, rdist, where, pos, nb, w,
                                          near_depot, state, 0.0)
    while True:
        bg = np.int64(0)
        bw = -1
        for w in range(1, n + 1):
            if where[w] < 0 and ck[w] >= 0 and P[w] - ce[w] > bg:
                bg = P[w] - ce[w]
                bw = w
        if bw < 0:
            return
        k = ck[bw]
        opened = rlen[k] == 0
        _put(R, rlen, k, cp[bw], bw)
        _refresh(D, P, R, rlen, rdist, rprize, where, pos, k)
        for w in range(1, n + 1):
            if where[w] < 0 and (ck[w] == k or ck[w] < 0 or (opened and rlen[ck[w]] == 0)):
                ce[w], ck[w], cp[w] = _best_place(D, L, R, rlen, rdist, where, pos, nb, w,
                                                  near_depot, state, 0.0)
        for t in range(rev_start[bw], rev_start[bw + 1]):  # the sites bw is a neighbour of
            w = rev[t]
            if where[w] < 0:
                ce[w], ck[w], cp[w] = _best_place(D, L, R, rlen, rdist, where, pos, nb, w,
                                                  near_depot, state, 0.0)


@njit(cache=True, nogil=True)
def _ruin(R, rlen, rdist, rprize, D, P, where, pos, nb, max_string, mean_removed,
          cand, mark, ruined, touched, tlist, BR, Blen, Bval, state):
    """Strings out of the routes that visit a random site ``s0`` and its nearest sites
    (one string per route, as many routes as SISR draws), then the unvisited sites near
    ``s0``: (``s0``, the candidates to recreate from, the routes touched)."""
    K = R.shape[0]
    g = nb.shape[1]
    used = 0
    for k in range(K):
        used += rlen[k] > 0
    avg_len = max(1.0, np.float64(rlen.sum()) / max(used, 1))
    lmax = min(np.float64(max_string), avg_len)
    kmax = 4.0 * mean_removed / (1.0 + lmax) - 1.0
    ks = 1 + int(uniform(state) * max(kmax, 1.0))
    s0 = 1 + randint(state, R.shape[1] - 1)
    nt = 0
    nc = 0
    nr = 0
    for t in range(-1, g):
        v = s0 if t < 0 else nb[s0, t]
        k = where[v]
        if k < 0 or ruined[k]:
            continue
        ruined[k] = True
        nt = _touch(R, rlen, rdist, rprize, k, touched, tlist, nt, BR, Blen, Bval)
        m = rlen[k]
        ln = min(m, 1 + int(uniform(state) * min(lmax, np.float64(m))))
        start = min(max(pos[v] - randint(state, ln), 0), m - ln)
        for q in range(start, start + ln):
            j = R[k, q]
            where[j] = -1
            cand[nc] = j
            mark[j] = True
            nc += 1
        for q in range(start, m - ln):
            R[k, q] = R[k, q + ln]
        rlen[k] = m - ln
        _refresh(D, P, R, rlen, rdist, rprize, where, pos, k)
        nr += 1
        if nr >= ks:
            break
    for i in range(nt):
        ruined[tlist[i]] = False
    for t in range(-1, g):
        v = s0 if t < 0 else nb[s0, t]
        if where[v] < 0 and not mark[v]:
            cand[nc] = v
            mark[v] = True
            nc += 1
    for i in range(nc):
        mark[cand[i]] = False
    return s0, nc, nt


@njit(cache=True, nogil=True)
def _order(cand, nc, key, P, D, s0, state):
    """The candidates by prize (largest first), at random or nearest ``s0`` first."""
    r = randint(state, 3)
    for i in range(nc):
        w = cand[i]
        if r == 0:
            key[i] = -np.float64(P[w])
        elif r == 1:
            key[i] = uniform(state)
        else:
            key[i] = np.float64(D[s0, w])
    for i in range(1, nc):  # insertion sort: a few dozen candidates
        kv = key[i]
        cv = cand[i]
        j = i - 1
        while j >= 0 and key[j] > kv:
            key[j + 1] = key[j]
            cand[j + 1] = cand[j]
            j -= 1
        key[j + 1] = kv
        cand[j + 1] = cv


@njit(cache=True, nogil=True)
def _search(D, P, K, L, nb, iterations, seed, max_string, mean_removed, empty_patience):
    n = P.shape[0] - 1
    R = np.zeros((K, n + 1), dtype=np.int64)
    rlen = np.zeros(K, dtype=np.int64)
    rdist = np.zeros(K, dtype=np.int64)
    rprize = np.zeros(K, dtype=np.int64)
    where = np.full(n + 1, -1, dtype=np.int64)
    pos = np.zeros(n + 1, dtype=np.int64)
    BR = np.zeros((K, n + 1), dtype=np.int64)  # the touched routes before the iteration
    Blen = np.zeros(K, dtype=np.int64)
    Bval = np.zeros(K, dtype=np.int64)
    touched = np.zeros(K, dtype=np.bool_)
    tlist = np.zeros(K, dtype=np.int64)
    cand = np.zeros(n + 1, dtype=np.int64)
    mark = np.zeros(n + 1, dtype=np.bool_)
    key = np.zeros(n + 1, dtype=np.float64)
    ruined = np.zeros(K, dtype=np.bool_)
    state = seed_state(seed)
    g = nb.shape[1]
    near_depot = np.zeros(n + 1, dtype=np.bool_)
    for w in range(1, n + 1):
        near_depot[w] = g >= n - 1 or D[w, 0] <= D[w, nb[w, g - 1]]
    rev_start, rev = reverse_lists(nb, n)
    _greedy(D, P, L, R, rlen, rdist, rprize, where, pos, nb, rev_start, rev, near_depot,
            state)
    for k in range(K):
        if _two_opt(D, R, rlen, k):
            _refresh(D, P, R, rlen, rdist, rprize, where, pos, k)
    for w in range(1, n + 1):
        cand[w - 1] = w
    nt = _insert_list(D, P, L, R, rlen, rdist, rprize, where, pos, nb, near_depot, cand, n,
                      touched, tlist, 0, BR, Blen, Bval, state, 0.0)
    for i in range(nt):
        touched[tlist[i]] = False
    cur = (rprize - rdist).sum()
    best = cur
    bestR = R.copy()
    bestlen = rlen.copy()
    temp = _T_START * max(np.float64(P.sum()) / n, 1.0)
    cool = (_T_END / _T_START) ** (1.0 / max(iterations, 1))
    for it in range(iterations):
        if empty_patience > 0 and it >= empty_patience and bestlen.sum() == 0:
            break  # nothing has paid: nothing will
        s0, nc, nt = _ruin(R, rlen, rdist, rprize, D, P, where, pos, nb, max_string,
                       mean_removed, cand, mark, ruined, touched, tlist, BR, Blen, Bval,
                       state)
        _order(cand, nc, key, P, D, s0, state)
        nt = _insert_list(D, P, L, R, rlen, rdist, rprize, where, pos, nb, near_depot, cand,
                          nc, touched, tlist, nt, BR, Blen, Bval, state, _BLINK)
        for i in range(nt):
            k = tlist[i]
            if _two_opt(D, R, rlen, k):
                _refresh(D, P, R, rlen, rdist, rprize, where, pos, k)
        nt = _insert_list(D, P, L, R, rlen, rdist, rprize, where, pos, nb, near_depot, cand,
                          nc, touched, tlist, nt, BR, Blen, Bval, state, 0.0)
        delta = np.int64(0)
        for i in range(nt):
            k = tlist[i]
            delta += rprize[k] - rdist[k] - Bval[k]
        if delta >= 0 or np.float64(delta) > temp * np.log(uniform(state)):
            cur += delta
            if cur > best:
                best = cur
                for k in range(K):
                    bestlen[k] = rlen[k]
                    for p in range(rlen[k]):
                        bestR[k, p] = R[k, p]
        else:  # roll the touched routes back
            for i in range(nt):
                k = tlist[i]
                for p in range(rlen[k]):
                    where[R[k, p]] = -1
            for i in range(nt):
                k = tlist[i]
                rlen[k] = Blen[k]
                for p in range(Blen[k]):
                    R[k, p] = BR[k, p]
                _refresh(D, P, R, rlen, rdist, rprize, where, pos, k)
        for i in range(nt):
            touched[tlist[i]] = False
        temp *= cool
    return bestR, bestlen


def solve_strings(dist, prizes, vehicles: int, max_distance: int, iterations: int,
                  seed: int = 0, neighbours: int = 20, mean_removed: float = 15.0,
                  max_string: int = 15, empty_patience: int | None = None,
                  polish: bool = False) -> list[list[int]]:
    """The best plan found in ``iterations`` iterations: one route per vehicle, each a list
    of client indices (0-based; node ``i + 1`` of ``dist``), every route within
    ``max_distance``. Pure: the same arguments give the same routes.

    ``neighbours``: the nearest sites each site's insertions and ruins look at;
    ``mean_removed``, ``max_string``: the sites a ruin takes out on average, and at most
    in one string; ``empty_patience``: stop once the best plan has visited nothing for
    that many iterations (None: never); ``polish``: the best plan polished at the end
    (:func:`planner.routing.polish.polish_plan`: the team-orienteering local search and
    drop-and-refill; its cost grows with the square of the sites). Raises
    :class:`~planner.errors.RoutingError` on bad input.
    """
    D, p = checked_instance(dist, prizes, vehicles, max_distance, empty_patience)
    n = p.shape[0]
    if iterations < 0:
        raise RoutingError(f"iterations must be >= 0 (got {iterations})")
    if neighbours < 1 or max_string < 1 or not mean_removed >= 1:
        raise RoutingError("neighbours, max_string and mean_removed must be >= 1 (got "
                           f"{neighbours}, {max_string}, {mean_removed})")
    if n == 0:
        return [[] for _ in range(vehicles)]
    D = np.ascontiguousarray(D, dtype=np.int64)
    order = chain_order(D)
    perm = np.concatenate([[0], order])
    D = np.ascontiguousarray(D[np.ix_(perm, perm)])
    P = np.concatenate([[0], p[order - 1]]).astype(np.int64)
    nb = (nearest_clients(D, min(neighbours, n - 1)) if n > 1
          else np.ones((2, 1), dtype=np.int64))
    route, rlen = _search(D, P, int(vehicles), np.int64(max_distance), nb, int(iterations),
                          int(seed) & (2**63 - 1), int(max_string), float(mean_removed),
                          int(empty_patience or 0))
    if polish:
        from planner.routing.polish import polish_plan

        polish_plan(D, P, np.int64(max_distance), route, rlen)
    return [[int(order[x - 1]) - 1 for x in route[k, :rlen[k]]] for k in range(vehicles)]


def warm_up() -> None:
    """Compile the search now (or load it from numba's cache): a tiny instance solved once,
    so that the first real solve, or a process started right after, does not wait for the
    compiler (a few seconds on a fresh install)."""
    dist = np.array([[0, 2, 3], [2, 0, 2], [3, 2, 0]], dtype=np.int64)
    solve_strings(dist, np.array([5, 5], dtype=np.int64), 2, 8, 2, 0, 20, 15.0, 15, 1, True)
