"""The planner service's plain parts: its configuration, the fleet's roles, the seeded site
layout, what a mission leaves behind, and the service's error (:mod:`planner.service`)."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from fleet_link.client import ClientConfig
from fleet_link.registry import ComponentKind, VehicleInfo
from hazmodel.layout import draw_positions, layout_generator
from planner.errors import PlannerError
from planner.mission import MissionConfig, RoundRecord
from planner.mission_events import MissionEnded
from planner.scenario import Scenario

__all__ = ["ROUND_COMMAND", "WORLD_SYSID", "REHEARSAL_SPEEDUP", "ServiceError", "Role",
           "ServiceConfig", "MissionOutcome", "site_positions", "assign_roles"]

#: COMMAND_LONG of the simulator's round signal (MAV_CMD_USER_1, param1 = new round).
ROUND_COMMAND = 31010
#: default system id of the simulator's world component
WORLD_SYSID = 250
#: ``hazfleet rehearse``'s default speedup (sim seconds per real second)
REHEARSAL_SPEEDUP = 200.0


class ServiceError(PlannerError):
    """The service cannot go on (no vehicles, the world does not step, ...); one line."""


def site_positions(scenario: Scenario, seed: int) -> np.ndarray:
    """The scenario's seeded site layout (km east/north of the depot), shape (n, 2): the
    simulator's draw too (:mod:`hazmodel.layout`)."""
    return draw_positions(layout_generator(seed), scenario.sites.count,
                          scenario.sites.half_width_km)


@dataclass(frozen=True)
class Role:
    """A fleet role (``uav1``, ``ugv2``...) bound to one vehicle."""

    name: str
    sysid: int
    kind: Literal["uav", "ugv"]


def assign_roles(infos: Iterable[VehicleInfo]) -> list[Role]:
    """Multicopters become ``uav1..`` and rovers ``ugv1..``, each by sysid order; other
    components (ground stations, the simulator's world, generic autopilots) get no role."""
    seen: dict[int, VehicleInfo] = {}
    for info in infos:
        seen.setdefault(info.sysid, info)
    uavs = sorted(s for s, i in seen.items() if i.kind is ComponentKind.MULTICOPTER)
    ugvs = sorted(s for s, i in seen.items() if i.kind is ComponentKind.ROVER)
    return ([Role(f"uav{k + 1}", s, "uav") for k, s in enumerate(uavs)]
            + [Role(f"ugv{k + 1}", s, "ugv") for k, s in enumerate(ugvs)])


@dataclass(frozen=True)
class ServiceConfig:
    """How the service runs a mission: the machine's settings (:meth:`mission`) plus the
    shell's own (concurrency, discovery, the bus's state period, fleet_link's client).

    ``time_scale``: vehicle (sim) seconds per real second (1 for real vehicles).
    ``world_sysid``: the simulator world component to step (None: no round signal);
    ``world_required`` False steps it only if it heartbeats (``hazfleet run``).
    ``resume_wait_s``: on a resume, how long to wait for each vehicle's MISSION_CURRENT.
    ``drain_s``: after the end, how long the last requests (vehicles sent home) may take.
    """

    strategy: str = "bucb"
    seed: int = 0
    time_scale: float = 1.0
    deadline_factor: float = 1.5
    deadline_slack_s: float = 60.0
    protocol_slack_s: float = 10.0
    max_concurrency: int = 8
    upload_attempts: int = 3
    command_attempts: int = 3
    world_sysid: int | None = None
    world_required: bool = True
    discovery_timeout_s: float = 10.0
    state_period_s: float = 0.5
    timed_out_rest_rounds: int = 1
    abort_grace_s: float = 2.0
    max_rounds: int | None = None
    resume_wait_s: float = 3.0
    drain_s: float = 10.0
    client: ClientConfig = field(default_factory=ClientConfig)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.time_scale) and self.time_scale >= 1.0):
            raise ServiceError(f"time_scale must be >= 1 (got {self.time_scale})")
        if self.max_concurrency < 1 or self.upload_attempts < 1 or self.command_attempts < 1:
            raise ServiceError("max_concurrency and the attempt counts must be >= 1")
        if self.deadline_factor < 1.0 or self.deadline_slack_s < 0 or self.protocol_slack_s < 0:
            raise ServiceError("deadline_factor must be >= 1 and the slacks >= 0")
        if not (math.isfinite(self.abort_grace_s) and self.abort_grace_s >= 0):
            raise ServiceError(f"abort_grace_s must be >= 0 (got {self.abort_grace_s})")

    def mission(self, *, stop_rule: Literal["belief", "external"] = "belief") -> MissionConfig:
        return MissionConfig(
            strategy=self.strategy, seed=self.seed, time_scale=self.time_scale,
            deadline_factor=self.deadline_factor, deadline_slack_s=self.deadline_slack_s,
            protocol_slack_s=self.protocol_slack_s, upload_attempts=self.upload_attempts,
            command_attempts=self.command_attempts, world=self.world_sysid is not None,
            stop_rule=stop_rule, timed_out_rest_rounds=self.timed_out_rest_rounds,
            abort_grace_s=self.abort_grace_s, max_rounds=self.max_rounds)


@dataclass(frozen=True)
class MissionOutcome:
    """The mission's end (or where it stopped): rounds, why, counters."""

    rounds: tuple[RoundRecord, ...]
    finished: bool  # the stop condition held
    termination_round: int
    counters: dict[str, int]
    ended: MissionEnded | None = None  # None: interrupted before the end
    stopped_in: str = ""  # where an interrupted mission stood
