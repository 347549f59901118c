"""Drop-add moves on a sensing plan: one site out of a route, one in, while one pays.

Run after PyVRP's search when ``[routing.sensing] drop_add`` is on
(``planner/routing/sensing_pyvrp.py``), in PyVRP's integer units.
"""

from __future__ import annotations

import numpy as np

from planner.routing.pyvrp_data import INFINITE


def drop_add(dist: np.ndarray, prizes: np.ndarray, routes: list[list[int]],
             max_distance: int) -> list[list[int]] | None:
    """Improve a sensing plan by drop-add moves until none pays; None if none did.

    A move takes at most one client out of a route and puts one unvisited client in
    at its cheapest position in that route, within the range; the best move (largest
    gain in PyVRP's units: prize in, less the detour, less the value of what went
    out) is made first. PyVRP's operators replace a client only in place, so a route
    at its range that should trade one site for another elsewhere on it stays as it
    is (docs/routing.md: the worst instance of a benchmark sample). Routes are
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
                gain[kept_length + cheapest > max_distance] = -INFINITE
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
