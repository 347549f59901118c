"""The MAVLink mission protocol as pure state machines (see :mod:`fleet_link.mission_protocol`).

* :mod:`fleet_link.mission.machine` -- the base of every machine: stage enum, transition
  table checked by ``_move``, named timers (``next_timer()`` their minimum).
* :mod:`fleet_link.mission.items` -- MissionItem, Timeouts, MissionResult, missions_equal.
* :mod:`fleet_link.mission.ground` -- the transfers' base, MissionDownload, MissionClear;
  :mod:`fleet_link.mission.upload` -- MissionUpload.
* :mod:`fleet_link.mission.vehicle` -- VehicleMissionServer (PX4 / ArduPilot behaviour).
"""

from fleet_link.mission.ground import MissionClear, MissionDownload
from fleet_link.mission.items import (
    MissionItem,
    MissionResult,
    Timeouts,
    ack_name,
    missions_equal,
    normalize_frame,
    renumber,
)
from fleet_link.mission.upload import MissionUpload
from fleet_link.mission.vehicle import VehicleMissionServer

__all__ = [
    "MissionClear",
    "MissionDownload",
    "MissionItem",
    "MissionResult",
    "MissionUpload",
    "Timeouts",
    "VehicleMissionServer",
    "ack_name",
    "missions_equal",
    "normalize_frame",
    "renumber",
]
