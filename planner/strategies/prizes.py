"""The model policy's cleaning: what a unit removed is worth, how much to plan per site,
the copies of a site the cleaning VRPP chooses from, and the routes' direction.

Each function is one rule of the policy (:mod:`planner.strategies.model` combines them
as :class:`~planner.strategies.model.PolicyParams` says):

* the prize of a unit removed now, counting the hazard it would add over ``horizon``
  rounds (:func:`marginal_growth`, :func:`unit_prize`), and the critical path's sites
  (:func:`critical_sites`);
* the amount planned per site in the endgame (:func:`endgame_amounts`) and in a round
  with slack (:func:`robust_sigmas`);
* the copies of each site (:func:`site_copies`), at their expected removal
  (:func:`expected_removal`, :func:`expected_copies`) or re-owned in arrival order
  (:func:`arrival_owners`), solved as given (:class:`GivenCopiesProblem`);
* which way round the routes that share a site are driven (:func:`visit_outcome`,
  :func:`orient_routes`);
* the sensing value from the model belief (:func:`sensing_value`).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, replace

import numpy as np

from planner.routing.problems import CleaningCopy, CleaningProblem, Plan
from planner.strategies.particles import visit_removal

__all__ = ["marginal_growth", "unit_prize", "critical_sites", "endgame_amounts",
           "robust_sigmas", "sensing_value", "site_copies", "expected_removal",
           "expected_copies", "arrival_owners", "visit_outcome", "orient_routes",
           "GivenCopiesProblem"]


def marginal_growth(m: np.ndarray, rho: np.ndarray, k: float, outflow: np.ndarray) -> np.ndarray:
    """``d H'/d H - 1 = rho (1 - 2H/K) + phi sum_j W_ji``: the hazard one unit adds per round."""
    return rho * (1.0 - 2.0 * m / k) + outflow


def unit_prize(m: np.ndarray, growth: np.ndarray, horizon: float,
               power: float = 1.0) -> np.ndarray:
    """Value of removing one unit now: ``m^power (1 + horizon g)`` (``horizon = 0``,
    ``power = 1``: the paper's ``mu``; ``power = 0``: growth alone)."""
    return np.maximum(m, 0.0) ** power * (1.0 + horizon * np.maximum(growth, 0.0))


def critical_sites(m: np.ndarray, per_round_max: float, fleet_per_round: float,
                   slack: float) -> np.ndarray:
    """Sites on the critical path: those that need at least as many rounds at their
    per-round maximum (``n_UGV Q_unit``) as the whole remaining load needs at the
    fleet's (``sum m / (n_UGV Q_m)``), less ``slack`` rounds."""
    rounds_left = m.sum() / fleet_per_round
    return m / per_round_max >= rounds_left - slack


def endgame_amounts(m: np.ndarray, s: np.ndarray, z: float, floor: float) -> np.ndarray:
    """Planned amount per site in the endgame: ``max(m + z s, floor)`` (clear and verify)."""
    return np.maximum(m + z * s, floor)


def robust_sigmas(m: np.ndarray, s: np.ndarray, capacity: float, z_max: float) -> float | None:
    """The largest ``z <= z_max`` with ``sum (m + z s) <= capacity``, or None if even the
    means exceed it."""
    total_m, total_s = float(m.sum()), float(s.sum())
    if total_m > capacity:
        return None
    return z_max if total_s <= 0 else min(z_max, (capacity - total_m) / total_s)


def sensing_value(m: np.ndarray, s: np.ndarray, beta: float) -> np.ndarray:
    """``m + beta s`` from the model belief (the BUCB form)."""
    return m + beta * s


def site_copies(amount: np.ndarray, unit_value: np.ndarray, unit: float, n_veh: int,
                minimum: float = 1e-6) -> list[CleaningCopy]:
    """Copies of each site for the cleaning VRPP: copy k plans ``min(Q_unit, a - (k-1) Q_unit)``,
    at most one per UGV, worth its load times the site's unit value (docs/routing.md)."""
    out = []
    for site in np.flatnonzero(amount > minimum):
        a = float(amount[site])
        n = min(n_veh, math.ceil(a / unit))
        for k in range(1, n + 1):
            demand = min(unit, a - (k - 1) * unit)
            if demand <= minimum:
                break
            owner = None if n == 1 else (int(site) + k - 1) % n_veh
            out.append(CleaningCopy(int(site), k, demand, float(unit_value[site]) * demand, owner))
    return out


