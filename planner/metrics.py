"""The mission's metrics (docs/method.md, Metrics), in one place for ``experiment``,
``rehearse`` and ``run``.

The headless engine and a rehearsal measure the same mission the same way: from
the planner's :class:`~planner.mission.data.RoundRecord` of each round and a
:class:`TruthSpan` (the ground truth at the round's start and after its
cleaning). ``hazfleet run`` has no truth: :func:`belief_row` gives the columns
that need none.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hazmodel.scenario import Scenario
from planner.beliefs import CleanReport
from planner.mission.data import RoundRecord
from planner.routing.problems import Plan
from planner.strategies.estimates import ESTIMATED, WorldEstimates

__all__ = ["RoundTrace", "EpisodeMetrics", "TruthSpan", "final_mae", "final_mae_belief",
           "routes_text", "round_trace", "episode_metrics", "belief_row", "truth_of",
           "truth_columns", "estimate_columns", "estimate_header"]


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
    # round's cleaning (docs/method.md's reading, above, gives 0 for most cleaned sites)
    final_mae_before_cleaning: float


@dataclass(frozen=True)
class TruthSpan:
    """The ground truth around one round: hazards at its start and after its cleaning, the
    hazard each UGV removed (by role name; a UGV
    of the plan that is missing removed nothing), the true resolved sites."""

    hazard_start: np.ndarray
    hazard_end: np.ndarray
    removed_by: Mapping[str, float]
    removed: float
    resolved: int
    all_safe: bool


def final_mae(mu: np.ndarray, hazard: np.ndarray) -> float:
    """Final MAE: ``mean_i |mu_i - H_i|`` (docs/method.md, Metrics)."""
    return float(np.mean(np.abs(mu - hazard)))


def final_mae_belief(mu_before: np.ndarray, mu_after: np.ndarray,
                     reports: Iterable[CleanReport]) -> np.ndarray:
    """The belief the final MAE is taken on: a site reported clean in the final round
    counts with ``max(mu - planned, 0)``, the belief without the report (docs/method.md)."""
    planned = np.zeros(len(mu_before))
    clean_now = np.zeros(len(mu_before), dtype=bool)
    for rep in reports:
        planned[rep.site] += rep.planned
        clean_now[rep.site] |= not rep.hazard_remains
    return np.where(clean_now, np.maximum(mu_before - planned, 0.0), mu_after)


def routes_text(plan: Plan) -> str:
    """``uav1:3-7-2|uav2:`` -- a plan's routes as one CSV-safe string."""
    return "|".join(f"{r.vehicle}:{'-'.join(map(str, r.sites))}" for r in plan.routes)


def named_routes(routes: str, names: Sequence[str]) -> str:
    """``routes`` (:func:`routes_text`) with each site's name (the team's sites file's; its
    id where it has none) in place of its id: ``uav1:pump house-east tank|uav2:``."""
    def name(site: str) -> str:
        i = int(site)
        return names[i] if 0 <= i < len(names) and names[i] else site

    out = []
    for route in routes.split("|") if routes else []:
        vehicle, _, sites = route.partition(":")
        out.append(f"{vehicle}:{'-'.join(name(s) for s in sites.split('-') if s)}")
    return "|".join(out)


def name_columns(row: Mapping[str, Any], names: Sequence[str]) -> dict[str, str]:
    """The rounds.csv columns of a scenario with named sites: both phases' routes by name."""
    return {"sensing_route_names": named_routes(row["sensing_routes"], names),
            "cleaning_route_names": named_routes(row["cleaning_routes"], names)}


def _sensing(record: RoundRecord) -> tuple[int, float]:
    sensed = {r.site for r in record.readings}
    visited = sensed | {s for r in record.cleaning_plan.routes for s in r.sites}
    return len(sensed), (len(sensed) / len(visited) if visited else 0.0)


