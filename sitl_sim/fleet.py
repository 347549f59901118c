"""A scenario's simulated fleet: vehicles + world component on UDP, and the truth API.

:class:`SimFleet` builds from a :class:`hazmodel.scenario.Scenario`:

* ``fleet.uavs`` multicopters, sysids 1..U, flavour ``fleet.uav_flavor``;
  ``fleet.ugvs`` rovers, sysids U+1..U+R, flavour ``fleet.ugv_flavor``
  (``FleetOptions.flavor`` overrides both), homed at the scenario's depot,
  moving at ``uav_speed_mps`` / ``ugv_speed_mps``, UAV range
  ``uav_max_distance_km``, rover tank ``ugv_capacity``;
* the ground truth :class:`~sitl_sim.truth.SimWorld` from the scenario and
  seed (the planner's layout), and the world component (sysid 250);
* each vehicle on ``host:base_port + sysid`` and the world on ``host:base_port``
  (``base_port`` 0: every port OS-chosen);
* ``FleetOptions.gcs``: ground stations that hear the whole fleet on one port each
  (:mod:`sitl_sim.gcs`).

In-process truth for metrics: :meth:`SimFleet.truth` (hazards, resolved,
removed totals), :attr:`SimFleet.world` (readings/cleanings logs).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

from fleet_link.firmware import VehicleKind
from fleet_link.signing import SigningConfig
from hazmodel.battery import failsafe_pct, pack_model
from sitl_sim.clock import ScaledClock, SimClock
from sitl_sim.config import FLAVOR_NAMES, FlavorName, LinkFaults, VehicleConfig, VehicleFaults
from sitl_sim.endpoint import EndpointCounters, EndpointSpec
from sitl_sim.errors import SimConfigError
from sitl_sim.gcs import GcsLink, GcsSpec
from sitl_sim.runtime import SimRuntime
from sitl_sim.truth import WORLD_SYSID, SimWorld, Truth, WorldComponent
from sitl_sim.vehicle import SimVehicle, VehicleEvent

if TYPE_CHECKING:
    from hazmodel.scenario import Scenario

__all__ = ["FleetOptions", "EndpointInfo", "SimFleet", "vehicle_configs"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FleetOptions:
    """How to run a scenario's fleet.

    ``speedup`` is used when no clock is given to :class:`SimFleet`. ``loss``,
    ``latency_s`` and ``jitter_s`` apply to every vehicle's link (both ways)
    unless ``link_faults`` has an entry for its sysid; ``vehicle_faults``
    schedules deaths, silences and battery faults per sysid. ``remote``: every
    node also sends to this fixed address from the start (udpout style). ``gcs``: ground
    stations each given the whole fleet's traffic from one socket, their replies routed
    by target system (:mod:`sitl_sim.gcs`).
    """

    flavor: FlavorName | None = None
    host: str = "127.0.0.1"
    base_port: int = 0
    speedup: float = 1.0
    loss: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0
    seed: int = 0
    rho_max: float | None = None
    position_hz: float = 10.0
    # telemetry rates (sim time) of every vehicle (and, for heartbeat_hz, the world):
    # a rehearsal at a high speedup lowers them so the ground keeps up in real time
    heartbeat_hz: float = 1.0
    status_hz: float = 1.0
    mission_current_hz: float = 1.0
    remote: tuple[str, int] | None = None
    world_sysid: int = WORLD_SYSID
    world_link_faults: bool = False  # apply loss/latency to the world component too
    site_tolerance_m: float = 5.0
    range_policy: Literal["refuse", "rtl"] = "refuse"
    evolve_period_s: float | None = None
    uav_battery_endurance_s: float | None = None
    ugv_battery_endurance_s: float | None = None  # None: 4 h
    battery_swap: bool = True  # fresh packs at home between sorties (VehicleConfig)
    vehicle_faults: Mapping[int, VehicleFaults] = field(default_factory=dict)
    link_faults: Mapping[int, LinkFaults] = field(default_factory=dict)
    # MAVLink 2 signing of every node (fleet_link.signing.SigningConfig; None: unsigned)
    signing: SigningConfig | None = None
    # every vehicle's fence action parameter (PX4's GF_ACTION, ArduPilot's FENCE_ACTION;
    # None: the firmware's default, return)
    fence_action: int | None = None
    gcs: tuple[GcsSpec, ...] = ()

    def __post_init__(self) -> None:
        if self.flavor is not None and self.flavor not in FLAVOR_NAMES:
            raise SimConfigError(f"unknown flavour {self.flavor!r}")
        if not 0 <= self.base_port <= 65535:
            raise SimConfigError(f"base port must be 0..65535, got {self.base_port}")
        if not 0.0 <= self.loss < 1.0:
            raise SimConfigError(f"loss must be in [0, 1), got {self.loss}")
        if not 1 <= self.world_sysid <= 255:
            raise SimConfigError("world_sysid must be 1..255")


@dataclass(frozen=True)
class EndpointInfo:
    """One node of the running fleet and where a ground station connects."""

    sysid: int
    kind: str  # "uav", "ugv" or "world"
    flavor: str | None
    host: str
    port: int

    @property
    def connect(self) -> str:
        """The ground station's connection string (``udpout:HOST:PORT``)."""
        return f"udpout:{self.host}:{self.port}"

    def line(self) -> str:
        """``sysid=1 kind=uav flavor=px4 connect=udpout:127.0.0.1:14541``."""
        flavor = f" flavor={self.flavor}" if self.flavor else ""
        return f"sysid={self.sysid} kind={self.kind}{flavor} connect={self.connect}"


