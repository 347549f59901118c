"""The simulator's ground truth and the "world" MAVLink component that owns the round.

:class:`SimWorld` wraps :class:`sitl_sim.world.HazardWorld` (the lead's world
model, unchanged) with what a fleet of vehicles needs:

* the planning **round** (starts at 1, as in ``planner.experiment.headless``), advanced only by
  :meth:`SimWorld.signal_round` (or by sim time in the optional continuous mode);
* site lookup by position: a waypoint is a site when it lies within
  ``site_tolerance_m`` (horizontal) of it -- missions carry only coordinates;
* sensing with the noise key ``(site, round, visit)``, ``visit`` counting this
  site's readings in this round across the whole fleet from 0, so the first
  reading of a site in round t has exactly the headless engine's noise;
* cleaning applied in the order visits arrive, with per-site / per-vehicle totals;
* a truth snapshot (:meth:`SimWorld.truth`) for metrics.

:class:`WorldComponent` is the pure MAVLink machine behind the round signal
(sysid 250, compid 1 by default): HEARTBEAT at 1 Hz sim time (type
MAV_TYPE_GENERIC, autopilot MAV_AUTOPILOT_INVALID so that no ground station
takes it for a vehicle, custom_mode = current round) and COMMAND_LONG
MAV_CMD_USER_1 (31010) with param1 = the new round. See ``docs/sitl.md``.
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import pymap3d
from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.geo import GeoPoint, enu_km_to_geodetic
from hazmodel.world_params import world_params
from sitl_sim.errors import SimConfigError
from sitl_sim.world import CleanOutcome, HazardWorld

if TYPE_CHECKING:
    from hazmodel.scenario import Scenario

__all__ = [
    "ROUND_COMMAND",
    "WORLD_SYSID",
    "RoundSignal",
    "SenseRecord",
    "CleanRecord",
    "Truth",
    "SimWorld",
    "WorldComponent",
]

log = logging.getLogger(__name__)
_M = mavlink2

#: COMMAND_LONG command of the round signal (param1 = new round number).
ROUND_COMMAND = _M.MAV_CMD_USER_1
#: the field team's pack swap (MAV_CMD_USER_2, param1 = the vehicle's sysid; docs/sitl.md)
SWAP_COMMAND = _M.MAV_CMD_USER_2
#: Default system id of the world component.
WORLD_SYSID = 250


class RoundSignal(enum.Enum):
    """What :meth:`SimWorld.signal_round` did."""

    ADVANCED = "advanced"  # a new round: the world evolved (new - old) times
    DUPLICATE = "duplicate"  # the current round again (a retry): nothing done
    DENIED = "denied"  # backwards, not an integer >= 1, or continuous mode


@dataclass(frozen=True)
class SenseRecord:
    """One reading the world produced."""

    time: float
    sysid: int
    site: int
    round: int
    visit: int
    value: float


@dataclass(frozen=True)
class CleanRecord:
    """One cleaning visit the world applied."""

    time: float
    sysid: int
    site: int
    round: int
    tank_left: float
    removed: float
    hazard_remains: bool


@dataclass(frozen=True)
class Truth:
    """A snapshot of the ground truth (copies; safe to keep)."""

    round: int
    hazard: np.ndarray
    resolved: np.ndarray
    removed_total: float
    removed_by_site: np.ndarray
    removed_by_vehicle: dict[int, float]
    all_safe: bool
    readings: int
    cleanings: int


class SimWorld:
    """The ground truth of one simulated run (see the module docstring).

    Args:
        world: the hazard model (``HazardWorld.draw(n, params, seed)``).
        home: the depot; site positions are east/north km of it.
        site_tolerance_m: horizontal distance within which a waypoint is a site.
        evolve_period_s: continuous-time option: evolve (and advance the round)
            every this many sim seconds; the round signal is then DENIED.
        start: sim time of round 1 (continuous mode).
    """

    def __init__(
        self,
        world: HazardWorld,
        home: GeoPoint,
        *,
        site_tolerance_m: float = 5.0,
        evolve_period_s: float | None = None,
        start: float = 0.0,
    ) -> None:
        if not site_tolerance_m > 0:
            raise SimConfigError(f"site_tolerance_m must be positive, got {site_tolerance_m}")
        if evolve_period_s is not None and not evolve_period_s > 0:
            raise SimConfigError(f"evolve_period_s must be positive, got {evolve_period_s}")
        self.world = world
        self.home = home
        self.site_tolerance_m = float(site_tolerance_m)
        self.evolve_period_s = evolve_period_s
        self.round = 1
        self.evolutions = 0
        self._sites_m = np.asarray(world.positions_km, dtype=float) * 1000.0
        self._visits: dict[int, int] = {}
        self.removed_by_site = np.zeros(world.n_sites)
        self.removed_by_vehicle: dict[int, float] = {}
        self.readings: list[SenseRecord] = []
        self.cleanings: list[CleanRecord] = []
        self._next_evolve = None if evolve_period_s is None else start + evolve_period_s

    @classmethod
    def from_scenario(
        cls, scenario: Scenario, seed: int, *, rho_max: float | None = None, **kw: Any
    ) -> SimWorld:
        """The world of ``scenario`` and ``seed``: the layout the planner draws
        (``draw_layout(sites.count, world_params(scenario), seed)``)."""
        params = world_params(scenario, rho_max)
        world = HazardWorld.draw(scenario.sites.count, params, seed)
        home = GeoPoint(scenario.home.lat, scenario.home.lon, scenario.home.alt)
        return cls(world, home, **kw)

    # ------------------------------------------------------------------ sites
    @property
    def n_sites(self) -> int:
        return self.world.n_sites

    def site_geodetic(self, site: int) -> GeoPoint:
        """The WGS-84 position of ``site`` (on the home's ellipsoid height)."""
        e, n = self.world.positions_km[site]
        return enu_km_to_geodetic(float(e), float(n), self.home)

    def sites_geodetic(self) -> dict[int, GeoPoint]:
        """Every site's position, ``{site id: GeoPoint}``."""
        return {i: self.site_geodetic(i) for i in range(self.n_sites)}

    def site_at(self, lat: float, lon: float) -> int | None:
        """The site nearest (lat, lon) if within ``site_tolerance_m`` horizontally, else None."""
        if not (math.isfinite(lat) and math.isfinite(lon)) or self.n_sites == 0:
            return None
        e, n, _ = pymap3d.geodetic2enu(lat, lon, self.home.alt, self.home.lat, self.home.lon,
                                       self.home.alt)
        d2 = (self._sites_m[:, 0] - float(e)) ** 2 + (self._sites_m[:, 1] - float(n)) ** 2
        best = int(np.argmin(d2))
        return best if d2[best] <= self.site_tolerance_m**2 else None

    # ------------------------------------------------------- sense and clean
    def sense(self, site: int, *, sysid: int = 0, now: float = 0.0) -> SenseRecord:
        """A noisy reading of ``site`` keyed by (site, current round, visit)."""
        visit = self._visits.get(site, 0)
        value = self.world.sense(site, self.round, visit)
        self._visits[site] = visit + 1
        rec = SenseRecord(now, sysid, int(site), self.round, visit, value)
        self.readings.append(rec)
        return rec

    def clean(
        self, site: int, tank_left: float, *, sysid: int = 0, now: float = 0.0,
        planned: float | None = None,
    ) -> CleanOutcome:
        """Apply one cleaning visit (in arrival order) and record it."""
        outcome = self.world.clean(site, tank_left, planned)
        self.removed_by_site[site] += outcome.removed
        self.removed_by_vehicle[sysid] = self.removed_by_vehicle.get(sysid, 0.0) + outcome.removed
        self.cleanings.append(
            CleanRecord(now, sysid, int(site), self.round, float(tank_left), outcome.removed,
                        outcome.hazard_remains)
        )
        return outcome

    # ----------------------------------------------------------------- rounds
    def signal_round(self, new_round: float) -> RoundSignal:
        """The planner says round ``new_round`` begins.

        A higher round evolves the world once per round advanced (normally
        exactly once) and resets the per-round visit counters; the current
        round again is a harmless duplicate; anything else is DENIED.
        """
        if self.evolve_period_s is not None:
            return RoundSignal.DENIED
        if not (isinstance(new_round, int | float) and math.isfinite(new_round)):
            return RoundSignal.DENIED
        if new_round != int(new_round) or new_round < 1 or new_round > 2**24 - 1:
            return RoundSignal.DENIED
        new = int(new_round)
        if new == self.round:
            return RoundSignal.DUPLICATE
        if new < self.round:
            return RoundSignal.DENIED
        while self.round < new:
            self._evolve()
        log.info("world: round %d begins (evolved %d times)", self.round, self.evolutions)
        return RoundSignal.ADVANCED

    def _evolve(self) -> None:
        self.world.evolve()
        self.evolutions += 1
        self.round += 1
        self._visits.clear()

    # continuous-time option, driven like a machine by the runtime
    def next_timer(self) -> float | None:
        return self._next_evolve

    def handle_timer(self, now: float) -> None:
        while self._next_evolve is not None and now >= self._next_evolve:
            self._evolve()
            self._next_evolve += self.evolve_period_s  # type: ignore[operator]

    # ------------------------------------------------------------------ truth
    def truth(self) -> Truth:
        """A snapshot for metrics: hazards, resolved sites, removal totals."""
        return Truth(
            round=self.round,
            hazard=self.world.hazard,
            resolved=self.world.resolved.copy(),
            removed_total=float(self.world.removed_total),
            removed_by_site=self.removed_by_site.copy(),
            removed_by_vehicle=dict(self.removed_by_vehicle),
            all_safe=self.world.all_safe(),
            readings=len(self.readings),
            cleanings=len(self.cleanings),
        )


class WorldComponent:
    """The round-signal MAVLink component: a pure machine like the vehicles.

    HEARTBEAT every ``1/heartbeat_hz`` sim seconds: type MAV_TYPE_GENERIC (0),
    autopilot MAV_AUTOPILOT_INVALID (8), base_mode 0, custom_mode = the current
    round, system_status ACTIVE. COMMAND_LONG (or COMMAND_INT) addressed to
    ``system_id`` (or broadcast 0) with command MAV_CMD_USER_1:

    * param1 = a new round (> current): the world evolves, ACK ACCEPTED;
    * param1 = the current round (a retry): nothing happens, ACK ACCEPTED;
    * param1 lower, not an integer, or continuous mode: ACK DENIED.

    Every ACK carries the world's current round (after the command) in
    ``result_param2``. MAV_CMD_USER_2 with param1 = a vehicle's sysid: the field team
    swaps that vehicle's pack (``swap``, set by the fleet: ACCEPTED once begun or under
    way, DENIED for a vehicle not disarmed at home, UNSUPPORTED without a team). Other
    commands: ACK UNSUPPORTED.
    """

    def __init__(
        self,
        world: SimWorld,
        *,
        system_id: int = WORLD_SYSID,
        component_id: int = 1,
        heartbeat_hz: float = 1.0,
        start: float = 0.0,
    ) -> None:
        if not heartbeat_hz > 0:
            raise SimConfigError("heartbeat_hz must be positive")
        self.world = world
        self.system_id = system_id
        self.component_id = component_id
        self.period = 1.0 / heartbeat_hz
        self._next_hb = float(start)
        self._outbox: list[Any] = []
        self.signals: list[tuple[float, float, RoundSignal]] = []
        self.swap: Callable[[int, float], bool] | None = None  # the field team (SimFleet)

    def receive(self, msg: Any, now: float) -> None:
        """Feed one decoded message. Never raises."""
        try:
            mtype = msg.get_type()
            if mtype not in ("COMMAND_LONG", "COMMAND_INT"):
                return
            if int(msg.target_system) not in (0, self.system_id):
                return
            if int(msg.target_component) not in (0, self.component_id):
                return
            command = int(msg.command)
            if command == ROUND_COMMAND:
                outcome = self.world.signal_round(float(msg.param1))
                self.signals.append((now, float(msg.param1), outcome))
                result = (_M.MAV_RESULT_DENIED if outcome is RoundSignal.DENIED
                          else _M.MAV_RESULT_ACCEPTED)
            elif command == SWAP_COMMAND and self.swap is not None:
                result = (_M.MAV_RESULT_ACCEPTED if self.swap(int(msg.param1), now)
                          else _M.MAV_RESULT_DENIED)
            else:
                result = _M.MAV_RESULT_UNSUPPORTED
            self._outbox.append(
                _M.MAVLink_command_ack_message(
                    command, result, 0, int(self.world.round), msg.get_srcSystem(),
                    msg.get_srcComponent(),
                )
            )
        except Exception:
            log.exception("world component: error handling %r", msg)

    def next_timer(self) -> float | None:
        own = self._next_hb
        world = self.world.next_timer()
        return own if world is None else min(own, world)

    def handle_timer(self, now: float) -> None:
        self.world.handle_timer(now)
        if now >= self._next_hb:
            self._outbox.append(self.heartbeat())
            self._next_hb += self.period
            if self._next_hb <= now:
                self._next_hb = now + self.period

    def heartbeat(self) -> Any:
        return _M.MAVLink_heartbeat_message(
            _M.MAV_TYPE_GENERIC, _M.MAV_AUTOPILOT_INVALID, 0, int(self.world.round),
            _M.MAV_STATE_ACTIVE, 3,
        )

    def drain(self) -> list[Any]:
        out, self._outbox = self._outbox, []
        return out
