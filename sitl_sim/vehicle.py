"""A simulated PX4 / ArduPilot vehicle as a pure, I/O-free state machine.

:class:`SimVehicle` follows the h11/aioquic pattern of fleet_link's machines:

* ``receive(msg, now)`` -- feed one decoded pymavlink message (never raises);
* ``handle_timer(now)`` -- call when ``now >= next_timer()``;
* ``next_timer()`` -- the sim time of the next thing that happens on its own
  (telemetry, an arrival, the end of a dwell, a protocol retry, a fault);
* ``drain()`` -- the outgoing pymavlink messages, in order;
* ``advance(now)`` -- move the vehicle (kinematics) up to ``now``.

``now`` is sim seconds and must not go backwards (earlier values are clamped).
Nothing here reads a clock, sleeps or touches a socket.

The mission protocol is fleet_link's :class:`VehicleMissionServer` (composed,
not re-implemented), fed link time ``now / link_time_scale`` so that its retry
timers keep pace with a real-time ground station at any speedup.

Motion is kinematic and exact: straight segments at constant speed in the
local east/north/up frame of the home (targets converted with pymap3d once per
segment; telemetry interpolates between the segment's geodetic end points).
Behaviours (takeoff, mission, RTL, land, hold) are generators that yield
motion primitives, so an interruption (mode change, failsafe) simply replaces
the running generator.

Firmware differences (see ``docs/sitl.md``): HEARTBEAT autopilot/type and
custom modes (:mod:`sitl_sim.modes`); how a mission starts (PX4: Mission mode
while armed, or MISSION_START; ArduCopter: AUTO then MISSION_START; ArduRover:
AUTO); MISSION_ITEM_REACHED repeated (PX4) or once (ArduPilot); at the end
MISSION_CURRENT.seq == count (PX4) or the last seq with mission_state
COMPLETE (ArduPilot); SET_MODE acknowledged as DO_SET_MODE (PX4) or with
command 11 (ArduPilot).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Generator
from dataclasses import dataclass
from typing import Any

import pymap3d
from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.firmware import VehicleKind
from fleet_link.mission import MissionItem, VehicleMissionServer
from fleet_link.readings import Reading, ReadingKind, encode_reading, mission_id_for_items
from sitl_sim.config import VehicleConfig, make_flavor
from sitl_sim.modes import SimMode, decode_mode, decode_set_mode_command, encode_mode, mode_name
from sitl_sim.truth import SimWorld

__all__ = ["SimVehicle", "VehicleEvent"]

log = logging.getLogger(__name__)
_M = mavlink2

_NAV_WAYPOINT = _M.MAV_CMD_NAV_WAYPOINT  # 16
_NAV_LOITER_UNLIM = _M.MAV_CMD_NAV_LOITER_UNLIM  # 17
_NAV_LOITER_TIME = _M.MAV_CMD_NAV_LOITER_TIME  # 19
_NAV_RTL = _M.MAV_CMD_NAV_RETURN_TO_LAUNCH  # 20
_NAV_LAND = _M.MAV_CMD_NAV_LAND  # 21
_NAV_TAKEOFF = _M.MAV_CMD_NAV_TAKEOFF  # 22
_NAV_DELAY = _M.MAV_CMD_NAV_DELAY  # 93
_CONDITION_DELAY = _M.MAV_CMD_CONDITION_DELAY  # 112
_DO_CHANGE_SPEED = _M.MAV_CMD_DO_CHANGE_SPEED  # 178
_DO_SET_SERVO = _M.MAV_CMD_DO_SET_SERVO  # 183
_POSITIONAL = frozenset({_NAV_WAYPOINT, _NAV_LOITER_UNLIM, _NAV_LOITER_TIME, _NAV_LAND,
                         _NAV_TAKEOFF})
_SENSING = frozenset({_NAV_WAYPOINT, _NAV_LOITER_TIME})
_FORCE_MAGIC = 21196.0
_SET_MODE_MSG_ID = 11
_CAPABILITIES = (
    _M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | _M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | _M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | _M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | _M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
_SENSORS = (
    _M.MAV_SYS_STATUS_SENSOR_3D_GYRO | _M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | _M.MAV_SYS_STATUS_SENSOR_3D_MAG | _M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | _M.MAV_SYS_STATUS_SENSOR_GPS
)
# message ids of the streams SET_MESSAGE_INTERVAL may change
_STREAM_IDS = {
    _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: "position",
    _M.MAVLINK_MSG_ID_SYS_STATUS: "status",
    _M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "status",
    _M.MAVLINK_MSG_ID_MISSION_CURRENT: "mission_current",
}


@dataclass(frozen=True)
class VehicleEvent:
    """Something that happened on the vehicle (for tests and logs)."""

    time: float
    what: str
    detail: Any = None


@dataclass(frozen=True)
class _Move:
    """Fly/drive in a straight line to ``target`` (east, north, up m) at the given rates."""

    target: tuple[float, float, float]
    geo: tuple[float, float] | None = None  # target lat/lon if known exactly


@dataclass(frozen=True)
class _Wait:
    """Stay put for ``duration`` sim seconds (``None``: until interrupted)."""

    duration: float | None


Action = _Move | _Wait
Behaviour = Generator[Action, None, None]


class _Segment:
    __slots__ = ("t0", "t1", "p0", "p1", "g0", "g1")

    def __init__(self, t0: float, t1: float, p0: tuple, p1: tuple, g0: tuple, g1: tuple) -> None:
        self.t0, self.t1, self.p0, self.p1, self.g0, self.g1 = t0, t1, p0, p1, g0, g1

    def frac(self, t: float) -> float:
        if self.t1 <= self.t0:
            return 1.0
        return min(1.0, max(0.0, (t - self.t0) / (self.t1 - self.t0)))


class SimVehicle:
    """One simulated vehicle (see the module docstring).

    Args:
        config: the vehicle's frozen configuration.
        world: the shared ground truth, or ``None`` for a vehicle without sensors.
        start: sim time at which the vehicle boots (telemetry starts then).
        on_event: optional callback ``f(VehicleEvent)``.
    """

    def __init__(
        self,
        config: VehicleConfig,
        world: SimWorld | None = None,
        *,
        start: float = 0.0,
        on_event: Callable[[VehicleEvent], None] | None = None,
    ) -> None:
        self.config = config
        self.world = world
        self.system_id = config.sysid
        self.component_id = config.compid
        self.kind = config.kind
        self.flavor_name = config.flavor
        self.flavor = make_flavor(config.flavor)
        self.is_copter = config.kind is VehicleKind.COPTER
        self.home = config.home
        self.server = VehicleMissionServer(config.sysid, config.compid, self.flavor,
                                           home=config.home)
        self.server.on_mission_changed = self._on_mission_changed
        self.on_event = on_event
        self.events: list[VehicleEvent] = []
        # state
        self._t = float(start)
        self.armed = False
        self.in_air = False
        self.mode = SimMode.MANUAL
        self.pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._geo: tuple[float, float] = (config.home[0], config.home[1])
        self._seg: _Segment | None = None
        self._wait_until: float | None = None  # end of the current _Wait (None: open-ended)
        self._action: Action | None = None
        self._proc: Behaviour | None = None
        self.speed = config.cruise_speed_mps
        self.battery_pct = float(config.battery_start_pct)
        self.odometer_m = 0.0
        self.tank = float(config.tank_capacity)
        self.failsafe = False
        self.dead = False
        self._battery_fault_done = False
        # mission execution
        self.mission_state = _M.MISSION_STATE_NOT_STARTED
        self._exec_seq: int | None = None
        self._auto_armed = False  # ArduCopter: MISSION_START received
        self._last_nav_seq: int | None = None
        self._mission_id: int | None = None  # computed lazily from the stored mission
        self._visits: dict[tuple[int, int, int, int], int] = {}
        self._item_enu: dict[int, tuple[float, float, float]] = {}
        self._refresh_mission_cache()
        # telemetry
        self._periods = {
            "heartbeat": 1.0 / config.heartbeat_hz,
            "position": 1.0 / config.position_hz if config.position_hz > 0 else None,
            "status": 1.0 / config.status_hz if config.status_hz > 0 else None,
            "mission_current": (1.0 / config.mission_current_hz
                                if config.mission_current_hz > 0 else None),
        }
        self._due: dict[str, float | None] = {
            k: (self._t if p is not None else None) for k, p in self._periods.items()
        }
        self._later: list[tuple[float, int, Any]] = []  # delayed messages (PX4 repeats)
        self._later_n = 0
        self._server_due: float | None = None  # link time of the server's timer
        self._outbox: list[Any] = []
        self.counters = {"received": 0, "ignored": 0, "commands": 0, "errors": 0,
                         "suppressed": 0}

    # ================================================================ public API
    @property
    def now(self) -> float:
        """The vehicle's current sim time (the last time it was driven to)."""
        return self._t

    @property
    def radio_up(self) -> bool:
        """False when dead or in a silent period."""
        if self.dead:
            return False
        f = self.config.faults
        if f.silent_from is not None and self._t >= f.silent_from:
            return f.silent_until is not None and self._t >= f.silent_until
        return True

    @property
    def position_geodetic(self) -> tuple[float, float, float]:
        """(lat, lon, alt AMSL) now."""
        lat, lon = self._geo_now(self._t)
        return lat, lon, self.home[2] + self.pos[2]

    @property
    def distance_from_home_m(self) -> float:
        return math.hypot(self.pos[0], self.pos[1])

    def receive(self, msg: Any, now: float) -> None:
        """Feed one decoded incoming message. Never raises."""
        try:
            self.advance(now)
            if not self.radio_up:
                self.counters["suppressed"] += 1
                return
            self.counters["received"] += 1
            mtype = msg.get_type()
            if mtype == "COMMAND_LONG":
                self._on_command(msg, msg.param5, msg.param6, msg.param7)
            elif mtype == "COMMAND_INT":
                self._on_command(msg, msg.x / 1e7, msg.y / 1e7, msg.z)
            elif mtype == "SET_MODE":
                self._on_set_mode_message(msg)
            elif mtype.startswith("MISSION_"):
                self.server.receive(msg, self._link_now())
                self._after_server()
            else:
                self.counters["ignored"] += 1
        except Exception:
            self.counters["errors"] += 1
            log.exception("vehicle %d: error handling %r", self.system_id, msg)

    def handle_timer(self, now: float) -> None:
        """Run everything due at ``now``: motion events, telemetry, protocol timers."""
        try:
            self.advance(now)
            if self.dead:
                return
            t = self._t
            if self._server_due is not None and t >= self._server_due * self.config.link_time_scale:
                self.server.handle_timer(max(self._server_due, self._link_now()))
                self._after_server()
            while self._later and self._later[0][0] <= t:
                _, _, msg = self._later.pop(0)
                self._emit(msg)
            self._telemetry(t)
        except Exception:
            self.counters["errors"] += 1
            log.exception("vehicle %d: error in timer", self.system_id)

    def next_timer(self) -> float | None:
        """When :meth:`handle_timer` must next run (``None``: never again, e.g. dead)."""
        if self.dead:
            return None
        cands = [d for d in self._due.values() if d is not None]
        if self._later:
            cands.append(self._later[0][0])
        if self._server_due is not None:
            cands.append(self._server_due * self.config.link_time_scale)
        evt = self._next_event()
        if evt is not None:
            cands.append(evt)
        return min(cands) if cands else None

    def drain(self) -> list[Any]:
        """Outgoing pymavlink messages, in order."""
        out, self._outbox = self._outbox, []
        return out

    def advance(self, now: float) -> None:
        """Move the vehicle and run its behaviour up to ``now`` (clamped to be monotonic)."""
        now = max(float(now), self._t)
        guard = 0
        while not self.dead:
            t_evt = self._next_event()
            if t_evt is None or t_evt > now:
                break
            guard += 1
            if guard > 10_000:
                log.error("vehicle %d: runaway behaviour at t=%.3f; holding", self.system_id, now)
                self._set_proc(self._b_hold())
                break
            self._integrate(t_evt)
            self._on_due_event(t_evt)
        if not self.dead:
            self._integrate(now)
        self._t = now

    def kill(self, now: float) -> None:
        """The vehicle dies now (same as ``faults.dies_at`` = now)."""
        self.advance(now)
        self._die(now)

    def fail_battery(self, now: float) -> None:
        """The battery fails now (same as ``faults.battery_fails_at`` = now): it drops to
        just below the failsafe level, and an armed vehicle's failsafe returns it home."""
        self.advance(now)
        self._drop_battery()
        if not self.failsafe and self.armed:
            self._battery_failsafe()

    # =============================================================== internals
    def _link_now(self) -> float:
        return self._t / self.config.link_time_scale

    def _record(self, what: str, detail: Any = None) -> None:
        ev = VehicleEvent(self._t, what, detail)
        self.events.append(ev)
        log.debug("vehicle %d t=%.2f %s %s", self.system_id, self._t, what, detail)
        if self.on_event is not None:
            try:
                self.on_event(ev)
            except Exception:
                log.exception("vehicle %d: event callback failed", self.system_id)

    def _emit(self, msg: Any) -> None:
        if self.radio_up:
            self._outbox.append(msg)

    def _emit_later(self, delay: float, msg: Any) -> None:
        self._later_n += 1
        self._later.append((self._t + delay, self._later_n, msg))
        self._later.sort(key=lambda e: (e[0], e[1]))

    def _statustext(self, severity: int, text: str) -> None:
        self._emit(_M.MAVLink_statustext_message(severity, text.encode("ascii")[:50], 0, 0))

    def _after_server(self) -> None:
        for msg in self.server.drain():
            self._emit(msg)
        self._server_due = self.server.next_timer()
        # MISSION_SET_CURRENT from a ground station while flying the mission: jump there
        cur = self.server.current
        if self._exec_seq is not None and cur != self._exec_seq and self.mode is SimMode.MISSION:
            if self.mission_state == _M.MISSION_STATE_ACTIVE:
                self._record("jump", cur)
                self._set_proc(self._b_mission(cur))

    # ------------------------------------------------------------- telemetry
    def _telemetry(self, t: float) -> None:
        for name, due in self._due.items():
            if due is None or t < due:
                continue
            self._emit(self._stream_message(name))
            if name == "status":
                self._emit(self._extended_sys_state())
            period = self._periods[name]
            assert period is not None
            nxt = due + period
            self._due[name] = nxt if nxt > t else t + period

    def _stream_message(self, name: str) -> Any:
        if name == "heartbeat":
            return self.heartbeat()
        if name == "position":
            return self.global_position()
        if name == "status":
            return self.sys_status()
        return self.mission_current()

    def heartbeat(self) -> Any:
        """The HEARTBEAT this vehicle sends now."""
        base = _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | _M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.mode in (SimMode.MISSION, SimMode.RTL, SimMode.LAND, SimMode.TAKEOFF):
            base |= _M.MAV_MODE_FLAG_AUTO_ENABLED | _M.MAV_MODE_FLAG_GUIDED_ENABLED
        elif self.mode in (SimMode.HOLD, SimMode.GUIDED):
            base |= _M.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= _M.MAV_MODE_FLAG_SAFETY_ARMED
        if self.failsafe:
            status = _M.MAV_STATE_CRITICAL
        else:
            status = _M.MAV_STATE_ACTIVE if self.armed else _M.MAV_STATE_STANDBY
        mav_type = _M.MAV_TYPE_QUADROTOR if self.is_copter else _M.MAV_TYPE_GROUND_ROVER
        return _M.MAVLink_heartbeat_message(
            mav_type, self.flavor.autopilot, base,
            encode_mode(self.flavor_name, self.kind, self.mode), status, 3,
        )

    def global_position(self) -> Any:
        """GLOBAL_POSITION_INT now."""
        lat, lon = self._geo_now(self._t)
        e, n, u = self.pos
        ve, vn, vu = self._velocity()
        hdg = 65535
        if ve or vn:
            hdg = int(round(math.degrees(math.atan2(ve, vn)) % 360 * 100)) % 36000
        return _M.MAVLink_global_position_int_message(
            int(self._t * 1000) & 0xFFFFFFFF, int(round(lat * 1e7)), int(round(lon * 1e7)),
            int(round((self.home[2] + u) * 1000)), int(round(u * 1000)),
            int(round(vn * 100)), int(round(ve * 100)), int(round(-vu * 100)), hdg,
        )

    def sys_status(self) -> Any:
        """SYS_STATUS with the battery (4S pack, 13.2-16.8 V)."""
        frac = max(0.0, min(1.0, self.battery_pct / 100.0))
        moving = self._drain_rate() >= 100.0 / self.config.battery_endurance_s * 0.99
        current = 1500 if moving else (100 if self.armed else 20)  # cA
        return _M.MAVLink_sys_status_message(
            _SENSORS, _SENSORS, _SENSORS, 250, int(13200 + 3600 * frac), current,
            int(math.floor(self.battery_pct)), 0, 0, 0, 0, 0, 0,
        )

    def _extended_sys_state(self) -> Any:
        if not self.is_copter:
            landed = _M.MAV_LANDED_STATE_ON_GROUND
        elif not self.in_air:
            landed = _M.MAV_LANDED_STATE_ON_GROUND
        elif self._seg is not None and self._seg.p1[2] > self._seg.p0[2] and self.pos[2] < 1.0:
            landed = _M.MAV_LANDED_STATE_TAKEOFF
        elif self._seg is not None and self._seg.p1[2] < self._seg.p0[2] and self._seg.p1[2] <= 0:
            landed = _M.MAV_LANDED_STATE_LANDING
        else:
            landed = _M.MAV_LANDED_STATE_IN_AIR
        return _M.MAVLink_extended_sys_state_message(0, landed)

    def mission_current(self) -> Any:
        """MISSION_CURRENT: the current item, or the end convention of the firmware."""
        items = self.server.items()
        total = len(items)
        state = self.mission_state
        if total == 0 or (self.flavor.seq0_is_home and total <= 1):
            state = _M.MISSION_STATE_NO_MISSION
        seq = self.server.current
        if state == _M.MISSION_STATE_COMPLETE:
            seq = total if self.flavor_name == "px4" else max(0, total - 1)
        mode = 1 if self.mode is SimMode.MISSION else 2
        return _M.MAVLink_mission_current_message(seq, total, state, mode)

    def home_position(self) -> Any:
        lat, lon, alt = self.home
        return _M.MAVLink_home_position_message(
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
            0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(self._t * 1e6),
        )

    def autopilot_version(self) -> Any:
        version = (1 << 24) | (15 << 16) if self.flavor_name == "px4" else (4 << 24) | (5 << 16)
        return _M.MAVLink_autopilot_version_message(
            _CAPABILITIES, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
            0x5349_4D00 + self.system_id, [0] * 18,
        )

    # ---------------------------------------------------------------- motion
    def _geo_now(self, t: float) -> tuple[float, float]:
        seg = self._seg
        if seg is None:
            return self._geo
        f = seg.frac(t)
        return (seg.g0[0] + (seg.g1[0] - seg.g0[0]) * f, seg.g0[1] + (seg.g1[1] - seg.g0[1]) * f)

    def _velocity(self) -> tuple[float, float, float]:
        seg = self._seg
        if seg is None or seg.t1 <= seg.t0 or not seg.t0 <= self._t < seg.t1:
            return (0.0, 0.0, 0.0)
        d = seg.t1 - seg.t0
        return tuple((b - a) / d for a, b in zip(seg.p0, seg.p1))  # type: ignore[return-value]

    def _enu_to_geo(self, p: tuple[float, float, float]) -> tuple[float, float]:
        lat, lon, _ = pymap3d.enu2geodetic(p[0], p[1], 0.0, self.home[0], self.home[1],
                                           self.home[2])
        return float(lat), float(lon)

    def _geo_to_enu(self, lat: float, lon: float) -> tuple[float, float]:
        e, n, _ = pymap3d.geodetic2enu(lat, lon, self.home[2], self.home[0], self.home[1],
                                       self.home[2])
        return float(e), float(n)

    def _drain_rate(self) -> float:
        """Battery percent per sim second in the current state."""
        if not self.armed:
            return 0.0
        full = 100.0 / self.config.battery_endurance_s
        if self.in_air or self._seg is not None:
            return full
        return full * self.config.battery_idle_fraction

    def _integrate(self, t: float) -> None:
        """Advance position, odometer and battery from self._t to t (t >= self._t)."""
        dt = t - self._t
        if dt < 0:
            return
        self.battery_pct = max(0.0, self.battery_pct - self._drain_rate() * dt)
        seg = self._seg
        if seg is not None:
            f = seg.frac(t)
            new = tuple(a + (b - a) * f for a, b in zip(seg.p0, seg.p1))
            self.odometer_m += math.hypot(new[0] - self.pos[0], new[1] - self.pos[1])
            self.pos = new  # type: ignore[assignment]
        self._t = t

    def _next_event(self) -> float | None:
        """The earliest own event: end of a segment/wait, a fault, the failsafe level."""
        cands: list[float] = []
        if self._seg is not None:
            cands.append(self._seg.t1)
        elif self._wait_until is not None:
            cands.append(self._wait_until)
        f = self.config.faults
        if f.dies_at is not None:
            cands.append(f.dies_at)
        if f.battery_fails_at is not None and not self._battery_fault_done:
            cands.append(f.battery_fails_at)
        rate = self._drain_rate()
        if rate > 0 and not self.failsafe:
            margin = self.battery_pct - self.config.battery_failsafe_pct
            cands.append(self._t + max(0.0, margin) / rate)
        return min(cands) if cands else None

    def _on_due_event(self, t: float) -> None:
        f = self.config.faults
        if f.dies_at is not None and t >= f.dies_at:
            self._die(t)
            return
        if f.battery_fails_at is not None and not self._battery_fault_done and t >= f.battery_fails_at:
            self._battery_fault_done = True
            self._drop_battery()
        if (not self.failsafe and self.armed
                and self.battery_pct <= self.config.battery_failsafe_pct + 1e-9):
            self._battery_failsafe()
            return
        if self._seg is not None and t >= self._seg.t1:
            self.pos = self._seg.p1
            self._geo = self._seg.g1
            self._seg = None
            self._resume()
        elif self._seg is None and self._wait_until is not None and t >= self._wait_until:
            self._wait_until = None
            self._resume()

    def _die(self, t: float) -> None:
        if self.dead:
            return
        self._geo = self._geo_now(t)
        self._seg = None
        self._wait_until = None
        self._proc = None
        self._record("died")
        self.dead = True
        self._outbox.clear()
        self._later.clear()

    def _set_proc(self, proc: Behaviour | None) -> None:
        """Replace the running behaviour (stopping where we are) and start ``proc``."""
        if self._seg is not None:
            self._geo = self._geo_now(self._t)
            self._seg = None
        self._wait_until = None
        old = self._proc
        self._proc = None
        if old is not None:
            old.close()
        self._proc = proc
        if proc is not None:
            self._resume()

    def _resume(self) -> None:
        """Run the behaviour until it yields an action that takes time (or ends)."""
        for _ in range(1000):
            proc = self._proc
            if proc is None:
                return
            try:
                action = next(proc)
            except StopIteration:
                if self._proc is proc:
                    self._proc = None
                return
            if self._proc is not proc:  # the behaviour replaced itself
                continue
            if isinstance(action, _Wait):
                if action.duration is None:
                    self._wait_until = None
                    self._action = action
                    return  # open-ended: until interrupted
                if action.duration > 0:
                    self._wait_until = self._t + action.duration
                    self._action = action
                    return
                continue
            if self._start_move(action):
                return
        log.error("vehicle %d: behaviour yields no progress; stopping it", self.system_id)
        self._proc = None

    def _start_move(self, move: _Move) -> bool:
        """Start a segment; False when already there (zero duration)."""
        p0 = self.pos
        p1 = move.target
        if not self.is_copter:
            p1 = (p1[0], p1[1], 0.0)
        h = math.hypot(p1[0] - p0[0], p1[1] - p0[1])
        dz = p1[2] - p0[2]
        rate = self.config.climb_rate_mps if dz > 0 else self.config.descent_rate_mps
        duration = max(h / self.speed, abs(dz) / rate)
        g0 = self._geo
        g1 = move.geo if move.geo is not None else (g0 if h == 0 else self._enu_to_geo(p1))
        if duration <= 0:
            self.pos = p1
            self._geo = g1
            return False
        self._seg = _Segment(self._t, self._t + duration, p0, p1, g0, g1)
        self._action = move
        return True

    # ------------------------------------------------------------- behaviours
    def _b_hold(self) -> Behaviour:
        yield _Wait(None)

    def _b_takeoff(self, alt: float) -> Behaviour:
        self.in_air = True
        self._record("takeoff", alt)
        e, n, _ = self.pos
        yield _Move((e, n, alt), self._geo)
        self._set_mode_quiet(SimMode.GUIDED if self.flavor_name != "px4" else SimMode.HOLD)
        yield _Wait(None)

    def _fly_home(self) -> Behaviour:
        """Go home at the current altitude, then land (copter) and disarm."""
        lat, lon, _ = self.home
        yield _Move((0.0, 0.0, self.pos[2]), (lat, lon))
        if self.is_copter and self.in_air:
            yield _Move((0.0, 0.0, 0.0), (lat, lon))
        self._landed_disarm()

    def _b_rtl(self) -> Behaviour:
        self._record("rtl")
        yield from self._fly_home()
        yield _Wait(None)

    def _b_land(self) -> Behaviour:
        self._record("land")
        e, n, _ = self.pos
        yield _Move((e, n, 0.0), self._geo)
        self._landed_disarm()
        yield _Wait(None)

    def _landed_disarm(self) -> None:
        if self.in_air:
            self._record("landed")
        self.in_air = False
        if self.armed:
            self.armed = False
            self._auto_armed = False
            self._record("disarmed", "landed")
            self._swap_battery_at_home()

    def _swap_battery_at_home(self) -> None:
        """A full pack for a vehicle disarmed on the ground at home (if configured)."""
        if (not self.config.battery_swap_at_home or self._battery_fault_done or self.in_air
                or math.hypot(self.pos[0], self.pos[1]) > 5.0):
            return
        self.battery_pct = float(self.config.battery_start_pct)
        self.failsafe = False
        self._record("battery_swapped")

    # ---------------------------------------------------------------- mission
    def _first_seq(self) -> int:
        return 1 if self.flavor.seq0_is_home else 0

    def _executable(self) -> bool:
        return len(self.server.items()) > self._first_seq()

    def _on_mission_changed(self, mission_type: int) -> None:
        if mission_type != 0:
            return
        self._refresh_mission_cache()
        if self.mission_state in (_M.MISSION_STATE_ACTIVE, _M.MISSION_STATE_PAUSED):
            self._record("mission_replaced_in_flight")
            if self.mode is SimMode.MISSION and self._proc is not None:
                self._set_mode_quiet(SimMode.HOLD)
                self._set_proc(self._b_hold())
        self.mission_state = _M.MISSION_STATE_NOT_STARTED
        self._exec_seq = None
        self._auto_armed = False

    def _refresh_mission_cache(self) -> None:
        self._mission_id = None
        self._item_enu = {}

    @property
    def mission_id(self) -> int:
        """``mission_id_for_items`` of the stored mission as a download shows it (0: none)."""
        if self._mission_id is None:
            items = self.server.items()
            self._mission_id = mission_id_for_items(items) if items else 0
        return self._mission_id

    def _target(self, item: MissionItem) -> tuple[tuple[float, float, float], tuple[float, float]]:
        """The ENU target and lat/lon of a positional item (0/0 means 'here')."""
        if item.x == 0 and item.y == 0:
            e, n = self.pos[0], self.pos[1]
            geo = self._geo_now(self._t)
        else:
            cached = self._item_enu.get(item.seq)
            if cached is None:
                e, n = self._geo_to_enu(item.lat, item.lon)
                self._item_enu[item.seq] = (e, n, 0.0)
            else:
                e, n = cached[0], cached[1]
            geo = (item.lat, item.lon)
        if not self.is_copter:
            return (e, n, 0.0), geo
        if item.frame in (_M.MAV_FRAME_GLOBAL, _M.MAV_FRAME_GLOBAL_INT):
            up = item.z - self.home[2]
        else:
            up = item.z
        return (e, n, max(0.0, float(up))), geo

    def _remaining_path_m(self, start_seq: int) -> float:
        """Horizontal path from here through the positional items from ``start_seq``, then home."""
        here = (self.pos[0], self.pos[1])
        total = 0.0
        for item in self.server.items()[start_seq:]:
            if item.command == _NAV_RTL:
                break
            if item.command in _POSITIONAL and item.command != _NAV_TAKEOFF and item.is_global:
                if item.x == 0 and item.y == 0:
                    continue
                (e, n, _), _ = self._target(item)
                total += math.hypot(e - here[0], n - here[1])
                here = (e, n)
        return total + math.hypot(here[0], here[1])

    def _range_ok(self, start_seq: int) -> bool:
        rng = self.config.max_distance_m
        if rng is None or not self.is_copter:
            return True
        need = self.odometer_m + self._remaining_path_m(start_seq)
        return need <= rng + self.config.range_tolerance_m

    def _can_fly_leg(self, target: tuple[float, float, float]) -> bool:
        rng = self.config.max_distance_m
        if rng is None or not self.is_copter:
            return True
        leg = math.hypot(target[0] - self.pos[0], target[1] - self.pos[1])
        back = math.hypot(target[0], target[1])
        return self.odometer_m + leg + back <= rng + self.config.range_tolerance_m

    def _set_current(self, seq: int) -> None:
        self._exec_seq = seq
        if seq < len(self.server.items()):
            self.server.set_current(seq)
        self._emit(self.mission_current())

    def _reached(self, seq: int) -> None:
        self._record("reached", seq)
        msg = _M.MAVLink_mission_item_reached_message(seq)
        self._emit(msg)
        for k in range(1, self.config.repeats_of_reached):
            self._emit_later(k * self.config.reached_repeat_interval_s,
                             _M.MAVLink_mission_item_reached_message(seq))

    def _visit(self, kind: ReadingKind, seq: int, round_: int) -> int:
        key = (int(kind), self.mission_id, seq, round_)
        v = self._visits.get(key, 0)
        self._visits[key] = v + 1
        return v

    def _send_reading(self, kind: ReadingKind, seq: int, site: int, round_: int,
                      value: float) -> None:
        if self.mission_id == 0:
            return
        reading = Reading(kind=kind, mission_id=self.mission_id, seq=seq, site_id=site,
                          round=round_, value=float(value), visit=self._visit(kind, seq, round_),
                          time_usec=int(self._t * 1e6))
        msg = encode_reading(reading)
        self._emit(msg)
        for k in range(1, self.config.reading_repeats):
            self._emit_later(0.05 * k, encode_reading(reading))

    def _sense_at(self, item: MissionItem) -> None:
        if self.world is None or not self.is_copter:
            return
        site = self.world.site_at(item.lat, item.lon)
        if site is None:
            return
        rec = self.world.sense(site, sysid=self.system_id, now=self._t)
        self._record("sensed", (site, rec.round, rec.visit, rec.value))
        self._send_reading(ReadingKind.HAZARD, item.seq, site, rec.round, rec.value)

    def _clean_at(self, nav_seq: int | None) -> None:
        if self.world is None or self.is_copter or nav_seq is None:
            return
        items = self.server.items()
        if nav_seq >= len(items):
            return
        nav = items[nav_seq]
        site = self.world.site_at(nav.lat, nav.lon)
        if site is None:
            self._record("servo_not_at_site", nav_seq)
            return
        round_ = self.world.round
        outcome = self.world.clean(site, self.tank, sysid=self.system_id, now=self._t)
        self.tank = max(0.0, self.tank - outcome.removed)
        self._record("cleaned", (site, outcome.removed, outcome.hazard_remains))
        self._send_reading(ReadingKind.CLEANING, nav_seq, site, round_,
                           1.0 if outcome.hazard_remains else 0.0)

    def _b_mission(self, start: int) -> Behaviour:
        """Fly the stored mission from ``start``."""
        self.mission_state = _M.MISSION_STATE_ACTIVE
        seq = max(start, self._first_seq())
        while True:
            items = self.server.items()
            if seq >= len(items):
                break
            item = items[seq]
            self._set_current(seq)
            cmd = item.command
            if cmd == _NAV_TAKEOFF:
                if self.is_copter:
                    target, geo = self._target(item)
                    self.in_air = True
                    e, n, _ = self.pos
                    yield _Move((e, n, target[2]), self._geo_now(self._t))
                self._last_nav_seq = seq
                self._reached(seq)
            elif cmd in (_NAV_WAYPOINT, _NAV_LOITER_TIME, _NAV_LOITER_UNLIM, _NAV_LAND):
                target, geo = self._target(item)
                if not self._can_fly_leg(target):
                    self._statustext(_M.MAV_SEVERITY_WARNING, "Range: mission aborted, RTL")
                    self._record("range_abort", seq)
                    self._set_mode_quiet(SimMode.RTL)
                    self.mission_state = _M.MISSION_STATE_PAUSED
                    yield from self._fly_home()
                    yield _Wait(None)
                    return
                if self.is_copter and not self.in_air:
                    self.in_air = True
                    yield _Move((self.pos[0], self.pos[1], max(target[2], 1.0)), self._geo)
                if cmd == _NAV_LAND:
                    yield _Move((target[0], target[1], self.pos[2]), geo)
                    yield _Move((target[0], target[1], 0.0), geo)
                    self._landed_disarm()
                else:
                    yield _Move(target, geo)
                    if cmd == _NAV_LOITER_UNLIM:
                        self._last_nav_seq = seq
                        yield _Wait(None)
                        return
                    yield _Wait(max(0.0, float(item.param1)))
                    self._sense_at(item)
                self._last_nav_seq = seq
                self._reached(seq)
            elif cmd == _NAV_RTL:
                yield from self._fly_home()
                self._last_nav_seq = seq
                self._reached(seq)
            elif cmd in (_NAV_DELAY, _CONDITION_DELAY):
                yield _Wait(max(0.0, float(item.param1)))
                self._reached(seq)
            elif cmd == _DO_CHANGE_SPEED:
                if item.param2 > 0:
                    self.speed = float(item.param2)
            elif cmd == _DO_SET_SERVO:
                self._clean_at(self._last_nav_seq)
            else:
                self._record("item_skipped", (seq, cmd))
            seq += 1
        self._mission_complete()
        yield _Wait(None)

    def _mission_complete(self) -> None:
        self.mission_state = _M.MISSION_STATE_COMPLETE
        self._exec_seq = None
        self._record("mission_complete")
        self._emit(self.mission_current())
        if self.flavor_name == "px4" or not self.is_copter:
            self._set_mode_quiet(SimMode.HOLD)
        self._auto_armed = False

    def _start_mission(self, first: int | None = None) -> int:
        """Start (fresh) or resume the mission; the MAV_RESULT of the attempt."""
        if not self._executable():
            return _M.MAV_RESULT_DENIED
        if first is not None and first > 0:
            start, fresh = first, True
        elif self.mission_state == _M.MISSION_STATE_PAUSED and self._exec_seq is not None:
            start, fresh = self._exec_seq, False
        elif self.mission_state == _M.MISSION_STATE_COMPLETE:
            start, fresh = self._first_seq(), True
        else:
            start, fresh = max(self.server.current, self._first_seq()), True
        if start >= len(self.server.items()):
            start = self._first_seq()
        if fresh:
            self.odometer_m = 0.0 if not self.in_air else self.odometer_m
        if self.config.range_policy == "refuse" and not self._range_ok(start):
            self._statustext(_M.MAV_SEVERITY_CRITICAL, "Mission exceeds range, rejected")
            self._record("range_refused", start)
            return _M.MAV_RESULT_DENIED
        if fresh:
            self.tank = float(self.config.tank_capacity)
            self.speed = self.config.cruise_speed_mps
        self._record("mission_start" if fresh else "mission_resume", start)
        self._set_proc(self._b_mission(start))
        return _M.MAV_RESULT_ACCEPTED

    def _mission_may_run(self) -> bool:
        """Armed in mission mode, and (ArduCopter on the ground) MISSION_START received."""
        if not self.armed or self.mode is not SimMode.MISSION:
            return False
        if self.flavor_name == "ardupilot" and self.is_copter and not self.in_air:
            return self._auto_armed
        return True

    def _maybe_run_mission(self) -> int:
        if self._mission_may_run() and self.mission_state != _M.MISSION_STATE_ACTIVE:
            return self._start_mission()
        return _M.MAV_RESULT_ACCEPTED

    # ----------------------------------------------------------------- modes
    def _set_mode_quiet(self, mode: SimMode) -> None:
        if mode is not self.mode:
            self._record("mode", mode_name(self.flavor_name, self.kind, mode))
        self.mode = mode

    def _change_mode(self, mode: SimMode) -> int:
        """A ground station asks for ``mode``: the MAV_RESULT."""
        if mode is SimMode.MISSION:
            if not self._executable():
                return _M.MAV_RESULT_DENIED if self.flavor_name == "px4" else _M.MAV_RESULT_FAILED
            if self.mode is SimMode.MISSION and self.mission_state == _M.MISSION_STATE_ACTIVE:
                return _M.MAV_RESULT_ACCEPTED
            previous = self.mode
            self.mode = mode
            if self._mission_may_run():
                result = self._start_mission()
                if result != _M.MAV_RESULT_ACCEPTED:
                    self.mode = previous
                    return result
            self._record("mode", mode_name(self.flavor_name, self.kind, mode))
            return _M.MAV_RESULT_ACCEPTED
        if mode in (SimMode.TAKEOFF,) and not self.is_copter:
            return _M.MAV_RESULT_DENIED
        self._leave_mission()
        self._set_mode_quiet(mode)
        if mode is SimMode.RTL:
            if self.armed and (self.in_air or not self.is_copter):
                self._set_proc(self._b_rtl())
        elif mode is SimMode.LAND:
            if self.is_copter and self.in_air:
                self._set_proc(self._b_land())
            else:
                self._set_proc(self._b_hold())
        elif mode is SimMode.TAKEOFF:
            if self.armed and not self.in_air:
                self._set_proc(self._b_takeoff(self.config.takeoff_alt_m))
        else:  # HOLD, MANUAL, GUIDED: stop where we are
            self._set_proc(self._b_hold())
        return _M.MAV_RESULT_ACCEPTED

    def _leave_mission(self) -> None:
        if self.mission_state == _M.MISSION_STATE_ACTIVE:
            self.mission_state = _M.MISSION_STATE_PAUSED
            self._record("mission_paused", self._exec_seq)

    def _drop_battery(self) -> None:
        self.battery_pct = min(self.battery_pct, max(0.0, self.config.battery_failsafe_pct - 0.5))
        self._record("battery_fault", self.battery_pct)

    def _battery_failsafe(self) -> None:
        self.failsafe = True
        self._record("battery_failsafe", round(self.battery_pct, 2))
        self._statustext(_M.MAV_SEVERITY_CRITICAL, "Failsafe: battery low, returning to launch")
        if self.in_air or (not self.is_copter and self.armed):
            self._leave_mission()
            self._set_mode_quiet(SimMode.RTL)
            self._set_proc(self._b_rtl())

    # -------------------------------------------------------------- commands
    def _addressed(self, msg: Any) -> bool:
        return (int(msg.target_system) in (0, self.system_id)
                and int(msg.target_component) in (0, self.component_id))

    def _ack(self, msg: Any, command: int, result: int, param2: int = 0) -> None:
        self._emit(_M.MAVLink_command_ack_message(
            command, result, 0, param2, msg.get_srcSystem(), msg.get_srcComponent()))

    def _on_set_mode_message(self, msg: Any) -> None:
        if int(msg.target_system) != self.system_id:
            return
        self.counters["commands"] += 1
        mode = None
        if int(msg.base_mode) & _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            mode = decode_mode(self.flavor_name, self.kind, int(msg.custom_mode))
        result = self._change_mode(mode) if mode is not None else self._bad_mode_result()
        ack_cmd = _M.MAV_CMD_DO_SET_MODE if self.flavor_name == "px4" else _SET_MODE_MSG_ID
        self._ack(msg, ack_cmd, result)

    def _bad_mode_result(self) -> int:
        return _M.MAV_RESULT_DENIED if self.flavor_name == "px4" else _M.MAV_RESULT_FAILED

    def _on_command(self, msg: Any, lat: float, lon: float, alt: float) -> None:
        if not self._addressed(msg):
            return
        self.counters["commands"] += 1
        cmd = int(msg.command)
        handler = self._COMMANDS.get(cmd)
        if handler is None:
            result = _M.MAV_RESULT_UNSUPPORTED
        else:
            result = handler(self, msg, lat, lon, alt)
        if result is not None:
            self._ack(msg, cmd, result)
        self._record("command", (cmd, result))

    def _cmd_arm(self, msg: Any, *_: float) -> int:
        force = abs(float(msg.param2) - _FORCE_MAGIC) < 0.5
        if float(msg.param1) >= 0.5:
            if self.armed:
                return _M.MAV_RESULT_ACCEPTED
            if self.failsafe or self.battery_pct <= self.config.battery_failsafe_pct:
                if not force:
                    self._statustext(_M.MAV_SEVERITY_CRITICAL, "Arming denied: battery low")
                    return _M.MAV_RESULT_DENIED if self.flavor_name == "px4" else _M.MAV_RESULT_FAILED
            self.armed = True
            self.odometer_m = 0.0
            self._record("armed")
            if self._maybe_run_mission() != _M.MAV_RESULT_ACCEPTED:
                self._set_mode_quiet(SimMode.HOLD)  # armed, but the mission was refused
            return _M.MAV_RESULT_ACCEPTED
        # disarm
        if not self.armed:
            return _M.MAV_RESULT_ACCEPTED
        if self.is_copter and self.in_air and not force:
            return _M.MAV_RESULT_DENIED if self.flavor_name == "px4" else _M.MAV_RESULT_FAILED
        self._leave_mission()
        self._set_proc(None)
        if self.in_air:  # forced in the air: it drops
            self.pos = (self.pos[0], self.pos[1], 0.0)
            self.in_air = False
        self.armed = False
        self._auto_armed = False
        self._record("disarmed", "command")
        self._swap_battery_at_home()
        return _M.MAV_RESULT_ACCEPTED

    def _cmd_set_mode(self, msg: Any, *_: float) -> int:
        mode = decode_set_mode_command(self.flavor_name, self.kind, float(msg.param1),
                                       float(msg.param2), float(msg.param3))
        if mode is None:
            return self._bad_mode_result()
        return self._change_mode(mode)

    def _cmd_mission_start(self, msg: Any, *_: float) -> int:
        if not self._executable():
            return _M.MAV_RESULT_DENIED if self.flavor_name == "px4" else _M.MAV_RESULT_FAILED
        first = int(msg.param1) if math.isfinite(msg.param1) and msg.param1 > 0 else None
        previous = self.mode
        self.mode = SimMode.MISSION
        self._auto_armed = True
        if self.armed:
            if first is None and self.mission_state == _M.MISSION_STATE_ACTIVE:
                result = _M.MAV_RESULT_ACCEPTED
            else:
                result = self._start_mission(first)
            if result != _M.MAV_RESULT_ACCEPTED:
                self.mode = previous
                self._auto_armed = False
                return result
        if previous is not SimMode.MISSION:
            self._record("mode", mode_name(self.flavor_name, self.kind, SimMode.MISSION))
        return _M.MAV_RESULT_ACCEPTED

    def _cmd_rtl(self, msg: Any, *_: float) -> int:
        if not self.armed or (self.is_copter and not self.in_air):
            return _M.MAV_RESULT_DENIED if self.flavor_name == "px4" else _M.MAV_RESULT_FAILED
        return self._change_mode(SimMode.RTL)

    def _cmd_land(self, msg: Any, *_: float) -> int:
        if not self.is_copter:
            return _M.MAV_RESULT_UNSUPPORTED
        if not self.in_air:
            return _M.MAV_RESULT_DENIED if self.flavor_name == "px4" else _M.MAV_RESULT_FAILED
        return self._change_mode(SimMode.LAND)

    def _cmd_takeoff(self, msg: Any, lat: float, lon: float, alt: float) -> int:
        if not self.is_copter:
            return _M.MAV_RESULT_UNSUPPORTED
        if not self.armed or self.in_air:
            return _M.MAV_RESULT_DENIED if self.flavor_name == "px4" else _M.MAV_RESULT_FAILED
        if not math.isfinite(alt):
            target = self.config.takeoff_alt_m
        elif self.flavor_name == "px4":
            target = alt - self.home[2]  # PX4: param7 is AMSL
        else:
            target = alt  # ArduPilot: relative to home
        if not target > 0:
            target = self.config.takeoff_alt_m
        self._leave_mission()
        self._set_mode_quiet(SimMode.TAKEOFF if self.flavor_name == "px4" else SimMode.GUIDED)
        self._set_proc(self._b_takeoff(float(target)))
        return _M.MAV_RESULT_ACCEPTED

    def _cmd_message_interval(self, msg: Any, *_: float) -> int:
        stream = _STREAM_IDS.get(int(msg.param1))
        if stream is None:
            return _M.MAV_RESULT_UNSUPPORTED
        interval = float(msg.param2)
        if interval == 0:
            rate = {"position": self.config.position_hz, "status": self.config.status_hz,
                    "mission_current": self.config.mission_current_hz}[stream]
            period = 1.0 / rate if rate > 0 else None
        elif interval < 0:
            period = None
        else:
            period = interval / 1e6
        self._periods[stream] = period
        self._due[stream] = None if period is None else self._t + period
        return _M.MAV_RESULT_ACCEPTED

    def _cmd_request_message(self, msg: Any, *_: float) -> int | None:
        wanted = int(msg.param1)
        builders = {
            _M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.autopilot_version,
            _M.MAVLINK_MSG_ID_HOME_POSITION: self.home_position,
            _M.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
            _M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position,
            _M.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            _M.MAVLINK_MSG_ID_MISSION_CURRENT: self.mission_current,
        }
        build = builders.get(wanted)
        if build is None:
            return _M.MAV_RESULT_UNSUPPORTED
        self._ack(msg, int(msg.command), _M.MAV_RESULT_ACCEPTED)
        self._emit(build())
        return None

    def _cmd_capabilities(self, msg: Any, *_: float) -> int | None:
        self._ack(msg, int(msg.command), _M.MAV_RESULT_ACCEPTED)
        self._emit(self.autopilot_version())
        return None

    _COMMANDS: dict[int, Callable[..., int | None]] = {
        _M.MAV_CMD_COMPONENT_ARM_DISARM: _cmd_arm,
        _M.MAV_CMD_DO_SET_MODE: _cmd_set_mode,
        _M.MAV_CMD_MISSION_START: _cmd_mission_start,
        _M.MAV_CMD_NAV_RETURN_TO_LAUNCH: _cmd_rtl,
        _M.MAV_CMD_NAV_LAND: _cmd_land,
        _M.MAV_CMD_NAV_TAKEOFF: _cmd_takeoff,
        _M.MAV_CMD_SET_MESSAGE_INTERVAL: _cmd_message_interval,
        _M.MAV_CMD_REQUEST_MESSAGE: _cmd_request_message,
        _M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _cmd_capabilities,
    }
