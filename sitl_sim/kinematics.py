"""Motion and energy of a simulated vehicle: exact straight segments, waits, the battery.

Motion is kinematic and exact: straight segments at constant speed in the
local east/north/up frame of the home (targets converted with pymap3d once per
segment; telemetry interpolates between the segment's geodetic end points).
Behaviours (takeoff, mission, RTL, land, hold) are generators that yield
motion primitives (:class:`Move`, :class:`Wait`), so an interruption (mode
change, failsafe) simply replaces the running generator.

:class:`Kinematics` owns the vehicle's place, speed, battery and running
behaviour, and :meth:`Kinematics.advance` is the event loop that moves it
through sim time: ends of segments and waits, the seeded faults, the
moment the battery reaches the failsafe level, and the moment a segment leaves
the vehicle's geofence (:mod:`sitl_sim.fence`: computed when the segment starts).
Every turning point of the track (a segment's start and end, a stop, a push) goes to
``on_track(t, pos, geo)`` when one listens, so the recorded track is exact.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Generator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import pymap3d

if TYPE_CHECKING:
    from sitl_sim.vehicle import SimVehicle

__all__ = ["Action", "Behaviour", "Kinematics", "Move", "Segment", "Wait"]

log = logging.getLogger(__name__)

#: A disarmed vehicle within this many metres of home gets a fresh pack (if configured).
HOME_SWAP_RADIUS_M = 5.0


@dataclass(frozen=True)
class Move:
    """Fly/drive in a straight line to ``target`` (east, north, up m) at the given rates."""

    target: tuple[float, float, float]
    geo: tuple[float, float] | None = None  # target lat/lon if known exactly


@dataclass(frozen=True)
class Wait:
    """Stay put for ``duration`` sim seconds (``None``: until interrupted)."""

    duration: float | None


Action = Move | Wait
Behaviour = Generator[Action, None, None]


class Segment:
    """A straight move from ``p0`` (ENU, lat/lon ``g0``) at ``t0`` to ``p1`` (``g1``) at ``t1``."""

    __slots__ = ("t0", "t1", "p0", "p1", "g0", "g1")

    def __init__(self, t0: float, t1: float, p0: tuple, p1: tuple, g0: tuple, g1: tuple) -> None:
        self.t0, self.t1, self.p0, self.p1, self.g0, self.g1 = t0, t1, p0, p1, g0, g1

    def frac(self, t: float) -> float:
        if self.t1 <= self.t0:
            return 1.0
        return min(1.0, max(0.0, (t - self.t0) / (self.t1 - self.t0)))


class Kinematics:
    """Where the vehicle is, how it moves and how much battery is left.

    ``t`` is the sim time the state is valid at; ``pos`` the ENU position from
    home (m), ``geo`` the lat/lon at the end of the last finished segment.
    """

    def __init__(self, vehicle: SimVehicle, start: float) -> None:
        cfg = vehicle.config
        self.v = vehicle
        self.config = cfg
        self.home = cfg.home
        self.is_copter = vehicle.is_copter
        self.t = float(start)
        self.in_air = False
        self.pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.geo: tuple[float, float] = (cfg.home[0], cfg.home[1])
        self.seg: Segment | None = None
        self.wait_until: float | None = None  # end of the current Wait (None: open-ended)
        self.action: Action | None = None
        self.proc: Behaviour | None = None
        self.speed = cfg.cruise_speed_mps
        start_pct = cfg.faults.pack_pct
        self.battery_pct = float(cfg.battery_start_pct if start_pct is None else start_pct)
        self.odometer_m = 0.0
        self.failsafe = False  # the battery failsafe has tripped
        self.battery_fault_done = False
        self.swap_at: float | None = None  # when the field team's pack swap is done
        self.breach_at: float | None = None  # when the current segment leaves the fence
        self.on_track: Callable[[float, tuple, tuple], None] | None = None

    # ------------------------------------------------------------ geometry
    def geo_now(self, t: float) -> tuple[float, float]:
        seg = self.seg
        if seg is None:
            return self.geo
        f = seg.frac(t)
        return (seg.g0[0] + (seg.g1[0] - seg.g0[0]) * f, seg.g0[1] + (seg.g1[1] - seg.g0[1]) * f)

    def velocity(self) -> tuple[float, float, float]:
        seg = self.seg
        if seg is None or seg.t1 <= seg.t0 or not seg.t0 <= self.t < seg.t1:
            return (0.0, 0.0, 0.0)
        d = seg.t1 - seg.t0
        return tuple((b - a) / d for a, b in zip(seg.p0, seg.p1))  # type: ignore[return-value]

    def enu_to_geo(self, p: tuple[float, float, float]) -> tuple[float, float]:
        lat, lon, _ = pymap3d.enu2geodetic(p[0], p[1], 0.0, self.home[0], self.home[1],
                                           self.home[2])
        return float(lat), float(lon)

    def geo_to_enu(self, lat: float, lon: float) -> tuple[float, float]:
        e, n, _ = pymap3d.geodetic2enu(lat, lon, self.home[2], self.home[0], self.home[1],
                                       self.home[2])
        return float(e), float(n)

    # -------------------------------------------------------------- battery
    def drain_rate(self) -> float:
        """Battery percent per sim second in the current state."""
        if not self.v.autopilot.armed:
            return 0.0
        full = 100.0 / self.config.battery_endurance_s
        if self.in_air or self.seg is not None:
            return full
        if self.config.battery_work_only:  # holding at a mission item works; idling does not
            return full if self.v.executor.working() else 0.0
        return full * self.config.battery_idle_fraction

    def drop_battery(self) -> None:
        self.battery_pct = min(self.battery_pct, max(0.0, self.config.battery_failsafe_pct - 0.5))
        self.v.record("battery_fault", self.battery_pct)

    def swap_battery_at_home(self) -> None:
        """A full pack for a vehicle disarmed on the ground at home (if configured)."""
        if (not self.config.battery_swap_at_home or self.battery_fault_done or self.in_air
                or math.hypot(self.pos[0], self.pos[1]) > HOME_SWAP_RADIUS_M):
            return
        self.fresh_pack()

    def fresh_pack(self) -> None:
        self.battery_pct = float(self.config.battery_start_pct)
        self.failsafe = False
        self.v.record("battery_swapped")

    def begin_swap(self, after_s: float) -> bool:
        """The field team starts swapping the pack (done ``after_s`` sim seconds from now):
        only a vehicle disarmed on the ground within 5 m of home; a swap under way goes on."""
        if (self.v.autopilot.armed or self.in_air
                or math.hypot(self.pos[0], self.pos[1]) > HOME_SWAP_RADIUS_M):
            return False
        if self.swap_at is None:
            self.swap_at = self.t + max(0.0, after_s)
            self.v.record("battery_swap_begins", self.swap_at)
        return True

    # ----------------------------------------------------------- event loop
    def advance(self, now: float) -> None:
        """Move the vehicle and run its behaviour up to ``now`` (clamped to be monotonic)."""
        v = self.v
        now = max(float(now), self.t)
        guard = 0
        while not v.dead:
            t_evt = self.next_event()
            if t_evt is None or t_evt > now:
                break
            guard += 1
            if guard > 10_000:
                log.error("vehicle %d: runaway behaviour at t=%.3f; holding", v.system_id, now)
                self.set_proc(v.autopilot.b_hold())
                break
            self.integrate(t_evt)
            self.on_due_event(t_evt)
        if not v.dead:
            self.integrate(now)
        self.t = now

    def integrate(self, t: float) -> None:
        """Advance position, odometer and battery from self.t to t (t >= self.t)."""
        dt = t - self.t
        if dt < 0:
            return
        self.battery_pct = max(0.0, self.battery_pct - self.drain_rate() * dt)
        seg = self.seg
        if seg is not None:
            f = seg.frac(t)
            new = tuple(a + (b - a) * f for a, b in zip(seg.p0, seg.p1))
            self.odometer_m += math.hypot(new[0] - self.pos[0], new[1] - self.pos[1])
            self.pos = new  # type: ignore[assignment]
        self.t = t

    def next_event(self) -> float | None:
        """The earliest own event: end of a segment/wait, a fault, the failsafe level."""
        cands: list[float] = []
        if self.seg is not None:
            cands.append(self.seg.t1)
        elif self.wait_until is not None:
            cands.append(self.wait_until)
        f = self.config.faults
        if f.dies_at is not None:
            cands.append(f.dies_at)
        if f.battery_fails_at is not None and not self.battery_fault_done:
            cands.append(f.battery_fails_at)
        rate = self.drain_rate()
        if rate > 0 and not self.failsafe:
            margin = self.battery_pct - self.config.battery_failsafe_pct
            cands.append(self.t + max(0.0, margin) / rate)
        if self.breach_at is not None:
            cands.append(self.breach_at)
        if self.swap_at is not None:
            cands.append(self.swap_at)
        return min(cands) if cands else None

    def track(self) -> None:
        """Tell the track listener where the vehicle is now."""
        if self.on_track is not None:
            self.on_track(self.t, self.pos, self.geo_now(self.t))

    def on_due_event(self, t: float) -> None:
        v = self.v
        f = self.config.faults
        if f.dies_at is not None and t >= f.dies_at:
            v.die(t)
            return
        if f.battery_fails_at is not None and not self.battery_fault_done and t >= f.battery_fails_at:
            self.battery_fault_done = True
            self.drop_battery()
        if self.swap_at is not None and t >= self.swap_at:
            self.swap_at = None
            self.fresh_pack()
            v.emit_status()
        if (not self.failsafe and v.autopilot.armed
                and self.battery_pct <= self.config.battery_failsafe_pct + 1e-9):
            v.autopilot.battery_failsafe()
            return
        if self.breach_at is not None and t >= self.breach_at:
            self.breach_at = None
            self.track()
            v.autopilot.fence_breach()
            return
        if self.seg is not None and t >= self.seg.t1:
            self.pos = self.seg.p1
            self.geo = self.seg.g1
            self.seg = None
            self.track()
            self.resume()
        elif self.seg is None and self.wait_until is not None and t >= self.wait_until:
            self.wait_until = None
            self.resume()

    def stop(self, t: float) -> None:
        """Freeze where the vehicle is at ``t`` and drop its behaviour (it died)."""
        self.geo = self.geo_now(t)
        self.seg = None
        self.breach_at = None
        self.wait_until = None
        self.proc = None

    def push(self, de: float, dn: float) -> None:
        """Move the vehicle ``de``/``dn`` metres east/north at once (a gust, a bad fix): it
        goes on to where it was going from there; a fence it is now outside is breached."""
        target = self.seg.p1 if self.seg is not None else None
        target_geo = self.seg.g1 if self.seg is not None else None
        self.seg = None
        self.breach_at = None
        self.pos = (self.pos[0] + de, self.pos[1] + dn, self.pos[2])
        self.geo = self.enu_to_geo(self.pos)
        self.track()
        self.v.record("pushed", (round(de, 3), round(dn, 3)))
        if target is not None:
            self.start_move(Move(target, target_geo))
        if (self.breach_at is None and self.v.autopilot.fence_watch(self.pos)
                and self.v.fence.outside(self.pos[0], self.pos[1])):
            self.breach_at = self.t

    # ----------------------------------------------------------- behaviours
    def set_proc(self, proc: Behaviour | None) -> None:
        """Replace the running behaviour (stopping where we are) and start ``proc``."""
        if self.seg is not None:
            self.geo = self.geo_now(self.t)
            self.seg = None
            self.track()
        self.breach_at = None
        self.wait_until = None
        old = self.proc
        self.proc = None
        if old is not None:
            old.close()
        self.proc = proc
        if proc is not None:
            self.resume()

    def resume(self) -> None:
        """Run the behaviour until it yields an action that takes time (or ends)."""
        for _ in range(1000):
            proc = self.proc
            if proc is None:
                return
            try:
                action = next(proc)
            except StopIteration:
                if self.proc is proc:
                    self.proc = None
                return
            if self.proc is not proc:  # the behaviour replaced itself
                continue
            if isinstance(action, Wait):
                if action.duration is None:
                    self.wait_until = None
                    self.action = action
                    return  # open-ended: until interrupted
                if action.duration > 0:
                    self.wait_until = self.t + action.duration
                    self.action = action
                    return
                continue
            if self.start_move(action):
                return
        log.error("vehicle %d: behaviour yields no progress; stopping it", self.v.system_id)
        self.proc = None

    def start_move(self, move: Move) -> bool:
        """Start a segment; False when already there (zero duration)."""
        p0 = self.pos
        p1 = move.target
        if not self.is_copter:
            p1 = (p1[0], p1[1], 0.0)
        h = math.hypot(p1[0] - p0[0], p1[1] - p0[1])
        dz = p1[2] - p0[2]
        rate = self.config.climb_rate_mps if dz > 0 else self.config.descent_rate_mps
        duration = max(h / self.speed, abs(dz) / rate)
        g0 = self.geo
        g1 = move.geo if move.geo is not None else (g0 if h == 0 else self.enu_to_geo(p1))
        if duration <= 0:
            self.pos = p1
            self.geo = g1
            return False
        self.seg = Segment(self.t, self.t + duration, p0, p1, g0, g1)
        self.action = move
        self.track()
        self.breach_at = None
        if self.v.autopilot.fence_watch(p0):
            frac = self.v.fence.first_exit(p0, p1)
            if frac is not None:
                self.breach_at = self.t + frac * duration
        return True
