"""The simulated autopilot: commands, SET_MODE, arming, modes and what each mode flies.

:class:`Autopilot` answers COMMAND_LONG / COMMAND_INT (one handler per
MAV_CMD in :attr:`Autopilot.COMMANDS`) and SET_MODE messages, holds the armed
flag and the :class:`~sitl_sim.modes.SimMode`, and starts the behaviour of a
mode (hold, takeoff, RTL, land) on the vehicle's
:class:`~sitl_sim.kinematics.Kinematics`; the mission itself is the
:class:`~sitl_sim.executor.MissionExecutor`'s. With a geofence held it takes the
firmware's fence action on a breach (:meth:`Autopilot.fence_breach`), and RTL goes to
the nearest rally point or home. Where the firmwares differ
(refusal results, the SET_MODE ack, takeoff altitude and modes) it asks the
vehicle's :class:`~sitl_sim.flavors.SimFlavor`.

GPS loss (:meth:`Autopilot.lose_gps`, an injected fault): no position fix until
:meth:`Autopilot.regain_gps`. A copter in the air lands where it is (LAND, as PX4's
failsafe and ArduCopter's EKF failsafe do), an armed rover holds; arming, takeoff, a
mission start and the modes that need a position (mission, RTL, guided, takeoff, and a
copter's hold/loiter) are refused; SYS_STATUS reports the GPS unhealthy. The vehicle's
own position stays exact (a simulator's dead reckoning that never drifts).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink2

from sitl_sim.kinematics import Behaviour, Move, Wait
from sitl_sim.modes import SimMode

if TYPE_CHECKING:
    from sitl_sim.vehicle import SimVehicle

__all__ = ["Autopilot"]

_M = mavlink2
_FORCE_MAGIC = 21196.0  # param2 of a forced (dis)arm
_NEED_POSITION = frozenset({SimMode.MISSION, SimMode.RTL, SimMode.GUIDED, SimMode.TAKEOFF})


class Autopilot:
    """Command handling, arming and modes of one simulated vehicle."""

    def __init__(self, vehicle: SimVehicle) -> None:
        self.v = vehicle
        self.config = vehicle.config
        self.flavor = vehicle.sim_flavor
        self.is_copter = vehicle.is_copter
        self.armed = False
        self.mode = SimMode.MANUAL
        self.auto_armed = False  # MISSION_START received (ArduCopter needs it on the ground)
        self.fence_breached = False  # outside the fence since the last breach (not re-armed)
        self.breaches = 0
        # False from an injected GPS loss until the fix is regained, or never a fix at all
        self.gps_ok = not vehicle.config.faults.no_gps_fix

    # ----------------------------------------------------------------- modes
    def set_mode_quiet(self, mode: SimMode) -> None:
        """Switch to ``mode`` (recording the change) without starting anything."""
        if mode is not self.mode:
            self.v.record("mode", self.flavor.modes.name(mode))
        self.mode = mode

    def change_mode(self, mode: SimMode) -> int:
        """A ground station asks for ``mode``: the MAV_RESULT."""
        v = self.v
        ex = v.executor
        motion = v.motion
        if not self.gps_ok and self._needs_position(mode):
            v.statustext(_M.MAV_SEVERITY_WARNING, "Mode change refused: no GPS fix")
            return self.flavor.refusal
        if mode is SimMode.MISSION:
            if not ex.executable():
                return self.flavor.refusal
            if self.mode is SimMode.MISSION and ex.mission_state == _M.MISSION_STATE_ACTIVE:
                return _M.MAV_RESULT_ACCEPTED
            previous = self.mode
            self.mode = mode
            if ex.mission_may_run():
                result = ex.start_mission()
                if result != _M.MAV_RESULT_ACCEPTED:
                    self.mode = previous
                    return result
            v.record("mode", self.flavor.modes.name(mode))
            return _M.MAV_RESULT_ACCEPTED
        if mode in (SimMode.TAKEOFF,) and not self.is_copter:
            return _M.MAV_RESULT_DENIED
        ex.leave_mission()
        self.set_mode_quiet(mode)
        if mode is SimMode.RTL:
            if self.armed and (motion.in_air or not self.is_copter):
                motion.set_proc(self.b_rtl())
        elif mode is SimMode.LAND:
            if self.is_copter and motion.in_air:
                motion.set_proc(self.b_land())
            else:
                motion.set_proc(self.b_hold())
        elif mode is SimMode.TAKEOFF:
            if self.armed and not motion.in_air:
                motion.set_proc(self.b_takeoff(self.config.takeoff_alt_m))
        else:  # HOLD, MANUAL, GUIDED: stop where we are
            motion.set_proc(self.b_hold())
        return _M.MAV_RESULT_ACCEPTED

    def _needs_position(self, mode: SimMode) -> bool:
        return mode in _NEED_POSITION or (self.is_copter and mode is SimMode.HOLD)

    def battery_failsafe(self) -> None:
        v = self.v
        motion = v.motion
        motion.failsafe = True
        v.record("battery_failsafe", round(motion.battery_pct, 2))
        if not self.gps_ok:  # no way home: land (copter) or stop (rover) where it is
            v.statustext(_M.MAV_SEVERITY_CRITICAL, "Failsafe: battery low, no GPS, "
                         + ("landing" if self.is_copter else "holding"))
            self._stop_without_position()
            return
        v.statustext(_M.MAV_SEVERITY_CRITICAL, "Failsafe: battery low, returning to launch")
        v.emit_status()
        if motion.in_air or (not self.is_copter and self.armed):
            v.executor.leave_mission()
            self.set_mode_quiet(SimMode.RTL)
            motion.set_proc(self.b_rtl())

    # ----------------------------------------------------------------- fence
    def fence_watch(self, here: tuple[float, float, float]) -> bool:
        """Whether a segment starting ``here`` is to be checked against the fence: armed,
        a fence held, and not already breached (a breach ends once the vehicle is back
        inside at the start of a segment)."""
        v = self.v
        if not self.armed or not v.fence.active:
            return False
        if self.fence_breached:
            if v.fence.outside(here[0], here[1]):
                return False
            self._fence_clear()
        return True

    def _fence_clear(self) -> None:
        if self.fence_breached:
            self.fence_breached = False
            self.v.record("fence_clear")
            if self.flavor.sends_fence_status:
                self.v.emit(self._fence_status(0))

    def _fence_status(self, status: int) -> Any:
        return _M.MAVLink_fence_status_message(status, self.breaches, _M.FENCE_BREACH_BOUNDARY,
                                               int(self.v.motion.t * 1000) & 0xFFFFFFFF)

    def fence_breach(self) -> None:
        """The vehicle left its fence: report it and take the firmware's fence action."""
        v = self.v
        motion = v.motion
        action = self.flavor.fence_response(self.config.fence_action)
        self.fence_breached = True
        self.breaches += 1
        v.record("fence_breach", (round(motion.pos[0], 3), round(motion.pos[1], 3), action))
        if action == "none":
            return
        v.statustext(_M.MAV_SEVERITY_CRITICAL, self.flavor.breach_texts[action])
        if self.flavor.sends_fence_status:
            v.emit(self._fence_status(1))
        if action == "report":
            return
        v.executor.leave_mission()
        if action == "return" and (motion.in_air or not self.is_copter):
            self.set_mode_quiet(SimMode.RTL)
            motion.set_proc(self.b_rtl())
        elif action == "land" and self.is_copter and motion.in_air:
            self.set_mode_quiet(SimMode.LAND)
            motion.set_proc(self.b_land())
        else:
            self.set_mode_quiet(SimMode.HOLD)
            motion.set_proc(self.b_hold())

    def lose_gps(self) -> None:
        """The GPS fix is lost (see the module docstring)."""
        if not self.gps_ok:
            return
        v = self.v
        self.gps_ok = False
        v.record("gps_lost")
        airborne = v.motion.in_air or (not self.is_copter and self.armed)
        v.statustext(_M.MAV_SEVERITY_CRITICAL, "Failsafe: GPS lost, landing" if airborne
                     and self.is_copter else "Failsafe: GPS lost, holding" if airborne
                     else "GPS lost")
        if airborne:
            self._stop_without_position()

    def regain_gps(self) -> None:
        """The GPS has a fix again; the vehicle stays in the mode it is in."""
        if self.gps_ok:
            return
        self.gps_ok = True
        self.v.record("gps_regained")
        self.v.statustext(_M.MAV_SEVERITY_INFO, "GPS fix regained")

    def _stop_without_position(self) -> None:
        v = self.v
        motion = v.motion
        v.executor.leave_mission()
        if self.is_copter and motion.in_air:
            self.set_mode_quiet(SimMode.LAND)
            motion.set_proc(self.b_land())
        elif not self.is_copter and self.armed:
            self.set_mode_quiet(SimMode.HOLD)
            motion.set_proc(self.b_hold())

    # ------------------------------------------------------------ behaviours
    def b_hold(self) -> Behaviour:
        yield Wait(None)

    def b_takeoff(self, alt: float) -> Behaviour:
        motion = self.v.motion
        motion.in_air = True
        self.v.record("takeoff", alt)
        e, n, _ = motion.pos
        yield Move((e, n, alt), motion.geo)
        self.set_mode_quiet(self.flavor.after_takeoff_mode)
        yield Wait(None)

    def fly_home(self) -> Behaviour:
        """Go home (or to the nearest rally point, when one is nearer) at the current
        altitude, then land (copter) and disarm."""
        motion = self.v.motion
        lat, lon, _ = self.config.home
        e, n = 0.0, 0.0
        rally = self.v.fence.return_point(motion.pos[0], motion.pos[1])
        if rally is not None:
            e, n = rally
            lat, lon = motion.enu_to_geo((e, n, 0.0))
            self.v.record("rtl_rally", (round(e, 3), round(n, 3)))
        yield Move((e, n, motion.pos[2]), (lat, lon))
        if self.is_copter and motion.in_air:
            yield Move((e, n, 0.0), (lat, lon))
        self.landed_disarm()

    def b_rtl(self) -> Behaviour:
        self.v.record("rtl")
        yield from self.fly_home()
        yield Wait(None)

    def b_land(self) -> Behaviour:
        motion = self.v.motion
        self.v.record("land")
        e, n, _ = motion.pos
        yield Move((e, n, 0.0), motion.geo)
        self.landed_disarm()
        yield Wait(None)

    def landed_disarm(self) -> None:
        v = self.v
        motion = v.motion
        if motion.in_air:
            v.record("landed")
        motion.in_air = False
        if self.armed:
            self.armed = False
            self.auto_armed = False
            v.record("disarmed", "landed")
            self._fence_clear()
            motion.swap_battery_at_home()
            v.emit_status()  # the pack as it landed, before the mission's end is said

    # -------------------------------------------------------------- messages
    def _addressed(self, msg: Any) -> bool:
        return (int(msg.target_system) in (0, self.v.system_id)
                and int(msg.target_component) in (0, self.v.component_id))

    def ack(self, msg: Any, command: int, result: int, param2: int = 0) -> None:
        self.v.emit(_M.MAVLink_command_ack_message(
            command, result, 0, param2, msg.get_srcSystem(), msg.get_srcComponent()))

    def on_set_mode_message(self, msg: Any) -> None:
        """A SET_MODE message (acked as the firmware does)."""
        if int(msg.target_system) != self.v.system_id:
            return
        self.v.counters["commands"] += 1
        mode = None
        if int(msg.base_mode) & _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            mode = self.flavor.modes.decode(int(msg.custom_mode))
        result = self.change_mode(mode) if mode is not None else self.flavor.refusal
        self.ack(msg, self.flavor.set_mode_ack_command, result)

    def on_command(self, msg: Any, lat: float, lon: float, alt: float) -> None:
        """COMMAND_LONG (``lat, lon, alt`` = param5..7) or COMMAND_INT (x, y, z)."""
        if not self._addressed(msg):
            return
        self.v.counters["commands"] += 1
        cmd = int(msg.command)
        handler = self.COMMANDS.get(cmd)
        if handler is None:
            result = _M.MAV_RESULT_UNSUPPORTED
        else:
            try:
                result = handler(self, msg, lat, lon, alt)
            except (ValueError, OverflowError):  # NaN or inf where an integer is needed
                result = _M.MAV_RESULT_DENIED
        if result is not None:
            self.ack(msg, cmd, result)
        self.v.record("command", (cmd, result))

    # -------------------------------------------------------------- commands
    def _cmd_arm(self, msg: Any, *_: float) -> int:
        v = self.v
        motion = v.motion
        force = abs(float(msg.param2) - _FORCE_MAGIC) < 0.5
        if float(msg.param1) >= 0.5:
            if self.armed:
                return _M.MAV_RESULT_ACCEPTED
            if motion.failsafe or motion.battery_pct <= self.config.battery_failsafe_pct:
                if not force:
                    v.statustext(_M.MAV_SEVERITY_CRITICAL, "Arming denied: battery low")
                    return self.flavor.refusal
            if not self.gps_ok and not force:
                v.statustext(_M.MAV_SEVERITY_CRITICAL, "Arming denied: no GPS fix")
                return self.flavor.refusal
            self.armed = True
            motion.odometer_m = 0.0
            v.record("armed")
            if v.executor.maybe_run_mission() != _M.MAV_RESULT_ACCEPTED:
                self.set_mode_quiet(SimMode.HOLD)  # armed, but the mission was refused
            return _M.MAV_RESULT_ACCEPTED
        # disarm
        if not self.armed:
            return _M.MAV_RESULT_ACCEPTED
        if self.is_copter and motion.in_air and not force:
            return self.flavor.refusal
        v.executor.leave_mission()
        motion.set_proc(None)
        if motion.in_air:  # forced in the air: it drops
            motion.pos = (motion.pos[0], motion.pos[1], 0.0)
            motion.in_air = False
        self.armed = False
        self.auto_armed = False
        v.record("disarmed", "command")
        self._fence_clear()
        motion.swap_battery_at_home()
        return _M.MAV_RESULT_ACCEPTED

    def _cmd_set_mode(self, msg: Any, *_: float) -> int:
        mode = self.flavor.modes.decode_command(float(msg.param1), float(msg.param2),
                                                float(msg.param3))
        if mode is None:
            return self.flavor.refusal
        return self.change_mode(mode)

    def _cmd_mission_start(self, msg: Any, *_: float) -> int:
        v = self.v
        ex = v.executor
        if not ex.executable() or not self.gps_ok:
            return self.flavor.refusal
        first = int(msg.param1) if math.isfinite(msg.param1) and msg.param1 > 0 else None
        previous = self.mode
        self.mode = SimMode.MISSION
        self.auto_armed = True
        if self.armed:
            if first is None and ex.mission_state == _M.MISSION_STATE_ACTIVE:
                result = _M.MAV_RESULT_ACCEPTED
            else:
                result = ex.start_mission(first)
            if result != _M.MAV_RESULT_ACCEPTED:
                self.mode = previous
                self.auto_armed = False
                return result
        if previous is not SimMode.MISSION:
            v.record("mode", self.flavor.modes.name(SimMode.MISSION))
        return _M.MAV_RESULT_ACCEPTED

    def _cmd_rtl(self, msg: Any, *_: float) -> int:
        if not self.armed or (self.is_copter and not self.v.motion.in_air):
            return self.flavor.refusal
        return self.change_mode(SimMode.RTL)

    def _cmd_land(self, msg: Any, *_: float) -> int:
        if not self.is_copter:
            return _M.MAV_RESULT_UNSUPPORTED
        if not self.v.motion.in_air:
            return self.flavor.refusal
        return self.change_mode(SimMode.LAND)

    def _cmd_takeoff(self, msg: Any, lat: float, lon: float, alt: float) -> int:
        motion = self.v.motion
        if not self.is_copter:
            return _M.MAV_RESULT_UNSUPPORTED
        if not self.armed or motion.in_air or not self.gps_ok:
            return self.flavor.refusal
        if not math.isfinite(alt):
            target = self.config.takeoff_alt_m
        else:
            target = self.flavor.takeoff_target(alt, self.config.home[2])
        if not target > 0:
            target = self.config.takeoff_alt_m
        self.v.executor.leave_mission()
        self.set_mode_quiet(self.flavor.takeoff_mode)
        motion.set_proc(self.b_takeoff(float(target)))
        return _M.MAV_RESULT_ACCEPTED

    def _cmd_message_interval(self, msg: Any, *_: float) -> int:
        return self.v.telemetry.set_interval(int(msg.param1), float(msg.param2))

    def _cmd_request_message(self, msg: Any, *_: float) -> int | None:
        build = self.v.telemetry.builder(int(msg.param1))
        if build is None:
            return _M.MAV_RESULT_UNSUPPORTED
        self.ack(msg, int(msg.command), _M.MAV_RESULT_ACCEPTED)
        self.v.emit(build())
        return None

    def _cmd_capabilities(self, msg: Any, *_: float) -> int | None:
        self.ack(msg, int(msg.command), _M.MAV_RESULT_ACCEPTED)
        self.v.emit(self.v.telemetry.autopilot_version())
        return None

    #: The MAV_CMDs answered; any other gets MAV_RESULT_UNSUPPORTED.
    COMMANDS: dict[int, Callable[..., int | None]] = {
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
