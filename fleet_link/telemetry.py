"""One vehicle's telemetry from its messages, as a pure tracker (no I/O, no clock).

:class:`Telemetry` takes every message a vehicle sends (``receive(msg, now)``) and
returns what it tells: mission progress (:class:`~fleet_link.commands.MissionEvent`,
de-duplicated by :class:`~fleet_link.commands.MissionProgress`), the armed flag of each
HEARTBEAT (:class:`ArmedState`), the position from GLOBAL_POSITION_INT
(:class:`Position`) and the battery from SYS_STATUS (:class:`Battery`); it keeps the
last position and battery. :class:`fleet_link.client.VehicleClient` feeds it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from fleet_link.commands import MissionEvent, MissionProgress

__all__ = ["ArmedState", "Position", "Battery", "Telemetry", "TelemetryEvent"]

_ARMED_FLAG = 128  # MAV_MODE_FLAG_SAFETY_ARMED in HEARTBEAT.base_mode


@dataclass(frozen=True)
class ArmedState:
    """One autopilot HEARTBEAT's armed flag; ``time`` is link time (one per heartbeat)."""

    armed: bool
    time: float


@dataclass(frozen=True)
class Position:
    """From GLOBAL_POSITION_INT: degrees, metres (AMSL and relative), boot time ms."""

    lat: float
    lon: float
    alt_m: float
    relative_alt_m: float
    time_boot_ms: int


@dataclass(frozen=True)
class Battery:
    """From SYS_STATUS: volts, amps (None if unknown), remaining percent (None if unknown)."""

    voltage_v: float | None
    current_a: float | None
    remaining_pct: int | None


TelemetryEvent = MissionEvent | ArmedState | Position | Battery


class Telemetry:
    """What vehicle ``sysid`` (its component ``compid``) says of itself.

    Progress comes from any component of the vehicle (as
    :class:`~fleet_link.commands.MissionProgress` filters); heartbeats, positions and
    battery states only from ``compid``.
    """

    def __init__(self, sysid: int, compid: int = 1) -> None:
        self.compid = compid
        self.progress = MissionProgress(sysid, compid)
        self.position: Position | None = None
        self.battery: Battery | None = None

    def receive(self, msg: Any, now: float) -> list[TelemetryEvent]:
        """The events of one message of this vehicle (often none)."""
        mtype = msg.get_type()
        if mtype in ("MISSION_CURRENT", "MISSION_ITEM_REACHED"):
            return list(self.progress.receive(msg, now))
        if msg.get_srcComponent() != self.compid:
            return []
        if mtype == "HEARTBEAT":
            return [ArmedState(bool(int(msg.base_mode) & _ARMED_FLAG), now)]
        if mtype == "GLOBAL_POSITION_INT":
            self.position = Position(msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0,
                                     msg.relative_alt / 1000.0, int(msg.time_boot_ms))
            return [self.position]
        if mtype == "SYS_STATUS":
            self.battery = Battery(
                None if msg.voltage_battery == 65535 else msg.voltage_battery / 1000.0,
                None if msg.current_battery == -1 else msg.current_battery / 100.0,
                None if msg.battery_remaining == -1 else int(msg.battery_remaining),
            )
            return [self.battery]
        return []
