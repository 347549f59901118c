"""The mission machine's plain data: its configuration, what a round leaves behind, its
counters, what it knows of a vehicle and which readings it takes (:mod:`planner.mission.machine`; its stages are in
:mod:`planner.mission.stages`)."""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass
from typing import Any, ClassVar, Literal

import numpy as np

from hazmodel.scenario import Scenario, reading_bounds
from planner.beliefs import CleanReport, Reading
from planner.errors import MissionError
from planner.mission.events import HomeReason, ReadingKind
from planner.mission.flights import FlightOutcome
from planner.routing.problems import Plan
from planner.strategies.estimates import WorldEstimates

__all__ = ["MissionConfig", "RoundRecord", "WorldEstimated", "MissionCounters", "VehicleState",
           "plausible_reading"]


@dataclass(frozen=True)
class MissionConfig:
    """How a mission runs (journaled with it; every field is plain data).

    ``time_scale``: vehicle seconds per second of the events' clock (a SITL
    speedup; 1 for real vehicles); flight deadlines are divided by it.
    ``deadline_factor``/``deadline_slack_s`` widen a flight's nominal duration
    (vehicle seconds); ``protocol_slack_s`` is added for uploads and commands.
    ``upload_attempts``/``command_attempts``: attempts around fleet_link's own retries.
    ``world``: signal a simulator world's round after each round. ``stop_rule``:
    ``belief`` (every site resolved in the belief) or ``external`` (ask with
    :class:`NeedVerdict`: the simulator's truth, in a rehearsal or headless).
    ``abort_grace_s``: after a flying vehicle says disarmed, how long before its
    flight ends as aborted. ``max_rounds``: None is the scenario's T. ``preflight``:
    check every vehicle before round 1 and end the mission, unflown, on a failure
    (:mod:`planner.mission.preflight`).
    ``max_reading``: the largest hazard reading accepted; None derives it from the
    scenario (:func:`hazmodel.scenario.reading_bounds`: K plus ten noise deviations).
    """

    strategy: str = "bucb"
    seed: int = 0
    time_scale: float = 1.0
    deadline_factor: float = 1.5
    deadline_slack_s: float = 60.0
    protocol_slack_s: float = 10.0
    upload_attempts: int = 3
    command_attempts: int = 3
    world: bool = False
    stop_rule: Literal["belief", "external"] = "belief"
    timed_out_rest_rounds: int = 1
    abort_grace_s: float = 2.0
    max_rounds: int | None = None
    max_reading: float | None = None
    preflight: bool = False  # check every vehicle before round 1, refuse on a failure

    def __post_init__(self) -> None:
        if self.max_reading is not None and not (
                math.isfinite(self.max_reading) and self.max_reading > 0):
            raise MissionError(f"max_reading must be > 0 (got {self.max_reading})")
        if not (math.isfinite(self.time_scale) and self.time_scale > 0):
            raise MissionError(f"time_scale must be > 0 (got {self.time_scale})")
        if self.upload_attempts < 1 or self.command_attempts < 1:
            raise MissionError("the attempt counts must be >= 1")
        if self.deadline_factor < 1.0 or self.deadline_slack_s < 0 or self.protocol_slack_s < 0:
            raise MissionError("deadline_factor must be >= 1 and the slacks >= 0")
        if not (math.isfinite(self.abort_grace_s) and self.abort_grace_s >= 0):
            raise MissionError(f"abort_grace_s must be >= 0 (got {self.abort_grace_s})")
        if self.stop_rule not in ("belief", "external"):
            raise MissionError(f"stop_rule must be belief or external (got {self.stop_rule!r})")

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def reading_range(self, scenario: Scenario) -> tuple[float, float]:
        """The hazard readings the mission accepts (a reading outside is refused):
        :func:`hazmodel.scenario.reading_bounds`, topped by ``max_reading`` if it is set."""
        low, high = reading_bounds(scenario)
        return low, high if self.max_reading is None else self.max_reading


@dataclass(frozen=True)
class RoundRecord:
    """What one round did, as the planner saw it."""

    round: int
    sensing_plan: Plan
    cleaning_plan: Plan
    readings: tuple[Reading, ...]
    reports: tuple[CleanReport, ...]
    sensing: tuple[FlightOutcome, ...]
    cleaning: tuple[FlightOutcome, ...]
    mu_before_reports: np.ndarray
    mu_after: np.ndarray
    mean_variance: float
    sites_resolved_belief: int
    remaining_belief: float
    #: what the strategy estimates of the world's parameters after the round's reports
    #: (:mod:`planner.strategies.estimates`); None for a strategy that learns none
    estimates: WorldEstimates | None = None


@dataclass(frozen=True)
class WorldEstimated:
    """An action: what the strategy estimates of the world's parameters after round
    ``round``'s reports (journaled after :class:`~planner.mission.events.RoundEnds`; never
    for a strategy that learns none). ``estimates``: :meth:`WorldEstimates.as_dict`."""

    KIND: ClassVar[str] = "world_estimates"
    round: int
    estimates: dict[str, dict[str, float]]

    @classmethod
    def of(cls, estimates: WorldEstimates) -> WorldEstimated:
        return cls(int(estimates.round), {name: {k: float(v) for k, v in e.items()}
                                          for name, e in estimates.as_dict().items()})

    def world(self) -> WorldEstimates:
        return WorldEstimates.from_dict(self.round, self.estimates)


@dataclass
class MissionCounters:
    """What went wrong (and was survived) over the whole mission."""

    retries: int = 0
    readings_received: int = 0
    readings_lost: int = 0  # a site the UAV passed without its reading reaching us
    readings_unobserved: int = 0  # sites of a dropped UAV it never reached
    readings_dropped: int = 0  # readings refused (duplicates, unknown mission, ...)
    readings_out_of_range: int = 0  # of those: NaN, infinite, negative or absurd values
    reports_received: int = 0
    reports_lost: int = 0
    vehicles_lost: int = 0
    vehicles_returned: int = 0
    vehicles_timed_out: int = 0
    vehicles_aborted: int = 0
    upload_failures: int = 0
    start_failures: int = 0
    resumes: int = 0
    fence_failures: int = 0  # vehicles not given the geofence (not flown)
    fence_breaches: int = 0  # flights ended by a geofence breach
    battery_failsafes: int = 0  # flights ended by a vehicle's low-battery failsafe
    pack_swaps: int = 0  # packs the planner had swapped

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class VehicleState:
    """What the machine knows of one vehicle of the fleet."""

    name: str
    sysid: int
    kind: Literal["uav", "ugv"]
    alive: bool = True
    armed: bool | None = None  # None: not heard yet
    rest_until_round: int = 0
    recalled: bool = False
    homing: HomeReason | None = None  # a SendHome not yet acknowledged (asked again on a resume)


def plausible_reading(kind: ReadingKind, value: Any, reading_range: tuple[float, float]) -> bool:
    """A hazard reading is a finite number in ``reading_range``; a cleaning report is 1.0
    (hazard remains) or 0.0 (safe). Anything else never reaches a belief."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return False
    value = float(value)
    if kind is ReadingKind.HAZARD:
        low, high = reading_range
        return math.isfinite(value) and low <= value <= high
    return value in (0.0, 1.0)