def expected_removal(h: np.ndarray, offset: float, load: float) -> np.ndarray:
    """``E[clip(H - offset, 0, load)]`` over particles ``h`` (rows: sites): what the
    visit that finds ``offset`` already removed takes, planned at ``load``."""
    return np.clip(h - offset, 0.0, load).mean(axis=-1)


def expected_copies(copies: tuple[CleaningCopy, ...], h: np.ndarray, unit_value: np.ndarray,
                    unit: float, minimum: float = 1e-3) -> tuple[CleaningCopy, ...]:
    """Each copy's load and prize at its expected removal (:func:`expected_removal`,
    copy ``k`` after ``k - 1`` full visits); copies expected to find nothing are dropped."""
    out = []
    for c in copies:
        load = float(expected_removal(h[c.site], (c.k - 1) * unit, c.demand))
        if load > minimum:
            out.append(replace(c, demand=load, value=float(unit_value[c.site]) * load))
    return tuple(out)


def arrival_owners(copies: tuple[CleaningCopy, ...], visits, vehicles: tuple[str, ...]
                   ) -> tuple[CleaningCopy, ...]:
    """Copies of multi-copy sites re-owned so that copy ``k`` (the larger loads first)
    belongs to the ``k``-th UGV to reach the site in ``visits`` (arrival order): a UGV
    removes what is there up to ``Q_unit``, so the first to arrive takes the largest share
    whichever copy it was planned with. Sites not visited by all their copies keep theirs."""
    index = {v: i for i, v in enumerate(vehicles)}
    order: dict[int, list[int]] = {}
    for visit in visits:
        order.setdefault(visit.site, []).append(index[visit.vehicle])
    count = Counter(c.site for c in copies)
    out = []
    for c in copies:
        arrived = order.get(c.site, [])
        if c.owner is None or len(arrived) != count[c.site] or c.k > len(arrived):
            out.append(c)
        else:
            out.append(replace(c, owner=arrived[c.k - 1]))
    return tuple(out)


def visit_outcome(h: np.ndarray, visits, unit: float, tank: float, safe: float
                  ) -> tuple[float, float]:
    """What a round's visits (arrival order) leave under each particle of ``h``
    (sites x particles): the share of particles in which every site ends below
    ``h_safe``, and the mean hazard removed. A UGV removes ``min(H, Q_unit, tank left)``
    at each visit, and a site left below ``h_safe`` is resolved."""
    h = np.array(h, dtype=float)
    left: dict[str, np.ndarray] = {}
    removed = np.zeros(h.shape[1])
    for v in visits:
        tank_left = left.setdefault(v.vehicle, np.full(h.shape[1], float(tank)))
        r = visit_removal(h[v.site], unit, tank_left)
        tank_left -= r
        removed += r
        rest = h[v.site] - r
        h[v.site] = np.where(rest < safe, 0.0, rest)
    return float((h < safe).all(axis=0).mean()), float(removed.mean())


def orient_routes(plan: Plan, score) -> Plan:
    """``plan`` with the routes that share a site with another route driven either way
    round, whichever way ``score(routes)`` rates highest (ties: as solved). A route's
    length is the same both ways, but who reaches a shared site first is not, and the
    first to arrive removes up to ``Q_unit`` whichever copy it was planned with."""
    routes = plan.routes
    seen: Counter = Counter(s for r in routes for s in set(r.sites))
    shared = {s for s, n in seen.items() if n > 1}
    flip = [i for i, r in enumerate(routes) if shared.intersection(r.sites)]
    if not flip:
        return plan

    def flipped(rs, i):
        r = rs[i]
        return rs[:i] + (replace(r, sites=r.sites[::-1], loads=r.loads[::-1]),) + rs[i + 1:]

    best, best_score = routes, score(routes)
    if len(flip) <= 4:  # every combination (16 at most), in a fixed order
        for mask in range(1, 1 << len(flip)):
            rs = routes
            for j, i in enumerate(flip):
                if mask >> j & 1:
                    rs = flipped(rs, i)
            sc = score(rs)
            if sc > best_score:
                best, best_score = rs, sc
    else:  # larger fleets: one route at a time, twice over
        for _ in range(2):
            for i in flip:
                rs = flipped(best, i)
                sc = score(rs)
                if sc > best_score:
                    best, best_score = rs, sc
    return plan if best is routes else replace(plan, routes=best)


@dataclass(frozen=True)
class GivenCopiesProblem(CleaningProblem):
    """A :class:`CleaningProblem` whose copies (loads, prizes, owners) are given."""

    given: tuple[CleaningCopy, ...] = ()

    def _make_copies(self):
        return iter(self.given)
