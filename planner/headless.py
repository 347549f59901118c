"""The headless round engine: the planner core wired to the simulated world, in-process.

This module is the one place in ``planner`` that imports ``sitl_sim``: it plays
the vehicles instantly (no MAVLink, no travel time) so that experiments run
fast. One call to :func:`run_episode` is one run of Algorithm 2 for one
(scenario, strategy, seed, rho_max); it returns the four metrics of
METHOD.md and the per-round traces.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from planner.beliefs import CleanReport, Reading
from planner.core import RoundPlanner
from planner.routing import Plan
from planner.scenario import Scenario
from planner.strategies import make_strategy
from sitl_sim.world import HazardWorld, WorldParams


def world_params(scenario: Scenario, rho_max: float | None = None) -> WorldParams:
    """The simulator's ground-truth parameters from a scenario file."""
    h = scenario.hazard
    return WorldParams(
        carrying_capacity=h.carrying_capacity, spread_coefficient=h.spread_coefficient,
        spread_distance_unit=h.spread_distance_unit, initial_max=h.initial_max,
        growth_rate_max=h.growth_rate_max if rho_max is None else rho_max,
        safe_level=h.safe_level, noise_std=h.noise_std, clip_readings=h.clip_readings,
        unit_removal=scenario.cleaning.unit_removal, removal=h.removal,
        half_width_km=scenario.sites.half_width_km,
    )


def routes_text(plan: Plan) -> str:
    """``uav1:3-7-2|uav2:`` — a plan's routes as one CSV-safe string."""
    return "|".join(f"{r.vehicle}:{'-'.join(map(str, r.sites))}" for r in plan.routes)


@dataclass(frozen=True)
class RoundTrace:
    """What one round did (one row of rounds.csv, less the run's keys)."""

    round: int
    hazard_start: float  # sum of true H at the round's start
    remaining_hazard: float  # sum of true H after cleaning
    mean_remaining_hazard: float
    mae: float  # mean |mu - H| after the round's reports
    mean_variance: float
    sites_sensed: int
    sensing_ratio: float  # sites sensed / distinct sites visited by UAVs and UGVs
    removed: float
    removed_per_ugv: str  # "12.5;25.0"
    sites_resolved: int
    sensing_objective: float
    sensing_feasible: bool
    cleaning_objective: float
    cleaning_feasible: bool
    sensing_routes: str
    cleaning_routes: str


@dataclass(frozen=True)
class EpisodeMetrics:
    termination_round: int  # T_end (T if never cleared)
    cleared: bool
    cumulative_hazard: float
    cleaning_rate: float
    final_mae: float
    # the other reading of the final MAE: beliefs as they stood before the final
    # round's cleaning (METHOD.md's reading, above, gives 0 for most cleaned sites)
    final_mae_before_cleaning: float


@dataclass(frozen=True)
class EpisodeResult:
    scenario: str
    strategy: str
    seed: int
    rho_max: float
    metrics: EpisodeMetrics
    rounds: tuple[RoundTrace, ...]

    def run_row(self) -> dict:
        return {"scenario": self.scenario, "strategy": self.strategy, "seed": self.seed,
                "rho_max": self.rho_max, **asdict(self.metrics)}

    def round_rows(self) -> list[dict]:
        keys = {"scenario": self.scenario, "strategy": self.strategy, "seed": self.seed,
                "rho_max": self.rho_max}
        return [{**keys, **asdict(r)} for r in self.rounds]


def final_mae(mu: np.ndarray, hazard: np.ndarray) -> float:
    """Final MAE: ``mean_i |mu_i - H_i|`` (METHOD.md, Metrics)."""
    return float(np.mean(np.abs(mu - hazard)))