def vehicle_configs(scenario: Scenario, options: FleetOptions | None = None,
                    *, link_time_scale: float = 1.0) -> list[VehicleConfig]:
    """The vehicle configurations of ``scenario`` (UAVs first, then rovers)."""
    opts = options or FleetOptions()
    fl = scenario.fleet
    home = (scenario.home.lat, scenario.home.lon, scenario.home.alt)
    out: list[VehicleConfig] = []
    range_m = fl.uav_max_distance_km * 1000.0
    uav_endurance = opts.uav_battery_endurance_s or (2.0 * range_m / fl.uav_speed_mps + 900.0)
    ugv_endurance = opts.ugv_battery_endurance_s or 4 * 3600.0
    # a scenario's packs (hazmodel/battery.py): their endurance, drained only at work, the
    # failsafe at half the planner's reserve, swapped when the planner asks the team
    uav_pack, ugv_pack = pack_model(scenario, "uav"), pack_model(scenario, "ugv")
    packs = {"battery_failsafe_pct": failsafe_pct(fl.battery_reserve_pct),
             "battery_work_only": True}
    uav_extra = {} if uav_pack is None else packs
    ugv_extra = {} if ugv_pack is None else packs
    uav_endurance = uav_endurance if uav_pack is None else uav_pack.endurance_s
    ugv_endurance = ugv_endurance if ugv_pack is None else ugv_pack.endurance_s
    for i in range(fl.uavs):
        sysid = 1 + i
        out.append(VehicleConfig(
            sysid=sysid, kind=VehicleKind.COPTER, flavor=opts.flavor or fl.uav_flavor, home=home,
            cruise_speed_mps=fl.uav_speed_mps, max_distance_m=range_m,
            range_policy=opts.range_policy, battery_endurance_s=uav_endurance,
            battery_swap_at_home=opts.battery_swap and uav_pack is None,
            position_hz=opts.position_hz, link_time_scale=link_time_scale,
            heartbeat_hz=opts.heartbeat_hz, status_hz=opts.status_hz,
            mission_current_hz=opts.mission_current_hz,
            faults=opts.vehicle_faults.get(sysid, VehicleFaults()), **uav_extra,
            fence_action=opts.fence_action,
        ))
    for j in range(fl.ugvs):
        sysid = 1 + fl.uavs + j
        out.append(VehicleConfig(
            sysid=sysid, kind=VehicleKind.ROVER, flavor=opts.flavor or fl.ugv_flavor, home=home,
            cruise_speed_mps=fl.ugv_speed_mps, tank_capacity=fl.ugv_capacity,
            battery_endurance_s=ugv_endurance, position_hz=opts.position_hz,
            battery_swap_at_home=opts.battery_swap and ugv_pack is None,
            link_time_scale=link_time_scale, heartbeat_hz=opts.heartbeat_hz,
            status_hz=opts.status_hz, mission_current_hz=opts.mission_current_hz,
            faults=opts.vehicle_faults.get(sysid, VehicleFaults()), **ugv_extra,
            fence_action=opts.fence_action,
        ))
    if opts.world_sysid in {c.sysid for c in out}:
        raise SimConfigError(f"world sysid {opts.world_sysid} clashes with a vehicle")
    return out



