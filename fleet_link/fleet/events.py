"""What a mission's fleet heard, as typed events (:class:`fleet_link.fleet.facade.Fleet`).

Every event of a member carries its ``sysid``; :class:`ReadingsRefused` counts readings
the collector dropped, whoever sent them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

__all__ = ["FleetEvent", "VehicleSeen", "LinkLost", "LinkBack", "ArmedChanged", "ItemReached",
           "MissionDone", "CurrentItem", "HazardReading", "CleaningReport", "ReadingsRefused",
           "StatusLine", "ForeignSysid", "FenceBreached", "BatteryChanged"]

@dataclass(frozen=True)
class VehicleSeen:
    """A vehicle's first heartbeat on a link (``kind``: multicopter, rover, generic)."""

    sysid: int
    kind: str


@dataclass(frozen=True)
class LinkLost:
    """A member fell silent on its own link for the link's loss timeout."""

    sysid: int
    silent_for: float


@dataclass(frozen=True)
class LinkBack:
    """A lost member heartbeats again on its own link."""

    sysid: int


@dataclass(frozen=True)
class ArmedChanged:
    """A member's heartbeat armed state (see the module docstring for when)."""

    sysid: int
    armed: bool


@dataclass(frozen=True)
class ItemReached:
    """A member reached mission item ``seq`` (once per pass)."""

    sysid: int
    seq: int


@dataclass(frozen=True)
class MissionDone:
    """A member's mission is complete (``seq``: the count or the last seq)."""

    sysid: int
    seq: int


@dataclass(frozen=True)
class CurrentItem:
    """A member's MISSION_CURRENT: the item it flies to, of ``total``; ``complete``."""

    sysid: int
    seq: int
    total: int
    complete: bool


@dataclass(frozen=True)
class HazardReading:
    """A hazard reading attributed to ``site`` of the member's mission ``mission_id``."""

    sysid: int
    mission_id: int
    site: int
    value: float


@dataclass(frozen=True)
class CleaningReport:
    """A cleaning report (1.0: hazard remains, 0.0: safe) for ``site`` of ``mission_id``."""

    sysid: int
    mission_id: int
    site: int
    value: float


@dataclass(frozen=True)
class ReadingsRefused:
    """``count`` readings the collector dropped (unattributable, duplicate, spoofed)."""

    count: int


@dataclass(frozen=True)
class StatusLine:
    """A member's whole STATUSTEXT line of severity WARNING (or ERROR and worse)."""

    sysid: int
    level: Literal["warning", "error"]
    text: str


@dataclass(frozen=True)
class ForeignSysid:
    """A member's sysid heard on another member's link (dropped, counted)."""

    sysid: int


@dataclass(frozen=True)
class FenceBreached:
    """A member says it breached its geofence: ArduPilot's FENCE_STATUS turning to
    breached, or a STATUSTEXT of either firmware saying so (``text``)."""

    sysid: int
    text: str


@dataclass(frozen=True)
class BatteryChanged:
    """A member's pack (BATTERY_STATUS) changed its percent or its failsafe state:
    ``time_left_s`` None where the firmware does not estimate it, ``critical`` once the
    charge state is critical or worse (its low-battery failsafe)."""

    sysid: int
    pct: int
    time_left_s: float | None
    critical: bool


FleetEvent = (VehicleSeen | LinkLost | LinkBack | ArmedChanged | ItemReached | MissionDone
              | CurrentItem | HazardReading | CleaningReport | ReadingsRefused | StatusLine
              | ForeignSysid | FenceBreached | BatteryChanged)
