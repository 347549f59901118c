"""What the mission's rounds leave behind: :class:`RoundBook`.

A part of :class:`planner.mission.machine.MissionRun` with its own state: the round's
plans, its sensing outcomes and readings while the round is open, and the
:class:`~planner.mission.data.RoundRecord` of every closed round. It turns the phases'
outcomes into what the belief takes (readings in plan order, cleaning reports in visit
order); the machine feeds them to its :class:`planner.core.RoundPlanner`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from planner.beliefs import CleanReport, Reading
from planner.core import CleaningVisit
from planner.mission.data import RoundRecord
from planner.mission.events import Phase
from planner.mission.flights import FlightOutcome
from planner.routing.problems import Plan
from planner.strategies.estimates import WorldEstimates

__all__ = ["RoundBook", "remaining_belief"]


def remaining_belief(mu: np.ndarray, resolved: np.ndarray) -> float:
    """The hazard the belief has left: the sum of mu over the unresolved sites."""
    return math.fsum(float(m) for m, r in zip(mu, resolved) if not r)


class RoundBook:
    """The open round's plans and sensing, and the record of every closed round."""

    def __init__(self) -> None:
        self.records: list[RoundRecord] = []
        self.plans: dict[Phase, Plan] = {}
        self.sensing: tuple[FlightOutcome, ...] = ()
        self.readings: tuple[Reading, ...] = ()

    def begin(self) -> None:
        self.plans.clear()

    def sensing_closed(self, t: int, outcomes: tuple[FlightOutcome, ...]) -> tuple[Reading, ...]:
        """The readings of round ``t``'s sensing, in plan order (route by route), as the
        belief update lists them."""
        got = {o.vehicle: o.values for o in outcomes}
        self.sensing = outcomes
        self.readings = tuple(Reading(site, float(got[r.vehicle][site]), t)
                              for r in self.plans[Phase.SENSING].routes for site in r.sites
                              if site in got[r.vehicle])
        return self.readings

    @staticmethod
    def cleaning_reports(t: int, outcomes: tuple[FlightOutcome, ...],
                         visits: Iterable[CleaningVisit]) -> tuple[CleanReport, ...]:
        """The reports of round ``t``'s cleaning, in visit order (a value of 1: the hazard
        remains)."""
        got = {o.vehicle: o.values for o in outcomes}
        return tuple(CleanReport(v.site, v.planned, bool(got[v.vehicle][v.site] >= 0.5), t)
                     for v in visits if v.site in got[v.vehicle])

    def close(self, t: int, reports: tuple[CleanReport, ...],
              cleaning: tuple[FlightOutcome, ...], mu_before: np.ndarray, mu: np.ndarray,
              var: np.ndarray, resolved: np.ndarray,
              estimates: WorldEstimates | None = None) -> RoundRecord:
        """Round ``t`` is closed (the belief after its reports is ``mu``, ``var``,
        ``resolved``; the strategy's estimates of the world then, ``estimates``, are
        recorded as round ``t``'s): its record."""
        if estimates is not None and estimates.round != t:
            estimates = WorldEstimates(t, estimates.estimates)
        record = RoundRecord(
            round=t, sensing_plan=self.plans[Phase.SENSING],
            cleaning_plan=self.plans[Phase.CLEANING], readings=self.readings, reports=reports,
            sensing=self.sensing, cleaning=cleaning, mu_before_reports=mu_before,
            mu_after=mu.copy(), mean_variance=float(var.mean()),
            sites_resolved_belief=int(resolved.sum()),
            remaining_belief=remaining_belief(mu, resolved), estimates=estimates)
        self.records.append(record)
        return record
