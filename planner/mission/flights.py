"""One vehicle's mission in one phase of one round: its states, its transition table, its end.

A flight is born ``uploading`` when the mission machine plans a route for a
vehicle, and moves only through :data:`TRANSITIONS` (any other move is a bug and
raises :class:`~planner.errors.FlightError`, a MissionError). Its deadline and its grace
period after a disarm are the machine's named timers.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

from hazmodel.scenario import Scenario
from planner.errors import FlightError

__all__ = ["FlightState", "OPEN", "TRANSITIONS", "Flight", "FlightOutcome", "flight_deadline_s"]

Phase = Literal["sensing", "cleaning"]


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


class FlightState(enum.Enum):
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


S = FlightState
OPEN = (S.UPLOADING, S.UPLOADED, S.ARMING, S.ARMED, S.STARTING, S.RUNNING)

#: (state, trigger) -> next state; any other pair is a bug (FlightError)
TRANSITIONS: dict[tuple[FlightState, str], FlightState] = {
    (S.UPLOADING, "uploaded"): S.UPLOADED,
    (S.UPLOADING, "upload_failed"): S.UPLOAD_FAILED,
    (S.UPLOADED, "arm"): S.ARMING,
    # resumed: the vehicle no longer holds the mission, and it has not started: again
    (S.UPLOADED, "reupload"): S.UPLOADING,
    (S.ARMING, "reupload"): S.UPLOADING,
    (S.ARMED, "reupload"): S.UPLOADING,
    (S.ARMING, "armed"): S.ARMED,
    (S.ARMING, "arm_failed"): S.START_FAILED,
    (S.ARMED, "start"): S.STARTING,
    (S.ARMED, "rearm"): S.ARMING,  # resumed: it disarmed while the planner was down
    (S.STARTING, "rearm"): S.ARMING,
    (S.STARTING, "started"): S.RUNNING,
    (S.STARTING, "start_failed"): S.START_FAILED,
    (S.RUNNING, "finished"): S.FINISHED,
    (S.RUNNING, "deadline"): S.TIMEOUT,
    (S.RUNNING, "disarmed"): S.ABORTED,
    **{(s, "lost"): S.LOST for s in OPEN},
    **{(s, "recalled"): S.ABORTED for s in OPEN},
}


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
    started_at: float | None = None
    ended_at: float | None = None

    def move(self, trigger: str) -> FlightState:
        nxt = TRANSITIONS.get((self.state, trigger))
        if nxt is None:
            raise FlightError(f"flight {self.id} ({self.vehicle}): no transition from "
                               f"{self.state.value} on {trigger}")
        self.state = nxt
        return nxt

    def missing(self, status: str) -> tuple[list[int], list[int]]:
        """The sites without a reading, as (lost, unobserved): a finished flight passed them
        all; a flight that ended early passed those up to its last reached item."""
        missing = [s for s in self.sites if s not in self.values]
        if status == "finished":
            return missing, []
        if status in ("lost", "timeout", "aborted") and self.mission_id:
            far = 1 << 30
            return ([s for s in missing if self.seq_of.get(s, far) <= self.max_reached_seq],
                    [s for s in missing if self.seq_of.get(s, far) > self.max_reached_seq])
        return [], missing


@dataclass(frozen=True)
class FlightOutcome:
    """How one vehicle's flight of one round ended."""

    vehicle: str
    status: str  # a terminal FlightState value, or "skipped"
    sites: tuple[int, ...]
    received: tuple[int, ...]  # sites with a reading / report, in arrival order
    values: Mapping[int, float]
    arrivals: Mapping[int, float]  # site -> time the reading arrived (the events' clock)
    retries: int
    deadline_s: float
    elapsed_s: float


