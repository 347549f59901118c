"""Telemetry of a simulated vehicle: the periodic streams and the messages on request.

:class:`Telemetry` sends HEARTBEAT, GLOBAL_POSITION_INT, SYS_STATUS (+
EXTENDED_SYS_STATE) and MISSION_CURRENT at the configured rates (changed by
MAV_CMD_SET_MESSAGE_INTERVAL), builds the messages MAV_CMD_REQUEST_MESSAGE
asks for (also HOME_POSITION and AUTOPILOT_VERSION), and holds the queue of
delayed copies (repeated MISSION_ITEM_REACHED and readings). Firmware
differences (HEARTBEAT.autopilot and custom_mode, the end-of-mission
MISSION_CURRENT, AUTOPILOT_VERSION) come from the vehicle's
:class:`~sitl_sim.flavors.SimFlavor`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink2

from hazmodel.battery import reported_pct
from sitl_sim.modes import SimMode

if TYPE_CHECKING:
    from sitl_sim.vehicle import SimVehicle

__all__ = ["STREAM_IDS", "Telemetry"]

_M = mavlink2

_SENSORS = (
    _M.MAV_SYS_STATUS_SENSOR_3D_GYRO | _M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | _M.MAV_SYS_STATUS_SENSOR_3D_MAG | _M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | _M.MAV_SYS_STATUS_SENSOR_GPS
)
#: Message ids of the streams SET_MESSAGE_INTERVAL may change, and their stream.
#: the fastest a stream may be set to (as ArduPilot, whose streams follow its 50 Hz loop)
MAX_STREAM_HZ = 50.0

STREAM_IDS = {
    _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: "position",
    _M.MAVLINK_MSG_ID_SYS_STATUS: "status",
    _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "status",
    _M.MAVLINK_MSG_ID_MISSION_CURRENT: "mission_current",
}
_AUTO_MODES = (SimMode.MISSION, SimMode.RTL, SimMode.LAND, SimMode.TAKEOFF)
_GUIDED_MODES = (SimMode.HOLD, SimMode.GUIDED)


class Telemetry:
    """The streams and requested messages of one simulated vehicle."""

    def __init__(self, vehicle: SimVehicle, start: float) -> None:
        cfg = vehicle.config
        self.v = vehicle
        self.config = cfg
        self.flavor = vehicle.sim_flavor
        self.periods: dict[str, float | None] = {
            "heartbeat": 1.0 / cfg.heartbeat_hz,
            "position": 1.0 / cfg.position_hz if cfg.position_hz > 0 else None,
            "status": 1.0 / cfg.status_hz if cfg.status_hz > 0 else None,
            "mission_current": (1.0 / cfg.mission_current_hz
                                if cfg.mission_current_hz > 0 else None),
        }
        self.due: dict[str, float | None] = {
            k: (float(start) if p is not None else None) for k, p in self.periods.items()
        }
        self._later: list[tuple[float, int, Any]] = []  # delayed messages (PX4 repeats)
        self._later_n = 0

    # ------------------------------------------------------------ scheduling
    def next_due(self) -> list[float]:
        """The sim times at which something is due (streams, then the delayed queue)."""
        cands = [d for d in self.due.values() if d is not None]
        if self._later:
            cands.append(self._later[0][0])
        return cands

    def on_timer(self, t: float) -> None:
        """Send the delayed messages and the streams due at ``t``."""
        v = self.v
        while self._later and self._later[0][0] <= t:
            _, _, msg = self._later.pop(0)
            v.emit(msg)
        for name, due in self.due.items():
            if due is None or t < due:
                continue
            v.emit(self._stream_message(name))
            if name == "status":
                v.emit(self.extended_sys_state())
                v.emit(self.battery_status())
                v.emit(self.gps_raw_int())
            period = self.periods[name]
            assert period is not None
            nxt = due + period
            self.due[name] = nxt if nxt > t else t + period

    def emit_later(self, delay: float, msg: Any) -> None:
        """Send ``msg`` ``delay`` sim seconds from now."""
        self._later_n += 1
        self._later.append((self.v.motion.t + delay, self._later_n, msg))
        self._later.sort(key=lambda e: (e[0], e[1]))

    def clear(self) -> None:
        """Forget the delayed messages (the vehicle died)."""
        self._later.clear()

    def set_interval(self, message_id: int, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: the MAV_RESULT (0: default rate, < 0: off)."""
        stream = STREAM_IDS.get(message_id)
        if stream is None:
            return _M.MAV_RESULT_UNSUPPORTED
        if not math.isfinite(interval_us):  # a NaN due time would stall the stream
            return _M.MAV_RESULT_DENIED
        if interval_us == 0:
            rate = {"position": self.config.position_hz, "status": self.config.status_hz,
                    "mission_current": self.config.mission_current_hz}[stream]
            period = 1.0 / rate if rate > 0 else None
        elif interval_us < 0:
            period = None
        else:  # at most MAX_STREAM_HZ: 1 us would be a million messages per sim second
            period = max(interval_us / 1e6, 1.0 / MAX_STREAM_HZ)
        self.periods[stream] = period
        self.due[stream] = None if period is None else self.v.motion.t + period
        return _M.MAV_RESULT_ACCEPTED

    def builder(self, message_id: int) -> Callable[[], Any] | None:
        """What builds the message MAV_CMD_REQUEST_MESSAGE asks for (``None``: not offered)."""
        builders = {
            _M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.autopilot_version,
            _M.MAVLINK_MSG_ID_HOME_POSITION: self.home_position,
            _M.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
            _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position,
            _M.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            _M.MAVLINK_MSG_ID_BATTERY_STATUS: self.battery_status,
            _M.MAVLINK_MSG_ID_GPS_RAW_INT: self.gps_raw_int,
            _M.MAVLINK_MSG_ID_MISSION_CURRENT: self.mission_current,
        }
        return builders.get(message_id)

    def _stream_message(self, name: str) -> Any:
        if name == "heartbeat":
            return self.heartbeat()
        if name == "position":
            return self.global_position()
        if name == "status":
            return self.sys_status()
        return self.mission_current()

    # -------------------------------------------------------------- messages
    def heartbeat(self) -> Any:
        """The HEARTBEAT this vehicle sends now."""
        ap = self.v.autopilot
        mode = ap.mode
        base = _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | _M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if mode in _AUTO_MODES:
            base |= _M.MAV_MODE_FLAG_AUTO_ENABLED | _M.MAV_MODE_FLAG_GUIDED_ENABLED
        elif mode in _GUIDED_MODES:
            base |= _M.MAV_MODE_FLAG_GUIDED_ENABLED
        if ap.armed:
            base |= _M.MAV_MODE_FLAG_SAFETY_ARMED
        if self.v.motion.failsafe:
            status = _M.MAV_STATE_CRITICAL
        else:
            status = _M.MAV_STATE_ACTIVE if ap.armed else _M.MAV_STATE_STANDBY
        mav_type = _M.MAV_TYPE_QUADROTOR if self.v.is_copter else _M.MAV_TYPE_GROUND_ROVER
        return _M.MAVLink_heartbeat_message(
            mav_type, self.flavor.autopilot, base, self.flavor.modes.encode(mode), status, 3,
        )

    def global_position(self) -> Any:
        """GLOBAL_POSITION_INT now."""
        motion = self.v.motion
        t = motion.t
        lat, lon = motion.geo_now(t)
        e, n, u = motion.pos
        ve, vn, vu = motion.velocity()
        hdg = 65535
        if ve or vn:
            hdg = int(round(math.degrees(math.atan2(ve, vn)) % 360 * 100)) % 36000
        return _M.MAVLink_global_position_int_message(
            int(t * 1000) & 0xFFFFFFFF, int(round(lat * 1e7)), int(round(lon * 1e7)),
            int(round((self.config.home[2] + u) * 1000)), int(round(u * 1000)),
            int(round(vn * 100)), int(round(ve * 100)), int(round(-vu * 100)), hdg,
        )

    def _current_ca(self) -> int:
        motion = self.v.motion
        moving = motion.drain_rate() >= 100.0 / self.config.battery_endurance_s * 0.99
        return 1500 if moving else (100 if self.v.autopilot.armed else 20)  # cA

    def prearm_ok(self) -> bool:
        """The pre-arm check passes: a 3D fix, and a pack above the failsafe level."""
        motion = self.v.motion
        return not (not self.v.autopilot.gps_ok or motion.failsafe
                    or motion.battery_pct <= self.config.battery_failsafe_pct)

    def sys_status(self) -> Any:
        """SYS_STATUS with the battery (4S pack, 13.2-16.8 V) and the pre-arm check's
        health bit (MAV_SYS_STATUS_PREARM_CHECK, as both firmwares report it)."""
        motion = self.v.motion
        frac = max(0.0, min(1.0, motion.battery_pct / 100.0))
        present = _SENSORS | _M.MAV_SYS_STATUS_PREARM_CHECK
        health = _SENSORS if self.v.autopilot.gps_ok else _SENSORS & ~_M.MAV_SYS_STATUS_SENSOR_GPS
        health |= _M.MAV_SYS_STATUS_PREARM_CHECK if self.prearm_ok() else 0
        return _M.MAVLink_sys_status_message(
            present, present, health, 250, int(13200 + 3600 * frac), self._current_ca(),
            reported_pct(motion.battery_pct), 0, 0, 0, 0, 0, 0,
        )

    def battery_status(self) -> Any:
        """BATTERY_STATUS: remaining percent, the work left at the pack's rate
        (``time_remaining``: PX4 estimates it, ArduPilot sends 0, unknown) and the charge
        state (CRITICAL once the failsafe tripped, FAILED after a failed cell)."""
        motion = self.v.motion
        cfg = self.config
        pct = motion.battery_pct
        if motion.battery_fault_done and motion.failsafe:
            state = _M.MAV_BATTERY_CHARGE_STATE_FAILED
        elif motion.failsafe or pct <= cfg.battery_failsafe_pct:
            state = _M.MAV_BATTERY_CHARGE_STATE_CRITICAL
        elif pct <= 2 * cfg.battery_failsafe_pct:
            state = _M.MAV_BATTERY_CHARGE_STATE_LOW
        else:
            state = _M.MAV_BATTERY_CHARGE_STATE_OK
        left = (int(max(0.0, pct) / 100.0 * cfg.battery_endurance_s)
                if self.flavor.estimates_time_left else 0)
        cell = int((13200 + 3600 * max(0.0, min(1.0, pct / 100.0))) / 4)
        return _M.MAVLink_battery_status_message(
            0, _M.MAV_BATTERY_FUNCTION_ALL, _M.MAV_BATTERY_TYPE_LIPO, 32767,
            [cell] * 4 + [65535] * 6, self._current_ca(), -1, -1, reported_pct(pct),
            left, state)

    def gps_raw_int(self) -> Any:
        """GPS_RAW_INT: a 3D fix (fix_type 3, 12 satellites) where the vehicle is, or no
        fix (1) under the ``no_gps_fix`` fault or a GPS loss."""
        motion = self.v.motion
        lat, lon = motion.geo_now(motion.t)
        fix = 3 if self.v.autopilot.gps_ok else 1
        return _M.MAVLink_gps_raw_int_message(
            int(motion.t * 1e6), fix, int(round(lat * 1e7)), int(round(lon * 1e7)),
            int(round((self.config.home[2] + motion.pos[2]) * 1000)), 80, 120, 0, 0,
            12 if fix == 3 else 3)

    def extended_sys_state(self) -> Any:
        motion = self.v.motion
        seg = motion.seg
        if not self.v.is_copter:
            landed = _M.MAV_LANDED_STATE_ON_GROUND
        elif not motion.in_air:
            landed = _M.MAV_LANDED_STATE_ON_GROUND
        elif seg is not None and seg.p1[2] > seg.p0[2] and motion.pos[2] < 1.0:
            landed = _M.MAV_LANDED_STATE_TAKEOFF
        elif seg is not None and seg.p1[2] < seg.p0[2] and seg.p1[2] <= 0:
            landed = _M.MAV_LANDED_STATE_LANDING
        else:
            landed = _M.MAV_LANDED_STATE_IN_AIR
        return _M.MAVLink_extended_sys_state_message(0, landed)

    def mission_current(self) -> Any:
        """MISSION_CURRENT: the current item, or the end convention of the firmware."""
        v = self.v
        items = v.server.items()
        total = len(items)
        state = v.executor.mission_state
        if total == 0 or (self.flavor.firmware.seq0_is_home and total <= 1):
            state = _M.MISSION_STATE_NO_MISSION
        seq = v.server.current
        if state == _M.MISSION_STATE_COMPLETE:
            seq = self.flavor.complete_seq(total)
        mode = 1 if v.autopilot.mode is SimMode.MISSION else 2
        return _M.MAVLink_mission_current_message(seq, total, state, mode)

    def home_position(self) -> Any:
        lat, lon, alt = self.config.home
        return _M.MAVLink_home_position_message(
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
            0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(self.v.motion.t * 1e6),
        )

    def autopilot_version(self) -> Any:
        return _M.MAVLink_autopilot_version_message(
            self.flavor.capabilities, self.flavor.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8,
            [0] * 8, 0, 0, 0x5349_4D00 + self.v.system_id, [0] * 18,
        )
