"""A realisable policy beyond the paper: a model-based belief and growth-aware cleaning.

The paper's planner (``bucb``) senses by ``mu + beta sigma`` and cleans by ``mu R``
with the time-weighted belief of :mod:`planner.beliefs`. This policy keeps that
belief (the mission records and the monitor show it) but plans from its own:

* **Model belief** (:class:`ParticleBelief`): per site, particles of the hazard
  ``H`` and the growth rate ``rho``, drawn from the scenario's configured ranges
  (``H ~ U(0, initial_max)``, ``rho ~ U(0, rho_max)``), moved each round by the
  model's own equation (logistic growth plus the spatial spread, METHOD.md,
  with ``K``, ``phi`` and the distance unit the scenario configures), weighted
  by each reading (``y = max(H + eps, 0)``: a Gaussian density, or
  ``P(H + eps <= 0)`` for a zero reading) and by each UGV report (the visit
  removes ``min(H, Q_unit, tank left)``; "hazard remains" means
  ``H - removed >= h_safe``). It never sees the truth (``oracle_plus`` feeds it
  exact readings of every site instead, its bound).
* **Cleaning prizes** (:func:`unit_prize`): the value of a unit removed now counts
  the hazard it would add over ``horizon`` rounds, ``m^power (1 + horizon g)``
  with ``g`` the marginal growth ``rho (1 - 2 m / K)`` (``rho`` the model
  belief's estimate) plus the spread the site sends its neighbours. The paper's
  ``mu R`` is ``power = 1, horizon = 0``; ``best`` uses ``power = 1/2`` (big sites
  still start early, the critical path) and ``horizon = 20``.
* **Overbooked tanks**: each UGV is planned at ``Q_m (1 + overbook)``. A UGV
  removes what is there up to ``Q_unit`` per visit until its tank is empty, so
  planned loads that overshoot are cut at the route's last visit, while loads
  that undershoot (the belief overestimated) would leave tank unused.
* **Expected loads** (:func:`expected_copies`; ``best_expected_loads``, not in ``best``
  since the routes are driven the right way round): outside the endgame, copy ``k`` of a
  site is planned at what its visit is expected to remove,
  ``E[clip(H - (k-1) Q_unit, 0, load)]`` over the particles, and priced at that, so a
  site the UAVs have not read yet (prior mean, wide spread) does not book tank it will
  not use.
* **Copies in arrival order** (:func:`arrival_owners`; ``best_arrival_copies``, not in
  ``best``): the first UGV to reach a site removes up to ``Q_unit`` whichever copy it
  was planned with, so after a solve the copies of each multi-copy site are given to
  the UGVs in the order they arrive and the plan is solved again if that changed
  anything (a few hundredths of a round, for a second solve).
* **Endgame** (:func:`endgame_amounts`): once everything the belief holds (mean
  plus ``endgame_sigmas`` deviations per site) fits in the fleet's tanks, every
  unresolved site is planned at that amount, so one round clears and verifies
  what is left; each copy is then worth at least ``slack_copy_value`` (a residue left
  behind costs a whole round).
* **Rounds with slack** (:func:`robust_sigmas`, ``robust_fill``): a round whose means
  fit the fleet's tanks with room for at least ``robust_min_sigmas`` deviations plans
  every site at ``m + z s``, ``z`` as large as fits, with the tanks planned
  ``endgame_overbook`` over, as the endgame is: the round that may be the last is
  about visits (a UGV removes what is there), and a site that may hold more than
  ``Q_unit`` gets its second visit.
* **Critical path** (:func:`critical_sites`, ``critical_weight``): a site that needs
  at least as many rounds at ``n_UGV Q_unit`` a round as the whole load needs at the
  fleet's rate (less ``critical_slack``) is worth ``1 + critical_weight`` times more,
  so a big site starts early enough not to be the one that sets the end.
* **Routes the right way round** (:func:`orient_routes`, ``orient``): a route is as long
  driven either way, but who reaches a shared site first is not, and the first UGV there
  removes up to ``Q_unit`` whichever copy it was planned with. The routes that share a
  site are driven whichever way round :func:`visit_outcome` rates best under the
  particles: every site below ``h_safe`` in the most particles, then the most removed.
* **Sensing** (:func:`sensing_value`): ``m + beta s`` from the model belief, or,
  with ``sensing="cleaning"``, the deviation of sites the cleaning plan would
  touch.

Everything random comes from numpy Generators keyed by (seed, stream, round,
phase); the policy's state changes only through the planner's four calls, so a
journaled mission restored or replayed gives the same plans.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, ClassVar, Literal

import numpy as np

from planner.beliefs import CleanReport, Reading
from planner.routing.cleaning import solve_cleaning
from planner.routing.problems import CleaningCopy, CleaningProblem, Plan, Route

if TYPE_CHECKING:
    from planner.core import RoundPlanner
    from planner.strategies import ScoreContext


def ndtr(x: np.ndarray) -> np.ndarray:
    """The standard normal CDF ``Phi(x)``, vectorised (math.erf)."""
    return 0.5 * (1.0 + _erf(np.asarray(x, dtype=float) / math.sqrt(2.0)))


_erf = np.vectorize(math.erf, otypes=[float])
_PF_STREAM = 0x50464C54  # "PFLT"
_INIT, _READ, _CLEAN = 0, 1, 2


# --- the model's equations ------------------------------------------------------------


def spread_kernel(positions_km: np.ndarray, unit: str) -> np.ndarray:
    """``W_ij = 1 / (||p_i - p_j|| + 1)``, i != j (the spread term; distance in ``unit``)."""
    scale = 1000.0 if unit == "m" else 1.0
    diff = positions_km[:, None, :] - positions_km[None, :, :]
    kernel = 1.0 / (np.sqrt((diff**2).sum(axis=-1)) * scale + 1.0)
    np.fill_diagonal(kernel, 0.0)
    return kernel


def model_step(h: np.ndarray, rho: np.ndarray, inflow: np.ndarray, k: float) -> np.ndarray:
    """``H + rho H (1 - H/K) + inflow``, clipped to [0, K] (one round of the dynamics)."""
    return np.clip(h + rho * h * (1.0 - h / k) + inflow, 0.0, k)


def reading_loglik(h: np.ndarray, y: float, noise_std: float) -> np.ndarray:
    """``log p(y | H)`` for ``y = max(H + eps, 0)``: ``log N(y; H, s^2)`` (up to a
    constant), or ``log Phi(-H/s)`` for a zero reading."""
    if y <= 0.0:
        return np.log(np.maximum(ndtr(-h / noise_std), 1e-300))
    z = (y - h) / noise_std
    return -0.5 * z * z


def visit_removal(h: np.ndarray, unit: float, tank_left) -> np.ndarray:
    """What one UGV visit removes: ``min(H, Q_unit, tank left)`` (METHOD.md, Cleaning)."""
    return np.minimum(np.minimum(h, unit), np.maximum(tank_left, 0.0))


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
    at most one per UGV, worth its load times the site's unit value (notes/PYVRP.md)."""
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


