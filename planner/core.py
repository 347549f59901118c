"""The round logic as a pure, synchronous core (Algorithm 2, steps 1-10).

:class:`RoundPlanner` holds the belief and answers four questions, in this
order each round:

1. :meth:`~RoundPlanner.sensing_plan`: given beliefs, where the UAVs go;
2. :meth:`~RoundPlanner.ingest_readings`: given the readings, update;
3. :meth:`~RoundPlanner.cleaning_plan`: given beliefs, where the UGVs go;
4. :meth:`~RoundPlanner.ingest_reports`: given the UGVs' reports, update.

It does no I/O, reads no clock and owns no global randomness: the headless
engine and the asyncio service over MAVLink call exactly this code. Each plan
may be asked for a subset of the fleet (the vehicles still alive).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from hazmodel.battery import pack_model
from hazmodel.ground_files import scenario_network
from hazmodel.scenario import Scenario
from planner.beliefs import BeliefParams, BeliefState, CleanReport, Reading
from planner.errors import PlannerError
from planner.packs import sensing_within, trim_within
from planner.routing.cleaning import solve_cleaning
from planner.routing.problems import CleaningProblem, Plan, SensingProblem
from planner.routing.pyvrp_data import route_km
from planner.routing.sensing import solve_sensing
from planner.routing.starts import Seeded
from planner.routing.travel import Travel, mission_travel
from planner.strategies.base import PlannerView, ScoreContext, Strategy, read_only
from planner.strategies.estimates import WorldEstimates
from planner.strategies.paper import distance_adjusted_score

log = logging.getLogger(__name__)

_RANDOM_STREAM = 0x52414E44  # "RAND"
SENSING, CLEANING = 1, 2  # solve phases (seeds and settings)


def uav_names(n: int) -> tuple[str, ...]:
    return tuple(f"uav{i + 1}" for i in range(n))


def ugv_names(n: int) -> tuple[str, ...]:
    return tuple(f"ugv{i + 1}" for i in range(n))


def belief_params(scenario: Scenario) -> BeliefParams:
    b = scenario.belief
    return BeliefParams(
        prior_mean=b.prior_mean, prior_variance=b.prior_variance, noise_std=b.noise_std,
        decay=b.decay, variance_growth=b.variance_growth,
        gradient_smoothing=b.gradient_smoothing, max_variance=b.max_variance,
        residual_boost=b.residual_boost, mean_anchor=b.mean_anchor,
    )


def solver_seed(seed: int, round_index: int, phase: int) -> int:
    """The PyVRP seed of one solve: a fixed function of (run seed, round, phase)."""
    ss = np.random.SeedSequence([seed, round_index, phase])
    return int(ss.generate_state(1, np.uint32)[0] & 0x7FFFFFFF)


@dataclass(frozen=True)
class CleaningVisit:
    """One planned UGV visit: which vehicle, which site, what load, how far along the route."""

    vehicle: str
    site: int
    planned: float
    arrival_km: float


def cleaning_visit_order(
    positions_km: np.ndarray, routes: Sequence[tuple[str, Sequence[int], Sequence[float]]],
    dwell_km: float = 0.0, travel: Travel | None = None,
) -> list[CleaningVisit]:
    """Every visit of ``routes`` (vehicle, sites, loads) in the order vehicles of equal
    speed reach them: by distance along the route from the depot (around the no-go zones
    with a ``travel``) plus ``dwell_km`` for each visit before (the way a rover would
    have covered while it dwelt at a site: ``cleaning_dwell_s * ugv_speed_mps``), ties by
    route order. That is the order in which the ground truth sees the visits when several
    UGVs serve one site."""
    visits = []
    for v_index, (vehicle, sites, loads) in enumerate(routes):
        here, km = np.zeros(2), 0.0
        legs = travel.legs_km(sites) if travel is not None else None
        for k, (site, load) in enumerate(zip(sites, loads)):
            if legs is None:
                km += float(np.linalg.norm(positions_km[site] - here))
                here = positions_km[site]
            else:
                km += float(legs[k])
            visits.append((km + k * dwell_km, v_index, CleaningVisit(vehicle, site, load, km)))
    visits.sort(key=lambda item: (item[0], item[1]))
    return [v for _, _, v in visits]


def dwell_km(scenario: Scenario) -> float:
    """The way a UGV covers in one cleaning dwell (:func:`cleaning_visit_order`)."""
    return scenario.fleet.cleaning_dwell_s * scenario.fleet.ugv_speed_mps / 1000.0


class RoundPlanner:
    """Beliefs plus the four round steps. One instance per mission (or experiment run).

    Each step calls the strategy's hook (:class:`planner.strategies.base.Strategy`); the
    strategy reads the planner only through the :class:`~planner.strategies.base.PlannerView`
    it is bound to."""

    def __init__(
        self,
        positions_km: np.ndarray,
        scenario: Scenario,
        strategy: Strategy,
        seed: int,
        uavs: Sequence[str] | None = None,
        ugvs: Sequence[str] | None = None,
    ):
        self.positions_km = np.asarray(positions_km, dtype=float)
        if self.positions_km.ndim != 2 or self.positions_km.shape[1] != 2:
            raise PlannerError(f"positions_km must be (n, 2), got {self.positions_km.shape}")
        self.scenario = scenario
        self.strategy = strategy
        self.seed = int(seed)
        self.uavs = tuple(uavs) if uavs is not None else uav_names(scenario.fleet.uavs)
        self.ugvs = tuple(ugvs) if ugvs is not None else ugv_names(scenario.fleet.ugvs)
        n = len(self.positions_km)
        self.belief = BeliefState(n, belief_params(scenario))
        self.sensing_counts = np.zeros(n, dtype=int)
        # the mission's paths around the no-go zones (None: straight lines), built once
        self.travel: Travel | None = mission_travel(scenario_network(scenario,
                                                                     self.positions_km))
        if self.travel is None:
            self.depot_km = np.sqrt((self.positions_km**2).sum(axis=1))  # d_i, depot at origin
        else:  # the way there around the zones
            self.depot_km = np.array(self.travel.depot_km())
        self.strategy.bind(self.view())

    def view(self) -> PlannerView:
        """What the strategy may read of this planner (live; arrays read-only)."""
        return PlannerView(
            scenario=self.scenario, positions_km=read_only(self.positions_km), seed=self.seed,
            uavs=self.uavs, ugvs=self.ugvs, belief=self.belief,
            sensing_counts=read_only(self.sensing_counts),
            cleaning_visits=self.cleaning_visits, solve_settings=self.solve_settings,
            travel=lambda: self.travel)

    @property
    def n_sites(self) -> int:
        return len(self.positions_km)

    def _truth(self, truth: np.ndarray | None) -> np.ndarray | None:
        if self.strategy.uses_truth:
            if truth is None:
                raise PlannerError(f"strategy {self.strategy.name} needs the true hazards")
            self.belief.set_truth(truth)
        return truth

    def solve_settings(self, round_index: int, phase: int) -> Seeded:
        """The settings of round ``round_index``'s sensing (1) or cleaning (2) solve: the
        scenario's ``[routing.sensing]`` or ``[routing.cleaning]`` model, seeded by (run
        seed, round, phase)."""
        routing = self.scenario.routing
        settings = routing.sensing if phase == SENSING else routing.cleaning
        return Seeded(settings, solver_seed(self.seed, round_index, phase))

    # -- step 1-3 ------------------------------------------------------------------------
    def sensing_scores(self, round_index: int, truth: np.ndarray | None = None) -> np.ndarray:
        """``S~_i`` for every site (0 for resolved sites)."""
        truth = self._truth(truth)
        sc = self.scenario
        rng = np.random.default_rng(
            np.random.SeedSequence([self.seed, _RANDOM_STREAM, round_index])
        )
        ctx = ScoreContext(
            round=round_index, belief=self.belief, sensing_counts=self.sensing_counts, rng=rng,
            beta=sc.scoring.beta, score_scale=sc.scoring.baseline_score_scale,
            carrying_capacity=sc.hazard.carrying_capacity, truth=truth,
            point_estimate_top=sc.scoring.point_estimate_top,
        )
        raw = np.maximum(np.asarray(self.strategy.scores(ctx), dtype=float), 0.0)
        adjusted = distance_adjusted_score(raw, self.depot_km, sc.scoring.distance_penalty_per_km)
        adjusted[self.belief.resolved] = 0.0
        return adjusted

    def sensing_plan(
        self, round_index: int, truth: np.ndarray | None = None,
        vehicles: Sequence[str] | None = None, packs: Mapping[str, float] | None = None,
    ) -> Plan:
        """Steps 1-3: score the sites and solve the sensing VRPP for ``vehicles``; with
        ``packs`` (each vehicle's reported percent), within each one's pack
        (:func:`planner.packs.sensing_within`)."""
        vehicles = self.uavs if vehicles is None else tuple(vehicles)
        values = self.sensing_scores(round_index, truth)
        if not vehicles:
            return Plan("sensing", (), 0.0, True, round_index)
        model = pack_model(self.scenario, "uav")
        if packs is not None and model is not None:
            return sensing_within(model, packs, vehicles, values,
                                  lambda v, group, km: self._solve_sensing(round_index, v, group,
                                                                           km),
                                  self.route_km, self.scenario.routing.cost_per_km, round_index)
        return self._solve_sensing(round_index, values, vehicles,
                                   self.scenario.fleet.uav_max_distance_km)

    def _solve_sensing(self, round_index: int, values: np.ndarray, vehicles: Sequence[str],
                       max_km: float) -> Plan:
        problem = SensingProblem(self.positions_km, values, tuple(vehicles), max_km,
                                 self.scenario.routing.cost_per_km, travel=self.travel)
        return solve_sensing(problem, self.solve_settings(round_index, SENSING), round_index)

    def route_km(self, sites: Sequence[int]) -> float:
        """The length (km) of a route through ``sites`` from the depot and back, as flown
        (around the no-go zones with a travel matrix)."""
        if self.travel is not None:
            return float(self.travel.route_km(sites))
        return route_km(self.positions_km, list(sites), np.zeros(2))

    # -- step 4-6 ------------------------------------------------------------------------
    def ingest_readings(self, round_index: int, readings: Iterable[Reading]) -> np.ndarray:
        """Steps 5-6: Bayesian update of the sensed sites, propagation of the rest."""
        readings = list(readings)
        if self.strategy.uses_truth:
            observed = np.zeros(self.n_sites, dtype=bool)
            for r in readings:
                observed[r.site] = True
        else:
            observed = self.belief.update(round_index, readings)
        self.sensing_counts[observed] += 1
        self.strategy.observe_readings(round_index, readings)
        return observed

    # -- step 7-8 ------------------------------------------------------------------------
    def cleaning_plan(
        self, round_index: int, truth: np.ndarray | None = None,
        vehicles: Sequence[str] | None = None, packs: Mapping[str, float] | None = None,
    ) -> Plan:
        """Steps 7-8: cleaning values from the belief and the cleaning VRPP for
        ``vehicles``; with ``packs``, each route cut to its rover's pack
        (:func:`planner.packs.trim_within`)."""
        plan = self._cleaning_plan(round_index, truth, vehicles)
        model = pack_model(self.scenario, "ugv")
        if packs is None or model is None:
            return plan
        mu = np.where(self.belief.resolved, 0.0, self.belief.mu)
        return trim_within(model, packs, plan, mu, self.route_km,
                           self.scenario.routing.cost_per_km)

    def _cleaning_plan(self, round_index: int, truth: np.ndarray | None,
                       vehicles: Sequence[str] | None) -> Plan:
        self._truth(truth)
        vehicles = self.ugvs if vehicles is None else tuple(vehicles)
        if not vehicles:
            return Plan("cleaning", (), 0.0, True, round_index)
        custom = self.strategy.cleaning_plan(round_index, vehicles)  # a policy's own prizes
        if custom is not None:
            return custom
        mu = np.where(self.belief.resolved, 0.0, np.maximum(self.belief.mu, 0.0))
        sc = self.scenario
        problem = CleaningProblem(
            self.positions_km, mu, vehicles, sc.fleet.ugv_capacity, sc.cleaning.unit_removal,
            sc.routing.cost_per_km, copy_prize=sc.cleaning.copy_prize, travel=self.travel,
        )
        return solve_cleaning(problem, self.solve_settings(round_index, CLEANING), round_index)

    def cleaning_visits(self, plan: Plan) -> list[CleaningVisit]:
        """The plan's visits in the order vehicles of equal speed reach them
        (:func:`cleaning_visit_order`)."""
        return cleaning_visit_order(self.positions_km,
                                    [(r.vehicle, r.sites, r.loads) for r in plan.routes],
                                    dwell_km(self.scenario), self.travel)

    def ban_leg(self, a: int | None, b: int | None) -> bool:
        """Plan no route through the leg between sites ``a`` and ``b`` (None: the depot)
        from now on (a fence breach on it); False when there is nothing to ban (no area,
        or already banned)."""
        if self.travel is None:
            return False
        before = self.travel
        self.travel = before.without(0 if a is None else a + 1, 0 if b is None else b + 1)
        return self.travel is not before

    def world_estimates(self) -> WorldEstimates | None:
        """What the strategy estimates of the world's parameters after the last round's
        reports (:mod:`planner.strategies.estimates`), or None if it learns none."""
        return self.strategy.world_estimates()

    # -- step 9-10 -----------------------------------------------------------------------
    def ingest_reports(self, round_index: int, reports: Iterable[CleanReport]) -> None:
        """Steps 9-10: resolve clean sites, lower the others' means, boost residues."""
        reports = list(reports)
        self.strategy.observe_reports(round_index, reports)
        self.belief.apply_cleaning(round_index, reports)
