"""A realisable policy beyond the paper: a model-based belief and growth-aware cleaning.

The paper's planner (``bucb``) senses by ``mu + beta sigma`` and cleans by ``mu R``
with the time-weighted belief of :mod:`planner.beliefs`. This policy keeps that
belief (the mission records and the monitor show it) but plans from its own:

* **Model belief** (:class:`planner.strategies.particles.ParticleBelief`): per site,
  particles of the hazard ``H`` and the growth rate ``rho``, drawn from the scenario's
  configured ranges, moved each round by the model's own dynamics
  (:mod:`hazmodel.dynamics`, with ``K``, ``phi`` and the distance unit the scenario
  configures), weighted by each reading and each UGV report. It never sees the truth
  (``oracle_plus`` feeds it exact readings of every site instead, its bound).
* **Cleaning prizes** (:func:`~planner.strategies.prizes.unit_prize`): the value of a
  unit removed now counts the hazard it would add over ``horizon`` rounds,
  ``m^power (1 + horizon g)`` with ``g`` the marginal growth ``rho (1 - 2 m / K)``
  (``rho`` the model belief's estimate) plus the spread the site sends its neighbours.
  The paper's ``mu R`` is ``power = 1, horizon = 0``; ``best`` uses ``power = 1/2`` (big
  sites still start early, the critical path) and ``horizon = 20``.
* **Overbooked tanks** (``overbook``): each UGV is planned at ``Q_m (1 + overbook)``. A UGV
  removes what is there up to ``Q_unit`` per visit until its tank is empty, so planned
  loads that overshoot are cut at the route's last visit, while loads that undershoot
  (the belief overestimated) would leave tank unused.
* **Expected loads** (``expected_loads``, not in ``best`` since the routes are driven
  the right way round; :func:`~planner.strategies.prizes.expected_copies`): outside the
  endgame, copy ``k`` of a site is planned at what its visit is expected to remove,
  ``E[clip(H - (k-1) Q_unit, 0, load)]`` over the particles, and priced at that, so a
  site the UAVs have not read yet (prior mean, wide spread) does not book tank it will
  not use.
* **Copies in arrival order** (``arrival_copies``, not in ``best``;
  :func:`~planner.strategies.prizes.arrival_owners`): the first UGV to reach a site
  removes up to ``Q_unit`` whichever copy it was planned with, so after a solve the
  copies of each multi-copy site are given to the UGVs in the order they arrive and the
  plan is solved again if that changed anything (a few hundredths of a round, for a
  second solve).
* **Endgame** (``endgame``; :func:`~planner.strategies.prizes.endgame_amounts`): once
  everything the belief holds (mean plus ``endgame_sigmas`` deviations per site) fits in
  the fleet's tanks, every unresolved site is planned at that amount, so one round
  clears and verifies what is left; each copy is then worth at least
  ``slack_copy_value`` (a residue left behind costs a whole round).
* **Rounds with slack** (``robust_fill``; :func:`~planner.strategies.prizes.robust_sigmas`):
  a round whose means fit the fleet's tanks with room for at least ``robust_min_sigmas``
  deviations plans every site at ``m + z s``, ``z`` as large as fits, with the tanks
  planned ``endgame_overbook`` over, as the endgame is: the round that may be the last is
  about visits (a UGV removes what is there), and a site that may hold more than
  ``Q_unit`` gets its second visit.
* **Critical path** (``critical_weight``; :func:`~planner.strategies.prizes.critical_sites`):
  a site that needs at least as many rounds at ``n_UGV Q_unit`` a round as the whole load
  needs at the fleet's rate (less ``critical_slack``) is worth ``1 + critical_weight``
  times more, so a big site starts early enough not to be the one that sets the end.
* **Routes the right way round** (``orient``; :func:`~planner.strategies.prizes.orient_routes`):
  a route is as long driven either way, but who reaches a shared site first is not, and
  the first UGV there removes up to ``Q_unit`` whichever copy it was planned with. The
  routes that share a site are driven whichever way round
  :func:`~planner.strategies.prizes.visit_outcome` rates best under the particles: every
  site below ``h_safe`` in the most particles, then the most removed.
* **Sensing** (:func:`~planner.strategies.prizes.sensing_value`): ``m + beta s`` from the
  model belief, or, with ``sensing="cleaning"``, the deviation of sites the cleaning plan
  would touch.
* **Learning the world** (``learning``; :class:`planner.strategies.learning.LearningBelief`):
  the configured initial range, growth range, spread, capacity and noise are a prior, and
  the model belief learns them from the readings each round
  (:meth:`ModelPolicy.world_estimates` gives the posteriors).

:data:`BEST` is the policy as shipped (``best``), :data:`ORACLE_PLUS` its bound. The
ablation's parameter sets (each part switched off, and the earlier versions) are named
in ``benchmarks/ablation.py``, which runs the experiment over them.

Everything random comes from numpy Generators keyed by (seed, stream, round,
phase); the policy's state changes only through the planner's hooks
(:class:`planner.strategies.base.Strategy`), so a journaled mission restored or
replayed gives the same plans.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from hazmodel.dynamics import spread_kernel
from planner.beliefs import CleanReport, Reading
from planner.routing.cleaning import solve_cleaning
from planner.routing.problems import Plan, Route
from planner.strategies.base import PlannerView, ScoreContext, StrategyBase
from planner.strategies.estimates import WorldEstimates
from planner.strategies.learning import LearningBelief, LearningParams
from planner.strategies.particles import ParticleBelief
from planner.strategies.prizes import (
    GivenCopiesProblem,
    arrival_owners,
    critical_sites,
    endgame_amounts,
    expected_copies,
    marginal_growth,
    orient_routes,
    robust_sigmas,
    sensing_value,
    site_copies,
    unit_prize,
    visit_outcome,
)

__all__ = ["PolicyParams", "BEST", "ORACLE_PLUS", "ModelPolicy"]


_PF_STREAM = 0x50464C54  # "PFLT"
_INIT, _READ, _CLEAN, _LEARN = 0, 1, 2, 3


# --- the policy -----------------------------------------------------------------------


@dataclass(frozen=True)
class PolicyParams:
    """The policy's parts, each of which can be switched off (the ablation's parameter
    sets: ``benchmarks/ablation.py``)."""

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
    # oracle_plus: read every site without noise (the policy then uses the truth)
    exact_readings: bool = False
    # routes that share a site driven the way round the model belief expects to clear
    # most: every site below h_safe in most particles, then the most removed
    orient: bool = False
    # learn the world's parameters online (planner.strategies.learning): the configured
    # ranges, spread, capacity and noise become a prior (None: they are taken as the truth)
    learning: LearningParams | None = None


    @classmethod
    def from_dict(cls, data: dict) -> PolicyParams:
        """The parameters from :func:`dataclasses.asdict` of them (a stored run's)."""
        data = dict(data)
        if isinstance(data.get("learning"), dict):
            data["learning"] = LearningParams(**data["learning"])
        return cls(**data)


#: the policy as shipped (``best``; tuned on seeds 0-99): the model belief, growth-aware
#: prizes (``m^(1/2) (1 + 20 g)``), 10% overbooked tanks and the endgame (each copy then
#: worth at least 50), rounds with slack planned at ``m + z s`` where ``z >= 1`` fits, with
#: every tank planned 10% over (the last round's plan is about visits: a UGV removes what
#: is there), the critical path's sites worth 4x (a site that needs more rounds at
#: ``n_UGV Q_unit`` a round than the whole load at the fleet's rate starts at once), and
#: the routes that share a site driven the way round that clears most (``orient``)
BEST = PolicyParams(horizon=20.0, prize_power=0.5, overbook=0.1, endgame=True,
                    slack_copy_value=50.0, robust_fill=True, robust_min_sigmas=1.0,
                    endgame_overbook=0.1, critical_weight=3.0, orient=True,
                    learning=LearningParams())
#: ``best``'s bound (``oracle_plus``): ``best`` fed the exact hazard of every site each round
ORACLE_PLUS = replace(BEST, exact_readings=True)


class ModelPolicy(StrategyBase):
    """Sensing scores and cleaning plans from the model belief (see the module docstring),
    with the parts ``params`` switches on, under the name ``name``. It uses the truth
    exactly when it reads it (``params.exact_readings``: ``oracle_plus``)."""

    def __init__(self, params: PolicyParams, name: str) -> None:
        self.name = name
        self.params = params
        self.uses_truth = params.exact_readings
        self.pf: ParticleBelief | None = None
        self._planner: PlannerView | None = None
        self._plan: Plan | None = None
        self._estimates: WorldEstimates | None = None

    # -- binding and keyed randomness ----------------------------------------------------
    def bind(self, planner: PlannerView) -> None:
        """Called once by the planner: build the model belief from the scenario."""
        sc = planner.scenario
        self._planner = planner
        kernel = spread_kernel(planner.positions_km, sc.hazard.spread_distance_unit)
        args = (planner.n_sites, self.params.particles, sc.hazard.initial_max,
                sc.hazard.growth_rate_max, kernel, sc.hazard.spread_coefficient,
                sc.hazard.carrying_capacity, sc.belief.noise_std, self._rng(0, _INIT))
        if self.params.learning is not None and not self.uses_truth:
            self.pf = LearningBelief(*args, params=self.params.learning)
        else:
            self.pf = ParticleBelief(*args)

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

    def observe_readings(self, round_index: int, readings: Sequence[Reading]) -> None:
        assert self.pf is not None
        if self.params.exact_readings:
            return  # oracle_plus read every site exactly when it scored them
        rng = self._rng(round_index, _READ)
        for r in readings:
            # readings cross MAVLink as float32: the same value headless and over the link
            self.pf.observe(int(r.site), float(np.float32(r.value)), rng)
        if isinstance(self.pf, LearningBelief):
            self.pf.learn(round_index, [(int(r.site), float(np.float32(r.value)))
                                        for r in readings], self._rng(round_index, _LEARN))
            self._estimates = self.pf.estimates(round_index)

    def world_estimates(self) -> WorldEstimates | None:
        """What the learning belief estimates of the world (``learn``), else None."""
        return self._estimates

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

    def cleaning_plan(self, round_index: int, vehicles: Sequence[str]) -> Plan:
        planner = self._planner
        assert planner is not None and self.pf is not None
        sc = planner.scenario
        m, s, rho = self._stats()
        amounts, endgame, slack = self._cleaning_amounts(m, s, vehicles)
        growth = marginal_growth(m, rho, self.pf.k, self.pf.outflow())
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
                sc.cleaning.unit_removal, sc.routing.cost_per_km, travel=planner.travel(),
                given=given)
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

    def observe_reports(self, round_index: int, reports: Sequence[CleanReport]) -> None:
        """Condition on the round's UGV reports (visits in arrival order), then evolve."""
        planner = self._planner
        assert planner is not None and self.pf is not None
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