# --- the model belief -----------------------------------------------------------------


class ParticleBelief:
    """Per-site particles of (H, rho), equally weighted after every update."""

    def __init__(self, n_sites: int, n_particles: int, initial_max: float, rho_max: float,
                 kernel: np.ndarray, phi: float, k: float, noise_std: float,
                 rng: np.random.Generator):
        self.n, self.m = n_sites, n_particles
        self.h = rng.uniform(0.0, initial_max, size=(n_sites, n_particles))
        self.rho = rng.uniform(0.0, 1.0, size=(n_sites, n_particles)) * rho_max
        self.rho_max = rho_max
        self.kernel, self.phi, self.k, self.noise_std = kernel, phi, k, noise_std
        self.resolved = np.zeros(n_sites, dtype=bool)

    @property
    def mean(self) -> np.ndarray:
        return np.where(self.resolved, 0.0, self.h.mean(axis=1))

    @property
    def std(self) -> np.ndarray:
        return np.where(self.resolved, 0.0, self.h.std(axis=1))

    @property
    def rho_mean(self) -> np.ndarray:
        return self.rho.mean(axis=1)

    def outflow(self) -> np.ndarray:
        """``phi sum_j W_ji``: the spread one unit of site i's hazard sends per round."""
        return self.phi * self.kernel.sum(axis=0)

    def _reweight(self, site: int, logw: np.ndarray, rng: np.random.Generator) -> None:
        top = logw.max()
        if not np.isfinite(top):
            return  # the evidence contradicts every particle: keep the cloud
        w = np.exp(logw - top)  # the likeliest particle always keeps weight
        total = w.sum()
        # systematic resampling, then a small roughening of both coordinates
        cdf = np.cumsum(w / total)
        u = (rng.uniform() + np.arange(self.m)) / self.m
        idx = np.minimum(np.searchsorted(cdf, u), self.m - 1)
        h, rho = self.h[site, idx], self.rho[site, idx]
        spread = max(float(h.std()), 0.2)
        self.h[site] = np.clip(h + rng.normal(0.0, 0.1 * spread, self.m), 0.0, self.k)
        self.rho[site] = np.clip(rho + rng.normal(0.0, 0.02 * self.rho_max, self.m),
                                 0.0, self.rho_max)

    def observe_exact(self, site: int, h: float, rng: np.random.Generator) -> None:
        """The bound's reading: the true hazard. Growth rates are weighted by how well
        they predicted it (a 0.5-unit tolerance); the hazard is then set to it."""
        if self.resolved[site]:
            return
        self._reweight(site, reading_loglik(self.h[site], max(h, 1e-9), 0.5), rng)
        self.h[site] = h

    def observe(self, site: int, y: float, rng: np.random.Generator,
                noise_std: float | None = None) -> None:
        """Weight site's particles by one reading and resample."""
        if self.resolved[site]:
            return
        s = self.noise_std if noise_std is None else noise_std
        self._reweight(site, reading_loglik(self.h[site], y, s), rng)

    def clean(self, site: int, unit: float, tank_left: float, remains: bool, safe: float,
              rng: np.random.Generator) -> None:
        """One UGV visit: remove what it removes, keep the particles its report allows."""
        if self.resolved[site]:
            return
        if not remains:
            self.resolved[site] = True
            self.h[site] = 0.0
            return
        self.h[site] = self.h[site] - visit_removal(self.h[site], unit, tank_left)
        ok = self.h[site] >= safe
        if not ok.any():  # no particle explains the report: a residue just above h_safe
            self.h[site] = np.maximum(self.h[site], safe)
            return
        self._reweight(site, np.where(ok, 0.0, -np.inf), rng)
        self.h[site] = np.maximum(self.h[site], safe)  # roughening stays above h_safe

    def evolve(self) -> None:
        """One round of the model's dynamics for every particle (spread from the means)."""
        inflow = self.phi * (self.kernel @ self.mean)
        self.h = model_step(self.h, self.rho, inflow[:, None], self.k)
        self.h[self.resolved] = 0.0