def run_episode(
    scenario: Scenario,
    strategy: str,
    seed: int,
    rho_max: float | None = None,
    on_round: Callable[[RoundTrace], None] | None = None,
) -> EpisodeResult:
    """One run of Algorithm 2 against the simulated world."""
    params = world_params(scenario, rho_max)
    world = HazardWorld.draw(scenario.sites.count, params, seed)
    planner = RoundPlanner(world.positions_km, scenario, make_strategy(strategy), seed)
    uses_truth = planner.strategy.uses_truth
    capacity = scenario.fleet.ugv_capacity
    t_max = scenario.run.max_rounds
    cumulative, removed_total = 0.0, 0.0
    traces: list[RoundTrace] = []
    t_end, cleared = t_max, False
    mu_final = mu_before = planner.belief.mu.copy()
    for t in range(1, t_max + 1):
        hazard_start = world.hazard
        cumulative += float(hazard_start.sum())
        truth = hazard_start if uses_truth else None
        # steps 1-6: sense
        splan = planner.sensing_plan(t, truth)
        readings = [Reading(s, world.sense(s, t, 0), t) for r in splan.routes for s in r.sites]
        planner.ingest_readings(t, readings)
        # steps 7-9: clean
        cplan = planner.cleaning_plan(t, world.hazard if uses_truth else None)
        tank = {r.vehicle: capacity for r in cplan.routes}
        removed_by = dict.fromkeys(tank, 0.0)
        reports = []
        for visit in planner.cleaning_visits(cplan):
            outcome = world.clean(visit.site, tank[visit.vehicle], visit.planned)
            tank[visit.vehicle] -= outcome.removed
            removed_by[visit.vehicle] += outcome.removed
            reports.append(CleanReport(visit.site, visit.planned, outcome.hazard_remains, t))
        mu_before = planner.belief.mu.copy()
        planner.ingest_reports(t, reports)
        # the final-MAE belief: sites reported clean this round count without the report
        planned = np.zeros(planner.n_sites)
        clean_now = np.zeros(planner.n_sites, dtype=bool)
        for rep in reports:
            planned[rep.site] += rep.planned
            clean_now[rep.site] |= not rep.hazard_remains
        mu_final = np.where(clean_now, np.maximum(mu_before - planned, 0.0), planner.belief.mu)
        removed = sum(removed_by.values())
        removed_total += removed
        hazard_end = world.hazard
        sensed = {s for r in splan.routes for s in r.sites}
        visited = sensed | {s for r in cplan.routes for s in r.sites}
        trace = RoundTrace(
            round=t, hazard_start=float(hazard_start.sum()),
            remaining_hazard=float(hazard_end.sum()),
            mean_remaining_hazard=float(hazard_end.mean()),
            mae=final_mae(planner.belief.mu, hazard_end),
            mean_variance=float(planner.belief.var.mean()),
            sites_sensed=len(sensed),
            sensing_ratio=len(sensed) / len(visited) if visited else 0.0,
            removed=removed,
            removed_per_ugv=";".join(repr(removed_by[v]) for v in removed_by),
            sites_resolved=int(world.resolved.sum()),
            sensing_objective=splan.objective, sensing_feasible=splan.feasible,
            cleaning_objective=cplan.objective, cleaning_feasible=cplan.feasible,
            sensing_routes=routes_text(splan), cleaning_routes=routes_text(cplan),
        )
        traces.append(trace)
        if on_round is not None:
            on_round(trace)
        if world.all_safe():  # step 11
            t_end, cleared = t, True
            break
        if t < t_max:
            world.evolve()
    metrics = EpisodeMetrics(
        termination_round=t_end, cleared=cleared, cumulative_hazard=cumulative,
        cleaning_rate=removed_total / t_end,
        final_mae=final_mae(mu_final, world.hazard),
        final_mae_before_cleaning=final_mae(mu_before, world.hazard),
    )
    return EpisodeResult(
        scenario=scenario.name, strategy=strategy, seed=int(seed),
        rho_max=float(params.growth_rate_max), metrics=metrics, rounds=tuple(traces),
    )
