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

The vehicle is composed of:

* :class:`~sitl_sim.kinematics.Kinematics` (``motion``): position, segments,
  waits, battery, and the event loop through sim time;
* :class:`~sitl_sim.autopilot.Autopilot` (``autopilot``): commands, SET_MODE,
  arming, modes and their behaviours;
* :class:`~sitl_sim.executor.MissionExecutor` (``executor``): the stored
  mission, item by item, with readings and cleaning;
* :class:`~sitl_sim.telemetry.Telemetry` (``telemetry``): streams, requested
  messages, delayed copies;
* :class:`~sitl_sim.fence.FenceGuard` (``fence``): the geofence and rally points the
  server holds (mission types FENCE and RALLY), which the autopilot enforces;
* fleet_link's :class:`VehicleMissionServer` (``server``) for the mission
  protocol (composed, not re-implemented), fed link time
  ``now / link_time_scale`` so that its retry timers keep pace with a
  real-time ground station at any speedup.

Firmware differences (see ``docs/sitl.md``) are all in the vehicle's
:class:`~sitl_sim.flavors.SimFlavor` (``sim_flavor``), looked up once from the
configuration: mode numbers, how a mission starts and ends, MISSION_CURRENT at
the end, MISSION_ITEM_REACHED repeats, refusal results, the SET_MODE ack.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.mission.vehicle import VehicleMissionServer
from sitl_sim.autopilot import Autopilot
from sitl_sim.config import VehicleConfig
from sitl_sim.executor import MissionExecutor
from sitl_sim.fence import FenceGuard
from sitl_sim.kinematics import Kinematics
from sitl_sim.telemetry import Telemetry
from sitl_sim.truth import SimWorld

__all__ = ["SimVehicle", "VehicleEvent"]

log = logging.getLogger(__name__)
_M = mavlink2


class _Forward:
    """An attribute of one of the vehicle's components, exposed on the vehicle."""

    def __init__(self, component: str, doc: str = "") -> None:
        self.component = component
        self.__doc__ = doc

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, obj: Any, objtype: type | None = None) -> Any:
        if obj is None:
            return self
        return getattr(getattr(obj, self.component), self.name)

    def __set__(self, obj: Any, value: Any) -> None:
        setattr(getattr(obj, self.component), self.name, value)