def telemetry_rates(speedup: float, real_hz: float) -> dict[str, float]:
    """FleetOptions rates (sim Hz) giving at most ``real_hz`` messages of each stream per
    real second, capped at the sim's defaults: at a high speedup the defaults become
    hundreds of datagrams per real second per vehicle, and a ground station that falls
    behind parsing them drops what matters (readings) with the rest."""
    def rate(default: float) -> float:
        return min(default, real_hz / speedup)

    return {"heartbeat_hz": rate(1.0), "position_hz": rate(10.0), "status_hz": rate(1.0),
            "mission_current_hz": rate(1.0)}

class SimFleet:
    """The scenario's vehicles and world on UDP (see the module docstring).

    Use as ``async with SimFleet(scenario, FleetOptions(...)) as fleet: ...``.
    ``clock`` defaults to ``ScaledClock(options.speedup)`` (created at start).
    """

    def __init__(self, scenario: Scenario, options: FleetOptions | None = None,
                 *, clock: SimClock | None = None) -> None:
        self.scenario = scenario
        self.options = options or FleetOptions()
        self._clock = clock
        self.world = SimWorld.from_scenario(
            scenario, self.options.seed, rho_max=self.options.rho_max,
            site_tolerance_m=self.options.site_tolerance_m,
            evolve_period_s=self.options.evolve_period_s,
        )
        self.vehicles: dict[int, SimVehicle] = {}
        self.world_component: WorldComponent | None = None
        self.runtime: SimRuntime | None = None
        self._event_listeners: list[Callable[[int, VehicleEvent], None]] = []

    @property
    def clock(self) -> SimClock:
        if self._clock is None:
            raise SimConfigError("the fleet's clock exists once it is started")
        return self._clock

    async def start(self) -> SimFleet:
        """Build the nodes, bind the sockets and start the clock."""
        opts = self.options
        if self._clock is None:
            self._clock = ScaledClock(opts.speedup)
        clock = self._clock
        t0 = clock.now()
        runtime = SimRuntime(clock, seed=opts.seed, signing=opts.signing)
        default_faults = LinkFaults.symmetric(opts.loss, opts.latency_s, opts.jitter_s)
        base = opts.base_port
        for cfg in vehicle_configs(self.scenario, opts, link_time_scale=clock.scale):
            vehicle = SimVehicle(cfg, self.world, start=t0,
                                 on_event=lambda e, s=cfg.sysid: self._vehicle_event(s, e))
            self.vehicles[cfg.sysid] = vehicle
            spec = EndpointSpec(opts.host, base + cfg.sysid if base else 0, opts.remote)
            runtime.add(vehicle, spec, opts.link_faults.get(cfg.sysid, default_faults))
        self.world_component = WorldComponent(self.world, system_id=opts.world_sysid,
                                              heartbeat_hz=opts.heartbeat_hz, start=t0)
        swap_min = self.scenario.fleet.battery_swap_min
        if swap_min is not None:
            self.world_component.swap = lambda sysid, now: self._swap(sysid, now,
                                                                      swap_min * 60.0)
        runtime.add(self.world_component, EndpointSpec(opts.host, base, opts.remote),
                    default_faults if opts.world_link_faults else LinkFaults())
        for spec in opts.gcs:
            runtime.add_gcs(spec)
        self.runtime = runtime
        await runtime.start()
        for info in self.endpoints():
            log.info("%s", info.line())
        return self

    async def stop(self) -> None:
        """Close every socket. Idempotent."""
        if self.runtime is not None:
            await self.runtime.stop()

    async def __aenter__(self) -> SimFleet:
        return await self.start()

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    # ------------------------------------------------------------- queries
    def _rt(self) -> SimRuntime:
        if self.runtime is None:
            raise SimConfigError("the fleet is not started")
        return self.runtime

    def endpoints(self) -> list[EndpointInfo]:
        """Vehicles in sysid order, then the world component."""
        rt = self._rt()
        out = []
        for sysid, v in sorted(self.vehicles.items()):
            host, port = rt.address(sysid)
            kind = "uav" if v.kind is VehicleKind.COPTER else "ugv"
            out.append(EndpointInfo(sysid, kind, v.flavor_name, host, port))
        host, port = rt.address(self.options.world_sysid)
        out.append(EndpointInfo(self.options.world_sysid, "world", None, host, port))
        return out

    def address(self, sysid: int) -> tuple[str, int]:
        return self._rt().address(sysid)

    def gcs_links(self) -> list[GcsLink]:
        """The ground stations' sockets (``FleetOptions.gcs``), with their counters."""
        return self._rt().gcs_links()

    def connect(self, sysid: int) -> str:
        """``udpout:HOST:PORT`` of node ``sysid``."""
        host, port = self.address(sysid)
        return f"udpout:{host}:{port}"

    def counters(self, sysid: int) -> EndpointCounters:
        return self._rt().counters(sysid)

    def truth(self) -> Truth:
        """The ground truth now (hazards, resolved, removed totals, round)."""
        return self.world.truth()

    # -------------------------------------------------------------- control
    def kill(self, sysid: int) -> None:
        """Vehicle ``sysid`` dies now: silent for good, frozen in place."""
        self.vehicles[sysid].kill(self.clock.now())
        self._rt().poke(sysid)

    def fail_battery(self, sysid: int) -> None:
        """Vehicle ``sysid``'s battery fails now: below the failsafe level, home it goes."""
        self.vehicles[sysid].fail_battery(self.clock.now())
        self._rt().poke(sysid)

    def _swap(self, sysid: int, now: float, after_s: float) -> bool:
        """The field team swaps vehicle ``sysid``'s pack (the world's swap command)."""
        vehicle = self.vehicles.get(sysid)
        if vehicle is None or not vehicle.swap_pack(now, after_s):
            return False
        self._rt().poke(sysid)
        return True

    def push(self, sysid: int, east_m: float, north_m: float) -> None:
        """Vehicle ``sysid`` is displaced now (a gust, a bad fix): outside its geofence, it
        breaches it and takes its firmware's fence action."""
        self.vehicles[sysid].push(self.clock.now(), east_m, north_m)
        self._rt().poke(sysid)

    def on_vehicle_event(self, listener: Callable[[int, VehicleEvent], None]) -> None:
        """Call ``listener(sysid, event)`` with every vehicle's events from now on."""
        self._event_listeners.append(listener)

    def _vehicle_event(self, sysid: int, event: VehicleEvent) -> None:
        for listener in self._event_listeners:
            listener(sysid, event)

    def set_link_faults(self, sysid: int, faults: LinkFaults) -> None:
        self._rt().set_faults(sysid, faults)
