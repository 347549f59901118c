"""The mission executor: flies (drives) the stored mission item by item.

:class:`MissionExecutor` runs the items the composed
:class:`~fleet_link.mission.vehicle.VehicleMissionServer` holds: takeoff, waypoints and
timed loiters (a sensing reading at a UAV's site), unlimited loiter, land,
RTL, delays, speed changes and DO_SET_SERVO (a rover cleans the site of the
waypoint before it). It keeps MISSION_STATE, the current seq, the range check
(``max_distance_m`` / ``range_policy``) and the rover's tank, and reports each
item with MISSION_ITEM_REACHED; how a mission starts and ends on each firmware
is the vehicle's :class:`~sitl_sim.flavors.SimFlavor`'s.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.mission.items import MissionItem
from fleet_link.readings import Reading, ReadingKind, encode_reading, mission_id_for_items
from sitl_sim.kinematics import Behaviour, Move, Wait
from sitl_sim.modes import SimMode

if TYPE_CHECKING:
    from sitl_sim.vehicle import SimVehicle

__all__ = ["MissionExecutor"]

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
_READING_REPEAT_S = 0.05  # spacing of repeated readings (reading_repeats > 1)


class MissionExecutor:
    """Runs the stored mission of one simulated vehicle."""

    def __init__(self, vehicle: SimVehicle) -> None:
        self.v = vehicle
        self.config = vehicle.config
        self.flavor = vehicle.sim_flavor
        self.server = vehicle.server
        self.is_copter = vehicle.is_copter
        self.mission_state = _M.MISSION_STATE_NOT_STARTED
        self.exec_seq: int | None = None
        self.last_nav_seq: int | None = None
        self.tank = float(vehicle.config.tank_capacity)
        self._mission_id: int | None = None  # computed lazily from the stored mission
        self._visits: dict[tuple[int, int, int, int], int] = {}
        self._item_enu: dict[int, tuple[float, float, float]] = {}
        self._refresh_mission_cache()

    # ----------------------------------------------------------- the mission
    def first_seq(self) -> int:
        return self.flavor.first_seq

    def executable(self) -> bool:
        return len(self.server.items()) > self.first_seq()

    def on_mission_changed(self, mission_type: int) -> None:
        """The server stored a new mission (or cleared it)."""
        if mission_type != 0:
            return
        v = self.v
        self._refresh_mission_cache()
        if self.mission_state in (_M.MISSION_STATE_ACTIVE, _M.MISSION_STATE_PAUSED):
            v.record("mission_replaced_in_flight")
            if v.autopilot.mode is SimMode.MISSION and v.motion.proc is not None:
                v.autopilot.set_mode_quiet(SimMode.HOLD)
                v.motion.set_proc(v.autopilot.b_hold())
        self.mission_state = _M.MISSION_STATE_NOT_STARTED
        self.exec_seq = None
        v.autopilot.auto_armed = False

    def on_current_changed(self, current: int) -> None:
        """MISSION_SET_CURRENT from a ground station while flying the mission: jump there."""
        if (self.exec_seq is not None and current != self.exec_seq
                and self.v.autopilot.mode is SimMode.MISSION):
            if self.mission_state == _M.MISSION_STATE_ACTIVE:
                self.v.record("jump", current)
                self.v.motion.set_proc(self.b_mission(current))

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

    # --------------------------------------------------------- start / stop
    def start_mission(self, first: int | None = None) -> int:
        """Start (fresh) or resume the mission; the MAV_RESULT of the attempt."""
        v = self.v
        motion = v.motion
        if not self.executable():
            return _M.MAV_RESULT_DENIED
        if first is not None and first > 0:
            start, fresh = first, True
        elif self.mission_state == _M.MISSION_STATE_PAUSED and self.exec_seq is not None:
            start, fresh = self.exec_seq, False
        elif self.mission_state == _M.MISSION_STATE_COMPLETE:
            start, fresh = self.first_seq(), True
        else:
            start, fresh = max(self.server.current, self.first_seq()), True
        if start >= len(self.server.items()):
            start = self.first_seq()
        if fresh:
            motion.odometer_m = 0.0 if not motion.in_air else motion.odometer_m
        if self.config.range_policy == "refuse" and not self._range_ok(start):
            v.statustext(_M.MAV_SEVERITY_CRITICAL, "Mission exceeds range, rejected")
            v.record("range_refused", start)
            return _M.MAV_RESULT_DENIED
        if fresh:
            self.tank = float(self.config.tank_capacity)
            motion.speed = self.config.cruise_speed_mps
        v.record("mission_start" if fresh else "mission_resume", start)
        motion.set_proc(self.b_mission(start))
        return _M.MAV_RESULT_ACCEPTED

    def mission_may_run(self) -> bool:
        """Armed in mission mode, and (ArduCopter on the ground) MISSION_START received."""
        ap = self.v.autopilot
        if not ap.armed or ap.mode is not SimMode.MISSION:
            return False
        if self.flavor.waits_for_mission_start and not self.v.motion.in_air:
            return ap.auto_armed
        return True

    def maybe_run_mission(self) -> int:
        if self.mission_may_run() and self.mission_state != _M.MISSION_STATE_ACTIVE:
            return self.start_mission()
        return _M.MAV_RESULT_ACCEPTED

    def working(self) -> bool:
        """Armed and running its mission (a hold at an item drains a pack)."""
        return self.v.autopilot.armed and self.mission_state == _M.MISSION_STATE_ACTIVE

    def leave_mission(self) -> None:
        if self.mission_state == _M.MISSION_STATE_ACTIVE:
            self.mission_state = _M.MISSION_STATE_PAUSED
            self.v.record("mission_paused", self.exec_seq)

    def _mission_complete(self) -> None:
        v = self.v
        self.mission_state = _M.MISSION_STATE_COMPLETE
        self.exec_seq = None
        v.record("mission_complete")
        v.emit(v.telemetry.mission_current())
        after = self.flavor.mode_after_mission
        if after is not None:
            v.autopilot.set_mode_quiet(after)
        v.autopilot.auto_armed = False

    # ------------------------------------------------------------- geometry
    def _target(self, item: MissionItem) -> tuple[tuple[float, float, float], tuple[float, float]]:
        """The ENU target and lat/lon of a positional item (0/0 means 'here')."""
        motion = self.v.motion
        if item.x == 0 and item.y == 0:
            e, n = motion.pos[0], motion.pos[1]
            geo = motion.geo_now(motion.t)
        else:
            cached = self._item_enu.get(item.seq)
            if cached is None:
                e, n = motion.geo_to_enu(item.lat, item.lon)
                self._item_enu[item.seq] = (e, n, 0.0)
            else:
                e, n = cached[0], cached[1]
            geo = (item.lat, item.lon)
        if not self.is_copter:
            return (e, n, 0.0), geo
        if item.frame in (_M.MAV_FRAME_GLOBAL, _M.MAV_FRAME_GLOBAL_INT):
            up = item.z - self.config.home[2]
        else:
            up = item.z
        return (e, n, max(0.0, float(up))), geo

    def _remaining_path_m(self, start_seq: int) -> float:
        """Horizontal path from here through the positional items from ``start_seq``, then home."""
        pos = self.v.motion.pos
        here = (pos[0], pos[1])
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
        need = self.v.motion.odometer_m + self._remaining_path_m(start_seq)
        return need <= rng + self.config.range_tolerance_m

    def _can_fly_leg(self, target: tuple[float, float, float]) -> bool:
        rng = self.config.max_distance_m
        if rng is None or not self.is_copter:
            return True
        motion = self.v.motion
        leg = math.hypot(target[0] - motion.pos[0], target[1] - motion.pos[1])
        back = math.hypot(target[0], target[1])
        return motion.odometer_m + leg + back <= rng + self.config.range_tolerance_m

    # ------------------------------------------------------------- reports
    def _set_current(self, seq: int) -> None:
        self.exec_seq = seq
        if seq < len(self.server.items()):
            self.server.set_current(seq)
        self.v.emit(self.v.telemetry.mission_current())

    def _reached(self, seq: int) -> None:
        v = self.v
        v.record("reached", seq)
        v.emit(_M.MAVLink_mission_item_reached_message(seq))
        for k in range(1, self.config.repeats_of_reached):
            v.telemetry.emit_later(k * self.config.reached_repeat_interval_s,
                                   _M.MAVLink_mission_item_reached_message(seq))

    def _visit(self, kind: ReadingKind, seq: int, round_: int) -> int:
        key = (int(kind), self.mission_id, seq, round_)
        n = self._visits.get(key, 0)
        self._visits[key] = n + 1
        return n

    def _send_reading(self, kind: ReadingKind, seq: int, site: int, round_: int,
                      value: float) -> None:
        if self.mission_id == 0:
            return
        v = self.v
        reading = Reading(kind=kind, mission_id=self.mission_id, seq=seq, site_id=site,
                          round=round_, value=float(value), visit=self._visit(kind, seq, round_),
                          time_usec=int(v.motion.t * 1e6))
        v.emit(encode_reading(reading))
        for k in range(1, self.config.reading_repeats):
            v.telemetry.emit_later(_READING_REPEAT_S * k, encode_reading(reading))

    def _sense_at(self, item: MissionItem) -> None:
        v = self.v
        if v.world is None or not self.is_copter:
            return
        site = v.world.site_at(item.lat, item.lon)
        if site is None:
            return
        rec = v.world.sense(site, sysid=v.system_id, now=v.motion.t)
        v.record("sensed", (site, rec.round, rec.visit, rec.value))
        self._send_reading(ReadingKind.HAZARD, item.seq, site, rec.round, rec.value)

    def _clean_at(self, nav_seq: int | None) -> None:
        v = self.v
        if v.world is None or self.is_copter or nav_seq is None:
            return
        items = self.server.items()
        if nav_seq >= len(items):
            return
        nav = items[nav_seq]
        site = v.world.site_at(nav.lat, nav.lon)
        if site is None:
            v.record("servo_not_at_site", nav_seq)
            return
        round_ = v.world.round
        outcome = v.world.clean(site, self.tank, sysid=v.system_id, now=v.motion.t)
        self.tank = max(0.0, self.tank - outcome.removed)
        v.record("cleaned", (site, outcome.removed, outcome.hazard_remains))
        self._send_reading(ReadingKind.CLEANING, nav_seq, site, round_,
                           1.0 if outcome.hazard_remains else 0.0)

    # ------------------------------------------------------------ behaviour
    def b_mission(self, start: int) -> Behaviour:
        """Fly the stored mission from ``start``."""
        v = self.v
        motion = v.motion
        ap = v.autopilot
        self.mission_state = _M.MISSION_STATE_ACTIVE
        seq = max(start, self.first_seq())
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
                    motion.in_air = True
                    e, n, _ = motion.pos
                    yield Move((e, n, target[2]), motion.geo_now(motion.t))
                self.last_nav_seq = seq
                self._reached(seq)
            elif cmd in (_NAV_WAYPOINT, _NAV_LOITER_TIME, _NAV_LOITER_UNLIM, _NAV_LAND):
                target, geo = self._target(item)
                if not self._can_fly_leg(target):
                    v.statustext(_M.MAV_SEVERITY_WARNING, "Range: mission aborted, RTL")
                    v.record("range_abort", seq)
                    ap.set_mode_quiet(SimMode.RTL)
                    self.mission_state = _M.MISSION_STATE_PAUSED
                    yield from ap.fly_home()
                    yield Wait(None)
                    return
                if self.is_copter and not motion.in_air:
                    motion.in_air = True
                    yield Move((motion.pos[0], motion.pos[1], max(target[2], 1.0)), motion.geo)
                if cmd == _NAV_LAND:
                    yield Move((target[0], target[1], motion.pos[2]), geo)
                    yield Move((target[0], target[1], 0.0), geo)
                    ap.landed_disarm()
                else:
                    yield Move(target, geo)
                    if cmd == _NAV_LOITER_UNLIM:
                        self.last_nav_seq = seq
                        yield Wait(None)
                        return
                    yield Wait(max(0.0, float(item.param1)))
                    self._sense_at(item)
                self.last_nav_seq = seq
                self._reached(seq)
            elif cmd == _NAV_RTL:
                yield from ap.fly_home()
                self.last_nav_seq = seq
                self._reached(seq)
            elif cmd in (_NAV_DELAY, _CONDITION_DELAY):
                yield Wait(max(0.0, float(item.param1)))
                self._reached(seq)
            elif cmd == _DO_CHANGE_SPEED:
                if item.param2 > 0:
                    motion.speed = float(item.param2)
            elif cmd == _DO_SET_SERVO:
                self._clean_at(self.last_nav_seq)
            else:
                v.record("item_skipped", (seq, cmd))
            seq += 1
        self._mission_complete()
        yield Wait(None)