@dataclass(frozen=True)
class VehicleEvent:
    """Something that happened on the vehicle (for tests and logs)."""

    time: float
    what: str
    detail: Any = None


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
        self.sim_flavor = config.sim_flavor()
        self.flavor = self.sim_flavor.firmware  # fleet_link's Flavor
        self.is_copter = self.sim_flavor.is_copter
        self.home = config.home
        self.on_event = on_event
        self.events: list[VehicleEvent] = []
        self.dead = False
        self.radio_cut = False  # an injected link loss (cut_radio): silent, still flying
        self.counters = {"received": 0, "ignored": 0, "commands": 0, "errors": 0,
                         "suppressed": 0}
        self._outbox: list[Any] = []
        self.server = VehicleMissionServer(config.sysid, config.compid, self.flavor,
                                           home=config.home)
        self._server_due: float | None = None  # link time of the server's timer
        self.motion = Kinematics(self, start)
        self.fence = FenceGuard(self.motion.geo_to_enu)
        self.autopilot = Autopilot(self)
        self.executor = MissionExecutor(self)
        self.telemetry = Telemetry(self, start)
        self.server.on_mission_changed = self._mission_changed
        #: ``f(time, sysid, (east, north, up), (lat, lon))`` at every turning point of the
        #: track and at least every ``config.track_period_s`` (None: nobody listens)
        self._track: Callable[[float, int, tuple, tuple], None] | None = None
        self._next_track: float | None = None

    # ================================================================ state
    @property
    def now(self) -> float:
        """The vehicle's current sim time (the last time it was driven to)."""
        return self.motion.t

    # the components' state, read (and, as plain attributes, written) through the vehicle
    armed = _Forward("autopilot", "True while armed.")
    mode = _Forward("autopilot", "The :class:`~sitl_sim.modes.SimMode`.")
    in_air = _Forward("motion", "True while flying (copters).")
    pos = _Forward("motion", "East, north, up (m) from home.")
    speed = _Forward("motion", "Horizontal speed of the next segments (m/s).")
    battery_pct = _Forward("motion", "Battery left, percent.")
    odometer_m = _Forward("motion", "Horizontal path since arming / the mission start (m).")
    failsafe = _Forward("motion", "True once the battery failsafe tripped.")
    gps_ok = _Forward("autopilot", "False while the GPS has no fix (an injected fault).")
    tank = _Forward("executor", "The rover's cleaning load left.")
    mission_state = _Forward("executor", "MISSION_STATE of the stored mission.")
    mission_id = _Forward("executor", "``mission_id_for_items`` of the stored mission (0: none).")

    @property
    def radio_up(self) -> bool:
        """False when dead, in a silent period or while the radio is cut."""
        if self.dead or self.radio_cut:
            return False
        f = self.config.faults
        t = self.motion.t
        if f.silent_from is not None and t >= f.silent_from:
            return f.silent_until is not None and t >= f.silent_until
        return True

    @property
    def position_geodetic(self) -> tuple[float, float, float]:
        """(lat, lon, alt AMSL) now."""
        lat, lon = self.motion.geo_now(self.motion.t)
        return lat, lon, self.home[2] + self.motion.pos[2]

    @property
    def distance_from_home_m(self) -> float:
        return math.hypot(self.motion.pos[0], self.motion.pos[1])

    # messages as they would be sent now
    def heartbeat(self) -> Any:
        return self.telemetry.heartbeat()

    def global_position(self) -> Any:
        return self.telemetry.global_position()

    def sys_status(self) -> Any:
        return self.telemetry.sys_status()

    def mission_current(self) -> Any:
        return self.telemetry.mission_current()

    def home_position(self) -> Any:
        return self.telemetry.home_position()

    def autopilot_version(self) -> Any:
        return self.telemetry.autopilot_version()

    # ============================================================ the machine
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
                self.autopilot.on_command(msg, msg.param5, msg.param6, msg.param7)
            elif mtype == "COMMAND_INT":
                self.autopilot.on_command(msg, msg.x / 1e7, msg.y / 1e7, msg.z)
            elif mtype == "SET_MODE":
                self.autopilot.on_set_mode_message(msg)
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
            t = self.motion.t
            if self._server_due is not None and t >= self._server_due * self.config.link_time_scale:
                self.server.handle_timer(max(self._server_due, self._link_now()))
                self._after_server()
            self.telemetry.on_timer(t)
            if self._next_track is not None and t >= self._next_track:
                self.motion.track()
                self._next_track = t + self.config.track_period_s
        except Exception:
            self.counters["errors"] += 1
            log.exception("vehicle %d: error in timer", self.system_id)

    def next_timer(self) -> float | None:
        """When :meth:`handle_timer` must next run (``None``: never again, e.g. dead)."""
        if self.dead:
            return None
        cands = self.telemetry.next_due()
        if self._next_track is not None:
            cands.append(self._next_track)
        if self._server_due is not None:
            cands.append(self._server_due * self.config.link_time_scale)
        evt = self.motion.next_event()
        if evt is not None:
            cands.append(evt)
        return min(cands) if cands else None

    def drain(self) -> list[Any]:
        """Outgoing pymavlink messages, in order."""
        out, self._outbox = self._outbox, []
        return out

    def advance(self, now: float) -> None:
        """Move the vehicle and run its behaviour up to ``now`` (clamped to be monotonic)."""
        self.motion.advance(now)

    def follow_track(self, listener: Callable[[float, int, tuple, tuple], None] | None) -> None:
        """Call ``listener(time, sysid, pos, geo)`` with the vehicle's position at every
        turning point and at least every ``track_period_s`` sim seconds (None: stop)."""
        self._track = listener
        if listener is None:
            self.motion.on_track = None
            self._next_track = None
            return
        self.motion.on_track = lambda t, pos, geo: listener(t, self.system_id, pos, geo)
        self._next_track = self.motion.t
        self.motion.track()

    def push(self, now: float, east_m: float, north_m: float) -> None:
        """Displace the vehicle by ``east_m``/``north_m`` now (a gust or a bad position fix):
        if that puts it outside its fence it breaches it and takes the fence action."""
        self.advance(now)
        if not self.dead:
            self.motion.push(east_m, north_m)
            self.advance(now)

    def kill(self, now: float) -> None:
        """The vehicle dies now (same as ``faults.dies_at`` = now)."""
        self.advance(now)
        self.die(now)

    def cut_radio(self, now: float, cut: bool = True) -> None:
        """The radio fails now (``cut``) or works again: while it is cut the vehicle hears
        and sends nothing but flies on, as in a ``VehicleFaults`` silent period."""
        self.advance(now)
        if cut != self.radio_cut:
            self.radio_cut = cut
            self.record("radio_cut" if cut else "radio_restored")

    def lose_gps(self, now: float) -> None:
        """The GPS fix is lost now (see :mod:`sitl_sim.autopilot`): a copter in the air
        lands where it is, an armed rover holds, and nothing that needs a position is
        accepted until :meth:`regain_gps`."""
        self.advance(now)
        self.autopilot.lose_gps()

    def regain_gps(self, now: float) -> None:
        """The GPS has a fix again (the vehicle stays in its mode)."""
        self.advance(now)
        self.autopilot.regain_gps()

    def fail_battery(self, now: float) -> None:
        """The battery fails now (same as ``faults.battery_fails_at`` = now): it drops to
        just below the failsafe level, and an armed vehicle's failsafe returns it home."""
        self.advance(now)
        self.motion.drop_battery()
        if not self.motion.failsafe and self.autopilot.armed:
            self.autopilot.battery_failsafe()

    # ================================================ shared by the components
    def swap_pack(self, now: float, after_s: float) -> bool:
        """The field team swaps the pack, done ``after_s`` sim seconds from ``now``
        (False: the vehicle is not disarmed at home)."""
        self.advance(now)
        return self.motion.begin_swap(after_s)

    def emit_status(self) -> None:
        """The battery's state now, out of turn (a landing, a failsafe, a fresh pack)."""
        self.emit(self.telemetry.sys_status())
        self.emit(self.telemetry.battery_status())

    def record(self, what: str, detail: Any = None) -> None:
        """Note a :class:`VehicleEvent` now (and tell ``on_event``)."""
        ev = VehicleEvent(self.motion.t, what, detail)
        self.events.append(ev)
        log.debug("vehicle %d t=%.2f %s %s", self.system_id, self.motion.t, what, detail)
        if self.on_event is not None:
            try:
                self.on_event(ev)
            except Exception:
                log.exception("vehicle %d: event callback failed", self.system_id)

    def emit(self, msg: Any) -> None:
        """Send ``msg`` now (unless the radio is down)."""
        if self.radio_up:
            self._outbox.append(msg)

    def statustext(self, severity: int, text: str) -> None:
        self.emit(_M.MAVLink_statustext_message(severity, text.encode("ascii")[:50], 0, 0))

    def die(self, t: float) -> None:
        """Power loss: from now on nothing is sent, answered or moved."""
        if self.dead:
            return
        self.motion.stop(t)
        self.record("died")
        self.dead = True
        self._outbox.clear()
        self.telemetry.clear()

    def _mission_changed(self, mission_type: int) -> None:
        """The server stored a new mission of ``mission_type``: the mission's executor, or
        the fence guard for a new FENCE or RALLY (enforced from the next segment)."""
        if mission_type == 0:
            self.executor.on_mission_changed(mission_type)
            return
        self.fence.load(self.server.items(1), self.server.items(2))
        self.record("fence_loaded", (len(self.server.items(1)), len(self.server.items(2))))

    def _link_now(self) -> float:
        return self.motion.t / self.config.link_time_scale

    def _after_server(self) -> None:
        for msg in self.server.drain():
            self.emit(msg)
        self._server_due = self.server.next_timer()
        self.executor.on_current_changed(self.server.current)
