"""A member's pack and readiness, behind the facade (:class:`fleet_link.fleet.facade.Fleet`).

:class:`Readiness` follows what a member says of itself: BATTERY_STATUS (remaining
percent, ``time_remaining``, ``charge_state``; a :class:`BatteryChanged` each time the
percent or the failsafe state changes), GPS_RAW_INT's fix type, SYS_STATUS's pre-arm
check (MAV_SYS_STATUS_PREARM_CHECK, which PX4 and ArduPilot both report) and
HOME_POSITION. :func:`read_preflight` asks for the home position and answers
``ReadPreflight``; :func:`swap_pack` asks the simulator's world (its field team) to swap a
member's pack (MAV_CMD_USER_2, param1 = the member's sysid; docs/sitl.md).
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.commands import CommandTransaction
from fleet_link.driver import run_machine
from fleet_link.fleet.commands import CommandOutcome, PreflightReport
from fleet_link.fleet.events import BatteryChanged
from fleet_link.geo import GeoPoint, geodetic_to_enu_km
from fleet_link.link import MavlinkLink

__all__ = ["SWAP_COMMAND", "Readiness", "read_preflight", "swap_pack"]

_M = mavlink2
#: the simulator world's pack swap (param1: the vehicle's sysid)
SWAP_COMMAND = _M.MAV_CMD_USER_2
_PREARM = _M.MAV_SYS_STATUS_PREARM_CHECK
_CRITICAL = _M.MAV_BATTERY_CHARGE_STATE_CRITICAL  # CRITICAL, EMERGENCY, FAILED, UNHEALTHY


@dataclass
class Readiness:
    """What one member last said of its pack, its fix, its pre-arm check and its home."""

    sysid: int
    battery: tuple[int, bool] | None = None  # (percent, failsafe) last reported
    battery_pct: int | None = None
    gps_fix: int | None = None
    prearm_ok: bool | None = None
    home: GeoPoint | None = None

    def observe(self, msg: Any) -> BatteryChanged | None:
        """Take one of the member's messages; a :class:`BatteryChanged` when its pack's
        percent or failsafe state changed."""
        kind = msg.get_type()
        if kind == "BATTERY_STATUS" and int(msg.battery_remaining) >= 0:
            pct, critical = int(msg.battery_remaining), int(msg.charge_state) >= _CRITICAL
            self.battery_pct = pct
            left = int(getattr(msg, "time_remaining", 0) or 0)
            if (pct, critical) != self.battery:
                self.battery = (pct, critical)
                return BatteryChanged(self.sysid, pct, float(left) if left > 0 else None,
                                      critical)
        elif kind == "GPS_RAW_INT":
            self.gps_fix = int(msg.fix_type)
        elif kind == "SYS_STATUS":
            if int(msg.onboard_control_sensors_present) & _PREARM:
                self.prearm_ok = bool(int(msg.onboard_control_sensors_health) & _PREARM)
            if self.battery_pct is None and int(msg.battery_remaining) >= 0:
                self.battery_pct = int(msg.battery_remaining)
        elif kind == "HOME_POSITION":
            self.home = GeoPoint(msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)
        return None

    def complete(self) -> bool:
        return None not in (self.gps_fix, self.prearm_ok, self.battery_pct, self.home)


async def read_preflight(link: MavlinkLink, readiness: Readiness, heard: bool, home: GeoPoint,
                         *, wait_s: float, timeout: float, retries: int) -> PreflightReport:
    """The member's preflight report: its home position asked for (REQUEST_MESSAGE, again
    each ``timeout`` while it has not come), up to ``wait_s`` for its fix, pre-arm check,
    pack and home."""
    if not heard:
        return PreflightReport(False)
    sysid = readiness.sysid
    loop = asyncio.get_running_loop()
    deadline = loop.time() + wait_s
    while True:
        if readiness.home is None:  # asked again while it is missing: on a lossy link the
            # HOME_POSITION the command's ACK promises can be lost as any message can
            await run_machine(link, sysid, CommandTransaction(
                sysid, 1, _M.MAV_CMD_REQUEST_MESSAGE,
                (float(_M.MAVLINK_MSG_ID_HOME_POSITION),), timeout=timeout, retries=retries))
        until = min(deadline, loop.time() + timeout)
        while not readiness.complete() and loop.time() < until:
            await asyncio.sleep(0.05)
        if readiness.complete() or loop.time() >= deadline:
            break
    offset = None
    if readiness.home is not None:
        east, north, _ = geodetic_to_enu_km(readiness.home, home)
        offset = float(1000.0 * (east ** 2 + north ** 2) ** 0.5)
    return PreflightReport(True, bool(readiness.prearm_ok), readiness.gps_fix or 0,
                           readiness.battery_pct, offset)


async def swap_pack(world: tuple[MavlinkLink, int] | None, sysid: int, *, timeout: float,
                    retries: int) -> CommandOutcome:
    """Ask the simulator's world to swap member ``sysid``'s pack (without one: refused,
    the operator swaps it)."""
    if world is None:
        return CommandOutcome(False, error="no simulator world: swap the pack by hand")
    link, world_sysid = world
    res = await run_machine(link, world_sysid, CommandTransaction(
        world_sysid, 1, SWAP_COMMAND, (float(sysid),), timeout=timeout, retries=retries,
        gcs_system=link.config.source_system, gcs_component=link.config.source_component))
    return CommandOutcome(res.ok, res.retries, res.error or "")