def round_trace(record: RoundRecord, truth: TruthSpan) -> RoundTrace:
    """One rounds.csv row from the planner's record and the truth around the round."""
    sensed, ratio = _sensing(record)
    return RoundTrace(
        round=record.round, hazard_start=float(truth.hazard_start.sum()),
        remaining_hazard=float(truth.hazard_end.sum()),
        mean_remaining_hazard=float(truth.hazard_end.mean()),
        mae=final_mae(record.mu_after, truth.hazard_end),
        mean_variance=record.mean_variance,
        sites_sensed=sensed, sensing_ratio=ratio,
        removed=float(truth.removed),
        removed_per_ugv=";".join(repr(float(truth.removed_by.get(r.vehicle, 0.0)))
                                 for r in record.cleaning_plan.routes),
        sites_resolved=int(truth.resolved),
        sensing_objective=record.sensing_plan.objective,
        sensing_feasible=record.sensing_plan.feasible,
        cleaning_objective=record.cleaning_plan.objective,
        cleaning_feasible=record.cleaning_plan.feasible,
        sensing_routes=routes_text(record.sensing_plan),
        cleaning_routes=routes_text(record.cleaning_plan),
    )


def episode_metrics(records: Sequence[RoundRecord], truths: Sequence[TruthSpan],
                    termination_round: int) -> EpisodeMetrics:
    """The four metrics of docs/method.md (plus the before-cleaning MAE) of a whole mission."""
    end = truths[-1]
    last = records[-1]
    cleared = bool(end.all_safe)
    removed_total = 0.0
    for span in truths:
        removed_total += span.removed
    return EpisodeMetrics(
        termination_round=termination_round, cleared=cleared,
        cumulative_hazard=float(sum(float(s.hazard_start.sum()) for s in truths)),
        cleaning_rate=removed_total / termination_round,
        final_mae=final_mae(final_mae_belief(last.mu_before_reports, last.mu_after,
                                             last.reports), end.hazard_end),
        final_mae_before_cleaning=final_mae(last.mu_before_reports, end.hazard_end),
    )


def belief_row(record: RoundRecord) -> dict:
    """rounds.csv of ``hazfleet run``: the RoundTrace columns that need no ground truth."""
    sensed, ratio = _sensing(record)
    return {
        "round": record.round, "mean_variance": record.mean_variance, "sites_sensed": sensed,
        "sensing_ratio": ratio, "sites_resolved": record.sites_resolved_belief,
        "remaining_belief": record.remaining_belief,
        "sensing_objective": record.sensing_plan.objective,
        "sensing_feasible": record.sensing_plan.feasible,
        "cleaning_objective": record.cleaning_plan.objective,
        "cleaning_feasible": record.cleaning_plan.feasible,
        "sensing_routes": routes_text(record.sensing_plan),
        "cleaning_routes": routes_text(record.cleaning_plan),
        "readings": len(record.readings), "reports": len(record.reports),
        **estimate_columns(record.estimates),
    }


def truth_of(scenario: Scenario) -> tuple[tuple[str, Any, Any], ...]:
    """Each key of ``[hazard]`` that ``scenario``'s ``[truth]`` sets, as ``(key, the world's
    value, the planner's)``; ``()`` without a ``[truth]`` (the world is as assumed)."""
    return tuple((key, value, getattr(scenario.hazard, key))
                 for key, value in scenario.truth_keys().items())


def truth_columns(truth: Iterable[Sequence[Any]]) -> dict[str, Any]:
    """A run's truth (:func:`truth_of`) as columns: ``truth_KEY`` (the world's value) and
    ``assumed_KEY`` (the planner's) per key; none without a ``[truth]``."""
    out: dict[str, Any] = {}
    for key, world, assumed in truth:
        out[f"truth_{key}"] = world
        out[f"assumed_{key}"] = assumed
    return out


def estimate_columns(estimates: WorldEstimates | None) -> dict[str, float]:
    """A round's estimates of the world (:mod:`planner.strategies.estimates`) as rounds.csv
    columns: per parameter ``est_NAME`` (the posterior mean), ``est_NAME_sd`` (its standard
    deviation) and ``est_NAME_prior`` (the configured value it started from); none for a
    strategy that learns none."""
    out: dict[str, float] = {}
    for e in () if estimates is None else estimates.estimates:
        out[f"est_{e.name}"] = e.mean
        out[f"est_{e.name}_sd"] = e.std
        out[f"est_{e.name}_prior"] = e.prior
    return out


def estimate_header(columns: Iterable[str]) -> list[str]:
    """The estimate columns among ``columns`` (:func:`estimate_columns`'), in the order
    rounds.csv writes them: by parameter (:data:`ESTIMATED`), mean, sd, prior."""
    have = set(columns)
    return [c for name in ESTIMATED for c in (f"est_{name}", f"est_{name}_sd",
                                              f"est_{name}_prior") if c in have]
