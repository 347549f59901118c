"""The planner service's plain parts: its configuration, the fleet's roles, the seeded site
layout, what a mission leaves behind, and the service's error (:mod:`planner.service.shell`;
the world's round signal is :data:`fleet_link.fleet.facade.ROUND_COMMAND`)."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from fleet_link.client import ClientConfig
from fleet_link.registry import ComponentKind, VehicleInfo
from hazmodel.layout import scenario_positions
from hazmodel.scenario import Scenario
from planner.errors import PlannerError
from planner.mission.data import MissionConfig, RoundRecord
from planner.mission.events import MissionEnded

__all__ = ["WORLD_SYSID", "REHEARSAL_SPEEDUP", "ServiceError", "Role",
           "ServiceConfig", "MissionOutcome", "site_positions", "assign_roles"]

#: default system id of the simulator's world component
WORLD_SYSID = 250
#: ``hazfleet rehearse``'s default speedup (sim seconds per real second)
REHEARSAL_SPEEDUP = 200.0


class ServiceError(PlannerError):
    """The service cannot go on (no vehicles, the world does not step, ...); one line."""


def site_positions(scenario: Scenario, seed: int) -> np.ndarray:
    """The scenario's site layout (km east/north of the depot), shape (n, 2): the team's
    own sites, or the seed's draw, as the simulator places them (:mod:`hazmodel.layout`)."""
    return scenario_positions(scenario, seed)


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
    """How the service runs a mission: the machine's settings (``mission``, journaled with
    the mission) plus the shell's own.

    ``mission.time_scale`` is the vehicle (sim) seconds per real second: 1 for real
    vehicles, at least 1 here. ``max_concurrency``: transfers and commands in flight at
    once across the fleet. ``world_sysid``: the simulator world component to step (None:
    no round signal); ``world_required`` False steps it only if it heartbeats
    (``hazfleet run``). ``resume_wait_s``: on a resume, how long to wait for each
    vehicle's MISSION_CURRENT. ``drain_s``: after the end, how long the last requests
    (vehicles sent home) may take. ``preflight_wait_s``: how long the preflight check
    waits for a vehicle's fix, pre-arm check, pack and home. ``client``: fleet_link's
    timeouts and retries.
    """

    mission: MissionConfig = field(default_factory=MissionConfig)
    max_concurrency: int = 8
    world_sysid: int | None = None
    world_required: bool = True
    discovery_timeout_s: float = 10.0
    state_period_s: float = 0.5
    resume_wait_s: float = 3.0
    drain_s: float = 10.0
    preflight_wait_s: float = 3.0
    client: ClientConfig = field(default_factory=ClientConfig)

    def __post_init__(self) -> None:
        ts = self.mission.time_scale
        if not (math.isfinite(ts) and ts >= 1.0):
            raise ServiceError(f"time_scale must be >= 1 (got {ts})")
        if self.max_concurrency < 1:
            raise ServiceError(f"max_concurrency must be >= 1 (got {self.max_concurrency})")

    def mission_config(self, *, stop_rule: Literal["belief", "external"] = "belief"
                       ) -> MissionConfig:
        """The machine's settings with the round signal on when a world is configured."""
        return replace(self.mission, world=self.world_sysid is not None, stop_rule=stop_rule)


@dataclass(frozen=True)
class MissionOutcome:
    """The mission's end (or where it stopped): rounds, why, counters."""

    rounds: tuple[RoundRecord, ...]
    finished: bool  # the stop condition held
    termination_round: int
    counters: dict[str, int]
    ended: MissionEnded | None = None  # None: interrupted before the end
    stopped_in: str = ""  # where an interrupted mission stood
