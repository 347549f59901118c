"""One vehicle's mission in one phase of one round: its states, its transition table, its end.

A flight is born ``uploading`` when the mission machine plans a route for a
vehicle, and moves only through :data:`TRANSITIONS` (``(state, trigger) -> state``, checked
when this module is imported by :func:`planner.mission.stages.check_table`; any other move
is a bug and raises :class:`~planner.errors.FlightError`, a MissionError). Its deadline and
its grace period after a disarm are named timers (:mod:`planner.mission.phase`). How it
ended is its :class:`FlightStatus`.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

from hazmodel.scenario import Scenario
from planner.errors import FlightError
from planner.mission.events import Phase
from planner.mission.stages import check_table

__all__ = ["FlightState", "FlightTrigger", "FlightStatus", "OPEN", "TRANSITIONS", "Flight",
           "FlightOutcome", "flight_deadline_s"]


def flight_deadline_s(scenario: Scenario, kind: Literal["uav", "ugv"], distance_km: float,
                      n_sites: int, *, factor: float = 1.5, slack_s: float = 60.0) -> float:
    """How long (vehicle seconds) a flight of ``distance_km`` through ``n_sites`` may take:
    travel at cruise speed, the dwells, a UAV's climb and descent at 1 m/s, times
    ``factor``, plus ``slack_s``."""
    fl = scenario.fleet
    if kind == "uav":
        nominal = (distance_km * 1000.0 / fl.uav_speed_mps + n_sites * fl.sensing_dwell_s
                   + 2.0 * fl.survey_altitude_m)
    else:
        nominal = distance_km * 1000.0 / fl.ugv_speed_mps + n_sites * fl.cleaning_dwell_s
    return nominal * factor + slack_s


# ----------------------------------------------------------------------------- flights


class FlightState(enum.StrEnum):
    UPLOADING = "uploading"
    UPLOADED = "uploaded"  # waiting for the phase's other uploads
    ARMING = "arming"
    ARMED = "armed"  # waiting for the phase's other arms
    STARTING = "starting"
    RUNNING = "running"
    FINISHED = "finished"
    LOST = "lost"
    TIMEOUT = "timeout"
    ABORTED = "aborted"
    UPLOAD_FAILED = "upload_failed"
    START_FAILED = "start_failed"
    BREACHED = "breached"  # it breached the geofence: its firmware's fence action took over


class FlightTrigger(enum.StrEnum):
    """What moves a flight (:data:`TRANSITIONS`)."""

    UPLOADED = "uploaded"
    UPLOAD_FAILED = "upload_failed"
    ARM = "arm"
    ARMED = "armed"
    ARM_FAILED = "arm_failed"
    START = "start"
    STARTED = "started"
    START_FAILED = "start_failed"
    FINISHED = "finished"
    DEADLINE = "deadline"
    DISARMED = "disarmed"
    LOST = "lost"
    RECALLED = "recalled"
    REUPLOAD = "reupload"  # resumed: the vehicle no longer holds the mission
    REARM = "rearm"  # resumed: it disarmed, unflown, while the planner was down
    BREACHED = "breached"  # it says it breached the geofence
    FAILSAFE = "failsafe"  # its low-battery failsafe tripped: it returns on its own


class FlightStatus(enum.StrEnum):
    """How a flight ended (:attr:`FlightOutcome.status`): its terminal state, or skipped."""

    FINISHED = "finished"
    LOST = "lost"
    TIMEOUT = "timeout"
    ABORTED = "aborted"
    UPLOAD_FAILED = "upload_failed"
    START_FAILED = "start_failed"
    BREACHED = "breached"
    SKIPPED = "skipped"  # the plan gave the vehicle no site: no flight


S, T = FlightState, FlightTrigger
OPEN = (S.UPLOADING, S.UPLOADED, S.ARMING, S.ARMED, S.STARTING, S.RUNNING)

#: (state, trigger) -> next state; any other pair is a bug (FlightError)
TRANSITIONS: dict[tuple[FlightState, FlightTrigger], FlightState] = {
    (S.UPLOADING, T.UPLOADED): S.UPLOADED,
    (S.UPLOADING, T.UPLOAD_FAILED): S.UPLOAD_FAILED,
    (S.UPLOADED, T.ARM): S.ARMING,
    # resumed: the vehicle no longer holds the mission, and it has not started: again
    (S.UPLOADED, T.REUPLOAD): S.UPLOADING,
    (S.ARMING, T.REUPLOAD): S.UPLOADING,
    (S.ARMED, T.REUPLOAD): S.UPLOADING,
    (S.ARMING, T.ARMED): S.ARMED,
    (S.ARMING, T.ARM_FAILED): S.START_FAILED,
    (S.ARMED, T.START): S.STARTING,
    (S.ARMED, T.REARM): S.ARMING,  # resumed: it disarmed while the planner was down
    (S.STARTING, T.REARM): S.ARMING,
    (S.STARTING, T.STARTED): S.RUNNING,
    (S.STARTING, T.START_FAILED): S.START_FAILED,
    (S.RUNNING, T.FINISHED): S.FINISHED,
    (S.RUNNING, T.DEADLINE): S.TIMEOUT,
    (S.RUNNING, T.DISARMED): S.ABORTED,
    (S.STARTING, T.BREACHED): S.BREACHED,  # flying (the start's answer lost)
    (S.RUNNING, T.BREACHED): S.BREACHED,
    (S.STARTING, T.FAILSAFE): S.ABORTED,
    (S.RUNNING, T.FAILSAFE): S.ABORTED,
    **{(s, T.LOST): S.LOST for s in OPEN},
    **{(s, T.RECALLED): S.ABORTED for s in OPEN},
}
check_table("FlightState", TRANSITIONS, FlightState, FlightTrigger, S.UPLOADING,
            set(FlightState) - set(OPEN), always=(T.LOST, T.RECALLED))


@dataclass
class Flight:
    id: int
    vehicle: str
    phase: Phase
    round: int
    sites: tuple[int, ...]
    loads: tuple[float, ...]
    deadline_s: float
    state: FlightState = S.UPLOADING
    attempts: int = 1
    retries: int = 0
    mission_id: int = 0
    seq_of: dict[int, int] = field(default_factory=dict)  # site -> seq on the vehicle
    items: int = 0
    values: dict[int, float] = field(default_factory=dict)
    arrivals: dict[int, float] = field(default_factory=dict)
    order: list[int] = field(default_factory=list)
    reached: set[int] = field(default_factory=set)
    max_reached_seq: int = -1
    ran: bool = False
    resumed: bool = False  # it flew while the planner was down
    saw_finish: bool = False
    breach_text: str = ""
    failsafe: bool = False  # ended by its low-battery failsafe
    started_at: float | None = None
    ended_at: float | None = None

    def move(self, trigger: FlightTrigger) -> FlightState:
        """The one way a flight's state changes (:data:`TRANSITIONS`)."""
        nxt = TRANSITIONS.get((self.state, trigger))
        if nxt is None:
            raise FlightError(f"flight {self.id} ({self.vehicle}): no transition from "
                              f"{self.state.value} on {trigger}")
        self.state = nxt
        return nxt

    def breach_leg(self) -> tuple[int | None, int | None]:
        """The leg it was on (sites; None: the depot): from the last site it reached (or
        read) to the next one of its route, or home."""
        last = -1
        for i, site in enumerate(self.sites):
            if site in self.values or self.seq_of.get(site, 1 << 30) <= self.max_reached_seq:
                last = i
        start = self.sites[last] if last >= 0 else None
        end = self.sites[last + 1] if last + 1 < len(self.sites) else None
        return start, end

    def missing(self, status: FlightStatus) -> tuple[list[int], list[int]]:
        """The sites without a reading, as (lost, unobserved): a finished flight passed them
        all; a flight that ended early passed those up to its last reached item."""
        missing = [s for s in self.sites if s not in self.values]
        if status is FlightStatus.FINISHED:
            return missing, []
        if status in (FlightStatus.LOST, FlightStatus.TIMEOUT, FlightStatus.ABORTED,
                      FlightStatus.BREACHED) and self.mission_id:
            far = 1 << 30
            return ([s for s in missing if self.seq_of.get(s, far) <= self.max_reached_seq],
                    [s for s in missing if self.seq_of.get(s, far) > self.max_reached_seq])
        return [], missing


@dataclass(frozen=True)
class FlightOutcome:
    """How one vehicle's flight of one round ended."""

    vehicle: str
    status: FlightStatus
    sites: tuple[int, ...]
    received: tuple[int, ...]  # sites with a reading / report, in arrival order
    values: Mapping[int, float]
    arrivals: Mapping[int, float]  # site -> time the reading arrived (the events' clock)
    retries: int
    deadline_s: float
    elapsed_s: float