# --- the policy -----------------------------------------------------------------------


@dataclass(frozen=True)
class PolicyParams:
    """The policy's parts (each can be switched off for the ablation)."""

    particles: int = 256
    model_belief: bool = True  # False: plan from the paper's belief (mu, sigma)
    horizon: float = 0.0  # rounds of growth in the cleaning prize (0: the paper's mu R)
    prize_power: float = 1.0  # unit prize m^power (1 + horizon g)
    overbook: float = 0.0  # plan each tank at Q_m (1 + overbook): the last visit takes the rest
    critical_weight: float = 0.0  # prize x (1 + w) for sites on the critical path
    critical_slack: float = 1.0
    endgame: bool = False
    endgame_sigmas: float = 2.0
    endgame_fill: float = 1.0  # endgame once sum(m + z s) <= fill * fleet capacity
    endgame_floor: float = 1.0
    endgame_overbook: float = 0.0  # the endgame's tanks at Q_m (1 + this)
    # copies re-owned in arrival order (the first UGV to reach a site takes copy 1) and
    # the plan solved again when that changed who carries which copy
    arrival_copies: bool = False
    # outside the endgame, copy k's load and prize count what its visit is expected to
    # remove under the model belief, E[clip(H - (k-1) Q_unit, 0, load)], not its load
    expected_loads: bool = False
    # rounds whose mean loads fit the fleet's tanks: sites planned at m + z s, z as large
    # as fits (at most endgame_sigmas), tanks at Q_m (1 + endgame_overbook): the slack
    # covers the belief's error
    robust_fill: bool = False
    robust_min_sigmas: float = 0.0  # robust rounds only where z >= this (else as usual)
    slack_copy_value: float = 0.0  # in endgame and robust rounds each copy is worth >= this
    density_assignment: bool = False  # warm start without the knapsack MIP (faster)
    endgame_unit_value: float = 0.0  # > 0: every endgame unit is worth at least this
    sensing: Literal["bucb", "cleaning"] = "bucb"
    beta: float | None = None  # None: the scenario's beta
    exact_readings: bool = False  # oracle_plus: read every site without noise
    # routes that share a site driven the way round the model belief expects to clear
    # most: every site below h_safe in most particles, then the most removed
    orient: bool = False


class ModelPolicy:
    """Sensing scores and cleaning plans from the model belief (see the module docstring)."""

    name: ClassVar[str] = "model"
    uses_truth: ClassVar[bool] = False
    params: ClassVar[PolicyParams] = PolicyParams()

    def __init__(self) -> None:
        self.pf: ParticleBelief | None = None
        self._planner: RoundPlanner | None = None
        self._plan: Plan | None = None

    # -- binding and keyed randomness ----------------------------------------------------
    def bind(self, planner: RoundPlanner) -> None:
        """Called once by the planner: build the model belief from the scenario."""
        sc = planner.scenario
        self._planner = planner
        kernel = spread_kernel(planner.positions_km, sc.hazard.spread_distance_unit)
        self.pf = ParticleBelief(
            planner.n_sites, self.params.particles, sc.hazard.initial_max,
            sc.hazard.growth_rate_max, kernel, sc.hazard.spread_coefficient,
            sc.hazard.carrying_capacity, sc.belief.noise_std, self._rng(0, _INIT))

    def _rng(self, round_index: int, phase: int) -> np.random.Generator:
        assert self._planner is not None or phase == _INIT
        seed = self._planner.seed if self._planner is not None else 0
        return np.random.default_rng(np.random.SeedSequence([seed, _PF_STREAM, round_index,
                                                             phase]))

    def _stats(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(mean, std, rho) the plans use: the model belief's, or the paper belief's."""
        assert self.pf is not None and self._planner is not None
        if self.params.model_belief:
            return self.pf.mean, self.pf.std, self.pf.rho_mean
        b = self._planner.belief
        mu = np.where(b.resolved, 0.0, np.maximum(b.mu, 0.0))
        rho = np.full(b.n_sites, 0.5 * self._planner.scenario.hazard.growth_rate_max)
        return mu, np.sqrt(np.maximum(b.var, 0.0)), rho

    # -- sensing -------------------------------------------------------------------------
    def scores(self, ctx: ScoreContext) -> np.ndarray:
        assert self.pf is not None
        if ctx.truth is not None and self.params.exact_readings:
            rng = self._rng(ctx.round, _READ)
            for site in np.flatnonzero(~self.pf.resolved):
                self.pf.observe_exact(int(site), float(ctx.truth[site]), rng)
        m, s, _ = self._stats()
        beta = ctx.beta if self.params.beta is None else self.params.beta
        if self.params.sensing == "cleaning":
            touched = self._cleaning_amounts(m, s, self._planner.ugvs)[0] > 0
            return np.where(touched, beta * s, 0.0) + 1e-3 * m
        return sensing_value(m, s, beta)

    def observe_readings(self, planner: RoundPlanner, round_index: int,
                         readings: Sequence[Reading]) -> None:
        assert self.pf is not None
        if self.params.exact_readings:
            return  # oracle_plus read every site exactly when it scored them
        rng = self._rng(round_index, _READ)
        for r in readings:
            # readings cross MAVLink as float32: the same value headless and over the link
            self.pf.observe(int(r.site), float(np.float32(r.value)), rng)

    # -- cleaning ------------------------------------------------------------------------
    def _endgame(self, m: np.ndarray, s: np.ndarray, n_veh: int) -> bool:
        p, sc = self.params, self._planner.scenario
        if not p.endgame:
            return False
        live = ~self.pf.resolved
        need = endgame_amounts(m, s, p.endgame_sigmas, p.endgame_floor)[live]
        per_site_max = n_veh * sc.cleaning.unit_removal
        return bool(need.sum() <= p.endgame_fill * n_veh * sc.fleet.ugv_capacity
                    and (need <= per_site_max).all())

    def _robust_z(self, m: np.ndarray, s: np.ndarray, n_veh: int) -> float | None:
        """The deviations a round with slack plans at (:attr:`PolicyParams.robust_fill`), or
        None in a round whose mean loads exceed the fleet's tanks."""
        p, sc = self.params, self._planner.scenario
        if not p.robust_fill:
            return None
        live = ~self.pf.resolved
        z = robust_sigmas(m[live], s[live], n_veh * sc.fleet.ugv_capacity, p.endgame_sigmas)
        return None if z is None or z < p.robust_min_sigmas else z

    def _cleaning_amounts(self, m: np.ndarray, s: np.ndarray,
                          vehicles) -> tuple[np.ndarray, bool, bool]:
        """The amount planned per site, whether the round is the endgame, and whether it
        has slack (the endgame or a round with slack: tanks and copies planned as such)."""
        live = ~self.pf.resolved
        p = self.params
        if self._endgame(m, s, len(vehicles)):
            amounts = endgame_amounts(m, s, p.endgame_sigmas, p.endgame_floor)
            return np.where(live, amounts, 0.0), True, True
        z = self._robust_z(m, s, len(vehicles))
        if z is not None:
            return np.where(live, m + z * s, 0.0), False, True
        return np.where(live, m, 0.0), False, False

    def cleaning_plan(self, planner: RoundPlanner, round_index: int,
                      vehicles: Sequence[str]) -> Plan:
        sc = planner.scenario
        m, s, rho = self._stats()
        amounts, endgame, slack = self._cleaning_amounts(m, s, vehicles)
        growth = marginal_growth(m, rho, sc.hazard.carrying_capacity, self.pf.outflow())
        value = unit_prize(np.maximum(amounts, 1.0), growth, self.params.horizon,
                           self.params.prize_power)
        p = self.params
        if endgame and p.endgame_unit_value > 0:  # every visit of the last round is worth it
            value = np.maximum(value, p.endgame_unit_value)
        if p.critical_weight > 0 and not endgame:
            n_veh = len(vehicles)
            crit = critical_sites(np.where(self.pf.resolved, 0.0, m),
                                  n_veh * sc.cleaning.unit_removal,
                                  n_veh * sc.fleet.ugv_capacity, p.critical_slack)
            value = np.where(crit, value * (1.0 + p.critical_weight), value)
        capacity = sc.fleet.ugv_capacity * (1.0 + (p.endgame_overbook if slack else p.overbook))
        copies = tuple(site_copies(amounts, value, sc.cleaning.unit_removal, len(vehicles)))
        if slack and p.slack_copy_value > 0:  # a residue left costs a round: visit them all
            copies = tuple(replace(c, value=max(c.value, p.slack_copy_value)) for c in copies)
        if p.expected_loads and p.model_belief and not slack:
            copies = expected_copies(copies, self.pf.h, value, sc.cleaning.unit_removal)
        if not copies:
            empty = tuple(Route(v, (), 0.0, ()) for v in vehicles)
            self._plan = Plan("cleaning", empty, 0.0, True, round_index)
            return self._plan
        from planner.core import CLEANING
        settings = planner.solve_settings(round_index, CLEANING)
        if p.density_assignment:  # the loads' warm start by density first fit, no MIP
            settings = settings.updated(mip_max_columns=1)

        # who reaches a shared site first takes up to Q_unit there: only when a UGV removes
        # what is there (removal "available"), not what it was planned to
        orient = p.orient and sc.hazard.removal == "available"
        h = np.where(self.pf.resolved[:, None], 0.0, self.pf.h) if orient else None

        def solve(given: tuple) -> Plan:
            problem = GivenCopiesProblem(
                planner.positions_km, amounts, tuple(vehicles), capacity,
                sc.cleaning.unit_removal, sc.routing.cost_per_km, given=given)
            plan = solve_cleaning(problem, settings, round_index)
            if not orient:
                return plan

            def score(routes) -> tuple[float, float]:
                visits = planner.cleaning_visits(replace(plan, routes=routes))
                return visit_outcome(h, visits, sc.cleaning.unit_removal,
                                     sc.fleet.ugv_capacity, sc.hazard.safe_level)

            return orient_routes(plan, score)

        plan = solve(copies)
        if p.arrival_copies:
            owned = arrival_owners(copies, planner.cleaning_visits(plan), tuple(vehicles))
            if owned != copies:
                plan = solve(owned)
        self._plan = plan
        return plan

    def observe_reports(self, planner: RoundPlanner, round_index: int,
                        reports: Sequence[CleanReport]) -> None:
        """Condition on the round's UGV reports (visits in arrival order), then evolve."""
        assert self.pf is not None
        sc = planner.scenario
        rng = self._rng(round_index, _CLEAN)
        # the mission reports visits in the order vehicles reach them (cleaning_visits)
        queue: dict[int, list[CleanReport]] = {}
        for rep in reports:
            queue.setdefault(rep.site, []).append(rep)
        if self._plan is not None:
            tank = {r.vehicle: sc.fleet.ugv_capacity for r in self._plan.routes}
            for visit in planner.cleaning_visits(self._plan):
                if not queue.get(visit.site):
                    continue  # the UGV never got there (lost, aborted)
                rep = queue[visit.site].pop(0)
                before = float(self.pf.mean[visit.site])
                self.pf.clean(visit.site, sc.cleaning.unit_removal, tank[visit.vehicle],
                              rep.hazard_remains, sc.hazard.safe_level, rng)
                tank[visit.vehicle] -= min(before, sc.cleaning.unit_removal,
                                           tank[visit.vehicle])
        for rep in reports:
            if not rep.hazard_remains:
                self.pf.resolved[rep.site] = True
                self.pf.h[rep.site] = 0.0
        self.pf.resolved |= planner.belief.resolved
        self.pf.evolve()
        self._plan = None


def policy_class(name: str, params: PolicyParams, uses_truth: bool = False) -> type:
    """A :class:`ModelPolicy` registered under ``name`` with ``params``."""
    return type(f"ModelPolicy_{name}", (ModelPolicy,),
                {"name": name, "params": params, "uses_truth": uses_truth})


__all__ = ["ModelPolicy", "ParticleBelief", "PolicyParams", "GivenCopiesProblem", "POLICIES",
           "BEST", "critical_sites", "ndtr", "arrival_owners", "expected_copies",
           "orient_routes", "visit_outcome",
           "expected_removal", "robust_sigmas",
           "policy_class", "spread_kernel", "model_step", "reading_loglik",
           "visit_removal", "marginal_growth", "unit_prize", "endgame_amounts",
           "sensing_value", "site_copies"]


#: the previous ``best`` (``best_v2``): model belief, growth-aware prizes, 10% overbooked
#: tanks, loads at their expected removal and the endgame. Copies in arrival order
#: (``best_arrival_copies``) bought 0.01-0.07 rounds for a second cleaning solve: 3.4x
#: BUCB's planner time in scenario 3
BEST_V2 = PolicyParams(horizon=20.0, prize_power=0.5, overbook=0.1, endgame=True,
                       expected_loads=True, slack_copy_value=50.0)
#: the policy as shipped (``best``; README, "Beyond the paper"; tuned on seeds 0-99):
#: ``best_v2`` plus rounds with slack planned at ``m + z s`` where ``z >= 1`` fits, with
#: every tank planned 10% over (the last round's plan is about visits: a UGV removes what
#: is there), the critical path's sites worth 4x (a site that needs more rounds at
#: ``n_UGV Q_unit`` a round than the whole load at the fleet's rate starts at once), and
#: the routes that share a site driven the way round that clears most (``orient``);
#: without ``best_v2``'s expected loads (with the orientation they cost rounds on every
#: tuning range: ``best_expected_loads``)
BEST = replace(BEST_V2, robust_fill=True, robust_min_sigmas=1.0, endgame_overbook=0.1,
               critical_weight=3.0, orient=True, expected_loads=False)
#: the model belief alone, with the paper's cleaning (prizes mu R, tanks at Q_m, no endgame)
MODEL_ONLY = PolicyParams(horizon=0.0, prize_power=1.0, overbook=0.0, endgame=False)

POLICIES: dict[str, type] = {
    cls.name: cls for cls in (
        policy_class("model", BEST),
        policy_class("best", BEST),
        policy_class("oracle_plus", replace(BEST, exact_readings=True), uses_truth=True),
        # the ablation: parts added one at a time ...
        policy_class("model_pf", MODEL_ONLY),
        policy_class("model_pf_endgame", replace(MODEL_ONLY, endgame=True)),
        policy_class("model_pf_endgame_ob", replace(MODEL_ONLY, endgame=True, overbook=0.1)),
        # ... and taken away one at a time
        policy_class("best_paper_belief", replace(BEST, model_belief=False)),
        policy_class("best_paper_prizes", replace(BEST, horizon=0.0, prize_power=1.0)),
        policy_class("best_expected_loads", replace(BEST, expected_loads=True)),
        policy_class("best_arrival_copies", replace(BEST, arrival_copies=True)),
        policy_class("best_no_slack_value", replace(BEST, slack_copy_value=0.0)),
        policy_class("best_no_endgame", replace(BEST, endgame=False)),
        policy_class("best_no_overbook", replace(BEST, overbook=0.0)),
        policy_class("best_growth_only", replace(BEST, prize_power=0.0)),
        policy_class("best_no_robust", replace(BEST, robust_fill=False, endgame_overbook=0.0)),
        policy_class("best_no_critical", replace(BEST, critical_weight=0.0)),
        policy_class("best_no_orient", replace(BEST, orient=False)),
        policy_class("best_v2", BEST_V2),
        # the previous best: before the orientation, with the expected loads
        policy_class("best_v3", replace(BEST, orient=False, expected_loads=True)),
        policy_class("best_v2_critical", replace(BEST_V2, critical_weight=3.0)),
        policy_class("best_v2_robust_fill", replace(BEST_V2, robust_fill=True)),
    )
}
