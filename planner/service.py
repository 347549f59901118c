"""The planner service: the round engine over MAVLink, the mission's state on the Zenoh bus.

One :class:`PlannerService` runs a mission round by round (Algorithm 2) against
vehicles reached through :mod:`fleet_link` links, calling exactly the pure
:class:`~planner.core.RoundPlanner` the headless engine calls:

1. plan sensing for the UAVs still alive (PyVRP in an executor, off the loop);
2. each UAV route becomes a mission (:func:`fleet_link.routes.route_to_mission`,
   the vehicle's firmware flavour from its HEARTBEAT), uploaded and verified,
   then every UAV is armed and started (bounded concurrency);
3. readings are attributed as they arrive (:class:`fleet_link.readings.ReadingCollector`)
   until each UAV's mission finishes or its deadline passes; a vehicle lost
   (link-loss event) or timed out is dropped from the round, its unvisited sites
   are unobserved, and the next round plans without it (it is taken back when it
   heartbeats again, or, after a time-out, once it sat out one round);
4. the readings, in plan order, update the belief; the belief goes on the bus;
5. cleaning is planned for the live rovers; *all* rover missions are uploaded
   first, every rover is armed, and then all are started together, so that
   rovers sharing a site arrive in the order the headless engine assumes;
6. cleaning reports become :class:`~planner.beliefs.CleanReport` (the planned
   load from the plan for that vehicle's visit), assembled in the headless
   engine's visit order, and update the belief;
7. the round closes; with a simulator world component the world is told to step
   (round signal ``t + 1``) if the mission goes on.

Every wait has a deadline (link seconds). Flight deadlines come from the route
length and the cruise speed, plus dwells, climb and descent and a margin, in
vehicle seconds, divided by ``ServiceConfig.time_scale`` (the SITL speedup: sim
seconds per link second; 1 for real vehicles).

The round logic that needs no I/O is in pure functions (:func:`site_positions`,
:func:`assign_roles`, :func:`flight_deadline_s`, :func:`readings_in_plan_order`,
:func:`reports_in_visit_order`, :func:`final_mae_belief`) so it is tested alone.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Awaitable, Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from fleet_link.client import ArmedState, ClientConfig, VehicleClient, run_machine
from fleet_link.commands import CommandTransaction, MissionEvent
from fleet_link.errors import FleetLinkError
from fleet_link.firmware import VehicleKind
from fleet_link.geo import GeoPoint, sites_from_local_km
from fleet_link.link import MavlinkLink, Subscription
from fleet_link.readings import AttributedReading, ReadingCollector, ReadingKind
from fleet_link.registry import (
    ComponentKind,
    RegistryEvent,
    VehicleInfo,
    VehicleLost,
    VehicleReturned,
)
from fleet_link.routes import RouteConfig, RouteMission, route_to_mission
from fleet_link.status import StatusTextAssembler
from planner.beliefs import CleanReport, Reading
from planner.bus import BusError, PlannerBus
from planner.core import CleaningVisit, RoundPlanner
from planner.errors import PlannerError
from planner.layout import draw_positions, layout_generator
from planner.routing import Plan
from planner.scenario import Scenario
from planner.strategies import make_strategy

log = logging.getLogger(__name__)

__all__ = [
    "ROUND_COMMAND",
    "WORLD_SYSID",
    "ServiceConfig",
    "ServiceCounters",
    "ServiceError",
    "Role",
    "FlightOutcome",
    "RoundRecord",
    "MissionOutcome",
    "PlannerService",
    "site_positions",
    "assign_roles",
    "flight_deadline_s",
    "readings_in_plan_order",
    "reports_in_visit_order",
    "final_mae_belief",
]

#: COMMAND_LONG of the simulator's round signal (MAV_CMD_USER_1, param1 = new round).
ROUND_COMMAND = 31010
#: default system id of the simulator's world component
WORLD_SYSID = 250
_AUTOPILOT_INVALID = 8
#: ``hazfleet rehearse``'s default speedup (sim seconds per real second): scenario 1
#: (UAV 10 m/s, rover 2 m/s, 1 km square, ~1300 sim s per round) in about a minute here
REHEARSAL_SPEEDUP = 200.0


class ServiceError(PlannerError):
    """The service cannot go on (no vehicles, the world does not step, ...); one line."""


# ----------------------------------------------------------------------------- pure parts


def site_positions(scenario: Scenario, seed: int) -> np.ndarray:
    """The scenario's seeded site layout (km east/north of the depot), shape (n, 2).

    The same draw as the simulator's ``sitl_sim.world.draw_layout``
    (:mod:`planner.layout`), so ``hazfleet run`` against ``hazfleet sim`` and the
    headless engine agree on where every site is.
    """
    return draw_positions(layout_generator(seed), scenario.sites.count,
                          scenario.sites.half_width_km)


@dataclass(frozen=True)
class Role:
    """A fleet role (``uav1``, ``ugv2``...) bound to one vehicle."""

    name: str
    sysid: int
    kind: Literal["uav", "ugv"]


def assign_roles(infos: Iterable[VehicleInfo]) -> list[Role]:
    """Multicopters become ``uav1..`` and rovers ``ugv1..``, each by sysid order.

    Other components (ground stations, the simulator's world, generic autopilots
    whose kind is unknown) get no role.
    """
    seen: dict[int, VehicleInfo] = {}
    for info in infos:
        seen.setdefault(info.sysid, info)
    uavs = sorted(s for s, i in seen.items() if i.kind is ComponentKind.MULTICOPTER)
    ugvs = sorted(s for s, i in seen.items() if i.kind is ComponentKind.ROVER)
    return ([Role(f"uav{k + 1}", s, "uav") for k, s in enumerate(uavs)]
            + [Role(f"ugv{k + 1}", s, "ugv") for k, s in enumerate(ugvs)])


def flight_deadline_s(
    scenario: Scenario, kind: Literal["uav", "ugv"], distance_km: float, n_sites: int,
    *, factor: float = 1.5, slack_s: float = 60.0,
) -> float:
    """How long (vehicle seconds) a flight of ``distance_km`` through ``n_sites`` may take.

    Travel at the cruise speed, the dwell at every site, and for a UAV the climb
    to and descent from the survey altitude (at 1 m/s, conservatively), times
    ``factor``, plus ``slack_s``.
    """
    fl = scenario.fleet
    if kind == "uav":
        nominal = (distance_km * 1000.0 / fl.uav_speed_mps + n_sites * fl.sensing_dwell_s
                   + 2.0 * fl.survey_altitude_m)
    else:
        nominal = distance_km * 1000.0 / fl.ugv_speed_mps + n_sites * fl.cleaning_dwell_s
    return nominal * factor + slack_s


def readings_in_plan_order(plan: Plan, values: Mapping[tuple[str, int], float],
                           round_index: int) -> list[Reading]:
    """The readings received, ordered as the headless engine lists them (route by route)."""
    return [Reading(site, float(values[(route.vehicle, site)]), round_index)
            for route in plan.routes for site in route.sites if (route.vehicle, site) in values]


def reports_in_visit_order(visits: Sequence[CleaningVisit],
                           remains: Mapping[tuple[str, int], bool],
                           round_index: int) -> list[CleanReport]:
    """Cleaning reports in the headless engine's visit order, each with its planned load.

    ``visits`` is :meth:`RoundPlanner.cleaning_visits` of the plan; a visit
    without a report (lost, or the rover dropped) has no CleanReport.
    """
    return [CleanReport(v.site, v.planned, bool(remains[(v.vehicle, v.site)]), round_index)
            for v in visits if (v.vehicle, v.site) in remains]


def final_mae_belief(mu_before: np.ndarray, mu_after: np.ndarray,
                     reports: Iterable[CleanReport]) -> np.ndarray:
    """The final-MAE belief of planner/headless.py: sites reported clean count without the report."""
    planned = np.zeros(len(mu_before))
    clean_now = np.zeros(len(mu_before), dtype=bool)
    for rep in reports:
        planned[rep.site] += rep.planned
        clean_now[rep.site] |= not rep.hazard_remains
    return np.where(clean_now, np.maximum(mu_before - planned, 0.0), mu_after)


# ----------------------------------------------------------------------------- config and records


@dataclass(frozen=True)
class ServiceConfig:
    """How the service runs a mission.

    ``time_scale``: vehicle (sim) seconds per link second -- the SITL speedup,
    1 for real vehicles; flight deadlines are divided by it.
    ``deadline_factor``/``deadline_slack_s`` (vehicle seconds) widen each
    flight's nominal duration; ``protocol_slack_s`` (link seconds) is added for
    uploads and commands. ``upload_attempts``/``command_attempts`` are the
    service's own attempts around fleet_link's (which retry inside).
    ``world_sysid``: the simulator world component to step (None: no round signal).
    ``abort_grace_s`` (link seconds): after a flying vehicle disarms before its
    mission finished (a failsafe brought it home, or it landed), how long the
    flight waits for its last readings before it ends as ``aborted`` instead of
    waiting out its deadline.
    ``max_rounds``: None means the scenario's ``run.max_rounds``.
    """

    strategy: str = "bucb"
    seed: int = 0
    time_scale: float = 1.0
    deadline_factor: float = 1.5
    deadline_slack_s: float = 60.0
    protocol_slack_s: float = 10.0
    max_concurrency: int = 8
    upload_attempts: int = 3
    command_attempts: int = 3
    world_sysid: int | None = None
    world_required: bool = True  # False: step the world only if it is there (hazfleet run)
    discovery_timeout_s: float = 10.0
    state_period_s: float = 0.5
    timed_out_rest_rounds: int = 1
    abort_grace_s: float = 2.0
    max_rounds: int | None = None
    client: ClientConfig = field(default_factory=ClientConfig)

    def __post_init__(self) -> None:
        if not (self.time_scale >= 1.0 or math.isclose(self.time_scale, 1.0)) or \
                not math.isfinite(self.time_scale):
            raise ServiceError(f"time_scale must be >= 1 (got {self.time_scale})")
        if self.max_concurrency < 1 or self.upload_attempts < 1 or self.command_attempts < 1:
            raise ServiceError("max_concurrency and the attempt counts must be >= 1")
        if self.deadline_factor < 1.0 or self.deadline_slack_s < 0 or self.protocol_slack_s < 0:
            raise ServiceError("deadline_factor must be >= 1 and the slacks >= 0")
        if not (math.isfinite(self.abort_grace_s) and self.abort_grace_s >= 0):
            raise ServiceError(f"abort_grace_s must be >= 0 (got {self.abort_grace_s})")


@dataclass
class ServiceCounters:
    """What went wrong (and was survived) over the whole mission."""

    retries: int = 0  # protocol resends (mission transfers, commands) + the service's own re-attempts
    readings_received: int = 0
    readings_lost: int = 0  # a site the UAV passed without its reading reaching us
    readings_unobserved: int = 0  # sites of a dropped UAV it never reached
    readings_dropped: int = 0  # readings the collector refused (duplicates, unknown mission, ...)
    reports_received: int = 0
    reports_lost: int = 0
    vehicles_lost: int = 0
    vehicles_returned: int = 0
    vehicles_timed_out: int = 0
    vehicles_aborted: int = 0  # disarmed before finishing (e.g. a battery failsafe)
    upload_failures: int = 0
    start_failures: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class FleetSlot:
    """One role's vehicle: its client and what the service knows of it."""

    role: Role
    link: MavlinkLink
    client: VehicleClient
    alive: bool = True
    rest_until_round: int = 0  # a timed-out vehicle sits out rounds < this
    status: str = "idle"
    task: str = ""
    round: int | None = None
    reached: int = 0
    total: int = 0

    @property
    def name(self) -> str:
        return self.role.name


@dataclass(frozen=True)
class FlightOutcome:
    """How one vehicle's flight of one round ended."""

    vehicle: str
    status: Literal["finished", "lost", "timeout", "aborted", "upload_failed", "start_failed",
                    "skipped"]
    sites: tuple[int, ...]
    received: tuple[int, ...]  # sites with a reading / report, in arrival order
    values: Mapping[int, float]  # site -> reading value (sensing) / 1.0 hazard remains (cleaning)
    arrivals: Mapping[int, float]  # site -> link time the reading arrived
    retries: int
    deadline_s: float
    elapsed_s: float


@dataclass(frozen=True)
class RoundRecord:
    """What one round did (the service's side; truth-based columns are the rehearsal's)."""

    round: int
    sensing_plan: Plan
    cleaning_plan: Plan
    readings: tuple[Reading, ...]
    reports: tuple[CleanReport, ...]
    sensing: tuple[FlightOutcome, ...]
    cleaning: tuple[FlightOutcome, ...]
    mu_before_reports: np.ndarray
    mu_after: np.ndarray
    mean_variance: float
    sites_resolved_belief: int
    timings: Mapping[str, float]  # link seconds: sensing_solve, cleaning_solve, protocol, travel...
    last_reading_to_belief_s: float | None  # arrival of the round's last reading -> belief on the bus
    reading_to_belief_s: tuple[float, ...]  # every reading's arrival -> belief on the bus
    sensing_closed_at: float = 0.0  # link clock: the last UAV flight ended (finished/dropped)
    belief_published_at: float = 0.0  # link clock: the post-sensing belief was put on the bus


@dataclass(frozen=True)
class MissionOutcome:
    """The mission's end: rounds, why it stopped, counters."""

    rounds: tuple[RoundRecord, ...]
    finished: bool  # the stop condition held (else T was reached)
    termination_round: int
    counters: Mapping[str, int]


# ----------------------------------------------------------------------------- flights


class _Flight:
    """One vehicle's mission in one phase of one round (state shared with callbacks)."""

    def __init__(self, slot: FleetSlot, phase: Literal["sensing", "cleaning"], round_index: int,
                 sites: tuple[int, ...]) -> None:
        self.slot = slot
        self.phase = phase
        self.round = round_index
        self.sites = sites
        self.mission: RouteMission | None = None
        self.values: dict[int, float] = {}  # site -> reading value (sensing) / remains (cleaning)
        self.arrivals: dict[int, float] = {}  # site -> link time of arrival
        self.order: list[int] = []
        self.retries = 0
        self.started = False
        self.abort_pending = False  # disarmed after the start: the flight ends soon
        self.ran = False  # a reached event of this mission was seen
        self.saw_finish = False
        self.max_reached_seq = -1
        self.done: asyncio.Future[str] | None = None
        self.deadline_s = 0.0
        self.t0 = 0.0
        self.listener: Subscription | None = None

    def finish(self, status: str) -> None:
        if self.done is not None and not self.done.done():
            self.done.set_result(status)


# ----------------------------------------------------------------------------- the service


class PlannerService:
    """Runs one mission over MAVLink (see the module docstring).

    Args:
        scenario: the scenario (fleet speeds, dwells, home, T).
        positions_km: the site layout (:func:`site_positions` of the scenario and seed).
        links: open :class:`~fleet_link.link.MavlinkLink` objects (one per
            ``--connect`` URL; a SimFleet has one per vehicle and one for the world).
        config: :class:`ServiceConfig`.
        bus: an open :class:`~planner.bus.PlannerBus`, or None (no publishing).
        is_finished: the stop rule, called after each round's cleaning; default:
            every site resolved in the belief.
        truth: the true hazards now, for strategies that use them (rehearsal only).
        now: the link clock (monotonic seconds; the links' clock).
    """

    def __init__(
        self,
        scenario: Scenario,
        positions_km: np.ndarray,
        links: Sequence[MavlinkLink],
        config: ServiceConfig | None = None,
        *,
        bus: PlannerBus | None = None,
        is_finished: Callable[[RoundRecord], bool] | None = None,
        truth: Callable[[], np.ndarray] | None = None,
        now: Callable[[], float] = time.monotonic,
    ) -> None:
        self.scenario = scenario
        self.config = config or ServiceConfig()
        self.positions_km = np.asarray(positions_km, dtype=float)
        if self.positions_km.shape != (scenario.sites.count, 2):
            raise ServiceError(f"{scenario.name}: {scenario.sites.count} sites expected, "
                               f"the layout has shape {self.positions_km.shape}")
        self.links = list(links)
        self.bus = bus
        self._is_finished = is_finished
        self._truth = truth
        self.now = now
        home = scenario.home
        self.home = GeoPoint(home.lat, home.lon, home.alt)
        self.sites = sites_from_local_km(
            {i: (float(e), float(n)) for i, (e, n) in enumerate(self.positions_km)}, self.home)
        fl = scenario.fleet
        self.route_config = RouteConfig(survey_alt_m=fl.survey_altitude_m,
                                        sensing_dwell_s=fl.sensing_dwell_s,
                                        cleaning_dwell_s=fl.cleaning_dwell_s)
        self.collector = ReadingCollector()
        self.counters = ServiceCounters()
        self.slots: dict[str, FleetSlot] = {}
        self._by_sysid: dict[int, FleetSlot] = {}
        self._flights: dict[int, _Flight] = {}
        self._subs: list[Subscription] = []
        self._sem = asyncio.Semaphore(self.config.max_concurrency)
        self.planner: RoundPlanner | None = None
        self.round = 0
        self.records: list[RoundRecord] = []
        self._listeners: list[Callable[[str, dict[str, Any]], None]] = []
        self._world: tuple[MavlinkLink, int] | None = None
        self._state_task: asyncio.Task | None = None
        self._dropped_seen = 0
        self._status_texts: dict[int, StatusTextAssembler] = {}
        self._said: set[tuple[int, int, str]] = set()  # (round, sysid, text) already published
        self._closed = False

    # -------------------------------------------------------------- listeners (tests, tools)

    def add_listener(self, callback: Callable[[str, dict[str, Any]], None]) -> None:
        """``callback(kind, info)`` on ``round_started``, ``reading``, ``report``,
        ``vehicle_lost``, ``vehicle_returned``, ``round_closed`` (on the loop; must not block)."""
        self._listeners.append(callback)

    def _notify(self, kind: str, **info: Any) -> None:
        for cb in list(self._listeners):
            try:
                cb(kind, info)
            except Exception:
                log.exception("service listener failed on %s", kind)

    # -------------------------------------------------------------- bus (never fatal)

    def _pub(self, method: str, *args: Any, **kw: Any) -> None:
        if self.bus is None:
            return
        try:
            getattr(self.bus, method)(*args, **kw)
        except BusError as error:
            log.warning("bus %s failed: %s", method, error)

    def _event(self, kind: str, message: str, *, level: str = "info",
               vehicle: str | None = None) -> None:
        log.log(logging.WARNING if level in ("warning", "error") else logging.INFO,
                "round %d: %s%s", self.round, f"{vehicle}: " if vehicle else "", message)
        self._pub("publish_event", kind, message[:500], level=level, vehicle=vehicle,
                  round_index=self.round or None)

    def _publish_vehicle(self, slot: FleetSlot) -> None:
        pos = slot.client.position
        bat = slot.client.battery
        battery = None
        if bat is not None and bat.remaining_pct is not None:
            battery = float(min(100, max(0, bat.remaining_pct)))
        reached = min(slot.reached, slot.total)
        self._pub("publish_vehicle", slot.name, sysid=slot.role.sysid, kind=slot.role.kind,
                  status=slot.status, flavor=slot.client.flavor.name, task=slot.task,
                  round_index=slot.round, reached=reached, total=slot.total,
                  lat=None if pos is None else pos.lat, lon=None if pos is None else pos.lon,
                  battery=battery)

    def _set_status(self, slot: FleetSlot, status: str, task: str | None = None) -> None:
        slot.status = status
        if task is not None:
            slot.task = task
        self._publish_vehicle(slot)

    async def _state_loop(self) -> None:
        while True:
            await asyncio.sleep(self.config.state_period_s)
            for slot in self.slots.values():
                self._publish_vehicle(slot)

    def _publish_belief(self, round_index: int) -> float:
        assert self.planner is not None
        b = self.planner.belief
        self._pub("publish_belief", round_index, b.mu, np.sqrt(np.maximum(b.var, 0.0)),
                  b.resolved)
        return self.now()

    # -------------------------------------------------------------- discovery

    async def discover(self, *, uavs: int | None = None, ugvs: int | None = None) -> list[Role]:
        """Wait (up to ``discovery_timeout_s``) for the fleet's vehicles; assign roles.

        Waits until ``uavs`` multicopters and ``ugvs`` rovers (default: the
        scenario's counts) heartbeat, and the world component if configured;
        then proceeds with what was found. Raises :class:`ServiceError` when no
        UAV or no rover (or no world, when one is configured) was found.
        """
        want_uav = self.scenario.fleet.uavs if uavs is None else uavs
        want_ugv = self.scenario.fleet.ugvs if ugvs is None else ugvs
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.config.discovery_timeout_s

        def infos() -> list[tuple[MavlinkLink, VehicleInfo]]:
            return [(link, i) for link in self.links for i in link.registry.vehicles()]

        while True:
            found = infos()
            roles = assign_roles(i for _, i in found)
            n_uav = sum(r.kind == "uav" for r in roles)
            n_ugv = len(roles) - n_uav
            world_ok = (self.config.world_sysid is None or not self.config.world_required
                        or self._find_world() is not None)
            if (n_uav >= want_uav and n_ugv >= want_ugv and world_ok) or loop.time() >= deadline:
                break
            await asyncio.sleep(0.05)
        if not n_uav or not n_ugv:
            raise ServiceError(f"found {n_uav} UAV(s) and {n_ugv} rover(s) within "
                               f"{self.config.discovery_timeout_s:g} s; need at least one of each")
        if (self.config.world_sysid is not None and self._find_world() is None
                and self.config.world_required):
            raise ServiceError(f"no simulator world component (sysid {self.config.world_sysid}) "
                               "heartbeats")
        link_of = {i.sysid: link for link, i in found}
        for role in roles:
            link = link_of[role.sysid]
            client = VehicleClient(link, role.sysid, config=self.config.client)
            self.slots[role.name] = FleetSlot(role, link, client)
            self._by_sysid[role.sysid] = self.slots[role.name]
        for link in self.links:
            self._subs.append(link.subscribe(None, self._on_message))
            self._subs.append(link.add_event_listener(self._on_registry_event))
        for slot in self.slots.values():
            self._pub("link_alive", slot.name)
            self._set_status(slot, "idle", "waiting for round 1")
        self.planner = RoundPlanner(
            self.positions_km, self.scenario, make_strategy(self.config.strategy),
            self.config.seed, uavs=[r.name for r in roles if r.kind == "uav"],
            ugvs=[r.name for r in roles if r.kind == "ugv"])
        log.info("fleet: %s", ", ".join(f"{r.name}=sysid {r.sysid}" for r in roles))
        return roles

    def _find_world(self) -> tuple[MavlinkLink, int] | None:
        sysid = self.config.world_sysid
        if sysid is None:
            return None
        for link in self.links:
            info = link.registry.get(sysid, 1)
            if info is not None and info.autopilot == _AUTOPILOT_INVALID and not info.lost:
                self._world = (link, sysid)
                return self._world
        return None

    # -------------------------------------------------------------- link callbacks

    def _on_message(self, msg: Any, _peer: Any) -> None:
        kind = msg.get_type()
        if kind == "STATUSTEXT":
            self._on_status_text(msg)
            return
        if kind != "DEBUG_FLOAT_ARRAY":
            return
        got = self.collector.accept_message(msg)
        dropped = self.collector.counters.dropped
        if dropped > self._dropped_seen:
            self.counters.readings_dropped += dropped - self._dropped_seen
            self._dropped_seen = dropped
        if got is not None:
            self._on_reading(got)

    def _on_status_text(self, msg: Any) -> None:
        """A fleet vehicle's STATUSTEXT of severity WARNING or worse becomes a ``vehicle_says``
        event (once per vehicle, text and round: autopilots repeat their warnings)."""
        slot = self._by_sysid.get(msg.get_srcSystem())
        if slot is None:
            return
        assembler = self._status_texts.setdefault(slot.role.sysid, StatusTextAssembler())
        line = assembler.receive(msg)
        if line is None or not line.is_warning or not line.text:
            return
        if any(r != self.round for r, _, _ in self._said):
            self._said = {k for k in self._said if k[0] == self.round}  # only this round's
        key = (self.round, slot.role.sysid, line.text)
        if key in self._said:
            return
        self._said.add(key)
        self._event("vehicle_says", line.text, level="error" if line.is_error else "warning",
                    vehicle=slot.name)

    def _on_reading(self, got: AttributedReading) -> None:
        flight = self._flights.get(got.sysid)
        expected = ReadingKind.HAZARD if flight is not None and flight.phase == "sensing" \
            else ReadingKind.CLEANING
        if (flight is None or flight.mission is None or got.reading.kind != expected
                or got.reading.mission_id != flight.mission.mission_id
                or got.site_id in flight.values):
            self.counters.readings_dropped += 1
            log.debug("reading from sysid %d not for its current flight: %s", got.sysid, got)
            return
        site = got.site_id
        flight.values[site] = got.reading.value
        flight.arrivals[site] = self.now()
        flight.order.append(site)
        if flight.saw_finish:
            flight.finish("finished")
        kind = "reading" if flight.phase == "sensing" else "report"
        self._notify(kind, round=flight.round, vehicle=flight.slot.name, site=site,
                     value=got.reading.value)

    def _on_registry_event(self, event: RegistryEvent) -> None:
        if isinstance(event, VehicleLost):
            slot = self._by_sysid.get(event.info.sysid)
            if slot is None or not slot.alive:
                return
            slot.alive = False
            self.counters.vehicles_lost += 1
            self._pub("link_lost", slot.name)
            self._set_status(slot, "lost", f"no heartbeat for {event.silent_for:.1f} s")
            self._event("vehicle_lost", f"no heartbeat for {event.silent_for:.1f} s; dropped "
                        "from the round", level="warning", vehicle=slot.name)
            flight = self._flights.get(slot.role.sysid)
            if flight is not None:
                flight.finish("lost")
            self._notify("vehicle_lost", round=self.round, vehicle=slot.name)
        elif isinstance(event, VehicleReturned):
            slot = self._by_sysid.get(event.info.sysid)
            if slot is None or slot.alive:
                return
            slot.alive = True
            self.counters.vehicles_returned += 1
            self._pub("link_alive", slot.name)
            self._set_status(slot, "idle", "back; planned from the next round")
            self._event("vehicle_returned", "heartbeats again; planned from the next round",
                        vehicle=slot.name)
            self._notify("vehicle_returned", round=self.round, vehicle=slot.name)

    def _on_progress(self, flight: _Flight, event: Any) -> None:
        # Events count from the upload on (set_count reset the tracker). A "reached"
        # event or a reading proves the new mission runs: only then is "finished"
        # believed (a stale COMPLETE of the previous mission is not). The start
        # command's ACK may be lost while the vehicle already flies, so the flight
        # can finish before start() returns: see _start.
        if isinstance(event, ArmedState):
            # a state, not a transition: at a high speedup a whole short flight can fit
            # between two heartbeats, so "disarmed after the start" is what counts
            if not event.armed and flight.started and not flight.abort_pending:
                flight.abort_pending = True
                asyncio.get_running_loop().call_later(
                    self.config.abort_grace_s, self._on_disarmed_in_flight, flight)
            return
        if not isinstance(event, MissionEvent):
            return
        slot = flight.slot
        if event.kind == "reached":
            flight.max_reached_seq = max(flight.max_reached_seq, event.seq)
            flight.ran = True
            slot.reached = len(slot.client.progress.reached)
        elif event.kind == "finished":
            flight.saw_finish = True
        if flight.saw_finish and (flight.ran or bool(flight.values)):
            slot.reached = slot.total
            flight.finish("finished")

    def _on_disarmed_in_flight(self, flight: _Flight) -> None:
        """A heartbeat said disarmed ``abort_grace_s`` ago, after the start, and the flight has
        not ended. If the latest heartbeat still says disarmed, it ends now: ``finished`` if
        every site's reading or report is in (the finish event was lost), else ``aborted``.
        (Armed again means that heartbeat was a stale one, overtaken on the link.)"""
        flight.abort_pending = False
        if flight.done is None or flight.done.done():
            return
        info = flight.slot.client.info
        if info is None or info.armed:
            return
        if all(site in flight.values for site in flight.sites):
            flight.slot.reached = flight.slot.total
            flight.finish("finished")
        else:
            flight.finish("aborted")

    # -------------------------------------------------------------- helpers

    def available(self, kind: Literal["uav", "ugv"], round_index: int) -> list[str]:
        """Names of the vehicles of ``kind`` the round plans for (alive and not resting)."""
        return [s.name for s in self.slots.values()
                if s.role.kind == kind and s.alive and s.rest_until_round <= round_index]

    async def _solve(self, fn: Callable[[], Plan]) -> tuple[Plan, float]:
        loop = asyncio.get_running_loop()
        t0 = self.now()
        plan = await loop.run_in_executor(None, fn)
        return plan, self.now() - t0

    async def _bounded(self, coro: Awaitable[Any]) -> Any:
        async with self._sem:
            return await coro

    def _truth_now(self) -> np.ndarray | None:
        assert self.planner is not None
        if not self.planner.strategy.uses_truth:
            return None
        if self._truth is None:
            raise ServiceError(f"strategy {self.planner.strategy.name} needs the true hazards, "
                               "which only a rehearsal has")
        return self._truth()

    # -------------------------------------------------------------- one flight's steps

    async def _upload(self, flight: _Flight) -> bool:
        slot = flight.slot
        kind = VehicleKind.COPTER if slot.role.kind == "uav" else VehicleKind.ROVER
        self._set_status(slot, "uploading", f"{flight.phase} round {flight.round}: uploading")
        try:
            flight.mission = route_to_mission(flight.sites, self.sites, self.home, kind,
                                              config=self.route_config, flavor=slot.client.flavor)
        except FleetLinkError as error:
            self._event("upload_failed", f"cannot build the mission: {error}", level="error",
                        vehicle=slot.name)
            return False
        for attempt in range(self.config.upload_attempts):
            if not slot.alive:
                return False
            if attempt:
                flight.retries += 1
            try:
                res = await self._bounded(slot.client.upload_route(
                    flight.mission, collector=self.collector, verify=True))
            except FleetLinkError as error:
                log.info("%s: upload raised %s", slot.name, error)
                continue
            flight.retries += _result_retries(res)
            if res.ok:
                slot.total = len(flight.mission.upload_items)
                slot.reached = 0
                return True
            log.info("%s: upload attempt %d failed: %s", slot.name, attempt + 1, res.error)
        self.counters.upload_failures += 1
        self._event("upload_failed", f"mission upload failed after "
                    f"{self.config.upload_attempts} attempts", level="warning", vehicle=slot.name)
        return False

    async def _command(self, flight: _Flight, what: str,
                       op: Callable[[], Awaitable[Any]]) -> bool:
        slot = flight.slot
        for attempt in range(self.config.command_attempts):
            if not slot.alive:
                return False
            if attempt:
                flight.retries += 1
            try:
                res = await self._bounded(op())
            except FleetLinkError as error:
                log.info("%s: %s raised %s", slot.name, what, error)
                continue
            flight.retries += _result_retries(res)
            if res.ok:
                return True
            log.info("%s: %s attempt %d failed: %s", slot.name, what, attempt + 1, res.error)
        return False

    async def _arm(self, flight: _Flight) -> bool:
        slot = flight.slot
        flight.listener = slot.client.add_listener(lambda ev: self._on_progress(flight, ev))
        self._set_status(slot, "arming", f"{flight.phase} round {flight.round}: arming")
        return await self._command(flight, "arm", slot.client.arm)

    async def _start(self, flight: _Flight) -> bool:
        slot = flight.slot
        ok = await self._command(flight, "start",
                                 lambda: slot.client.start_mission(arm_first=False))
        if not ok and (flight.ran or flight.values):
            ok = True  # every ACK was lost, but the vehicle reports progress: it flies
        if ok:
            flight.started = True
            flight.t0 = self.now()
            self._set_status(slot, "active", f"{flight.phase} round {flight.round}: "
                             f"{len(flight.sites)} site(s)")
        return ok

    async def _wait(self, flight: _Flight) -> str:
        assert flight.done is not None
        try:
            return await asyncio.wait_for(asyncio.shield(flight.done), flight.deadline_s)
        except TimeoutError:
            return "timeout"

    # -------------------------------------------------------------- a phase

    async def _fly_phase(self, phase: Literal["sensing", "cleaning"], plan: Plan,
                         timings: dict[str, float]) -> dict[str, FlightOutcome]:
        """Fly every route of ``plan``: upload all, arm all, start all, wait for all."""
        loop = asyncio.get_running_loop()
        kind: Literal["uav", "ugv"] = "uav" if phase == "sensing" else "ugv"
        flights: list[_Flight] = []
        outcomes: dict[str, FlightOutcome] = {}
        for route in plan.routes:
            slot = self.slots[route.vehicle]
            if not route.sites:
                outcomes[route.vehicle] = FlightOutcome(route.vehicle, "skipped", (), (), {}, {},
                                                        0, 0.0, 0.0)
                self._set_status(slot, "idle", f"{phase} round {self.round}: nothing to do")
                continue
            flight = _Flight(slot, phase, self.round, tuple(route.sites))
            flight.done = loop.create_future()
            vehicle_s = flight_deadline_s(self.scenario, kind, route.distance_km,
                                          len(route.sites), factor=self.config.deadline_factor,
                                          slack_s=self.config.deadline_slack_s)
            flight.deadline_s = vehicle_s / self.config.time_scale + self.config.protocol_slack_s
            self._flights[slot.role.sysid] = flight
            slot.round = self.round
            flights.append(flight)
        t0 = self.now()
        try:
            uploaded = await asyncio.gather(*(self._upload(f) for f in flights))
            ready = [f for f, ok in zip(flights, uploaded) if ok]
            failed = {id(f): "upload_failed" for f, ok in zip(flights, uploaded) if not ok}
            armed = await asyncio.gather(*(self._arm(f) for f in ready))
            started = await asyncio.gather(*(self._start(f) for f, ok in zip(ready, armed) if ok))
            running = [f for f, ok in zip([f for f, a in zip(ready, armed) if a], started) if ok]
            for f in ready:
                if f not in running:
                    failed[id(f)] = "start_failed"
                    self.counters.start_failures += 1
            t1 = self.now()
            statuses = await asyncio.gather(*(self._wait(f) for f in running))
            t2 = self.now()
        finally:
            for f in flights:
                if f.listener is not None:
                    f.listener.close()
                self._flights.pop(f.slot.role.sysid, None)
        timings[f"{phase}_protocol"] = t1 - t0
        timings[f"{phase}_travel"] = t2 - t1
        timings[f"{phase}_closed_at"] = t2
        final = dict(zip((id(f) for f in running), statuses))
        final.update(failed)
        for f in flights:
            status = final[id(f)]
            if status in ("upload_failed", "start_failed") and not f.slot.alive:
                status = "lost"
            outcomes[f.slot.name] = self._close_flight(f, status)
        return outcomes

    def _close_flight(self, f: _Flight, status: str) -> FlightOutcome:
        slot = f.slot
        self.counters.retries += f.retries
        if f.retries:
            self._event("retry", f"{f.phase}: {f.retries} resend(s) or re-attempt(s)",
                        level="debug", vehicle=slot.name)
        missing = [s for s in f.sites if s not in f.values]
        if f.phase == "sensing":
            self.counters.readings_received += len(f.values)
        else:
            self.counters.reports_received += len(f.values)
        if status == "finished":
            lost, unobserved = missing, []
        elif status in ("lost", "timeout", "aborted") and f.mission is not None:
            site_seq = {site: seq for seq, site in f.mission.seq_to_site.items()}
            lost = [s for s in missing if site_seq[s] <= f.max_reached_seq]
            unobserved = [s for s in missing if site_seq[s] > f.max_reached_seq]
        else:
            lost, unobserved = [], missing
        if f.phase == "sensing":
            self.counters.readings_lost += len(lost)
            self.counters.readings_unobserved += len(unobserved)
        else:
            self.counters.reports_lost += len(lost)
        what = "reading" if f.phase == "sensing" else "cleaning report"
        if lost:
            self._event("reading_dropped", f"{len(lost)} {what}(s) lost on the link (sites "
                        f"{', '.join(map(str, lost))})", level="warning", vehicle=slot.name)
        if status == "timeout":
            self.counters.vehicles_timed_out += 1
            slot.rest_until_round = self.round + 1 + self.config.timed_out_rest_rounds
            self._event("vehicle_timeout", f"{f.phase} mission not finished within "
                        f"{f.deadline_s:.1f} s; dropped from the round", level="warning",
                        vehicle=slot.name)
            self._set_status(slot, "returning", "timed out: sent home")
            asyncio.get_running_loop().create_task(self._send_home(slot))
        elif status == "aborted":
            self.counters.vehicles_aborted += 1
            self._event("vehicle_aborted", f"{f.phase} mission abandoned: the vehicle disarmed "
                        f"after {len(f.values)}/{len(f.sites)} {what}s", level="warning",
                        vehicle=slot.name)
            self._set_status(slot, "idle", f"{f.phase} round {f.round}: aborted by the vehicle")
        elif status == "finished":
            self._set_status(slot, "done", f"{f.phase} round {f.round}: finished, "
                             f"{len(f.values)}/{len(f.sites)} {what}s")
        elif status in ("upload_failed", "start_failed") and slot.alive:
            self._set_status(slot, "idle", f"{f.phase} round {f.round}: {status}")
        elapsed = self.now() - f.t0 if f.started else 0.0
        return FlightOutcome(slot.name, status, f.sites, tuple(f.order),  # type: ignore[arg-type]
                             dict(f.values), dict(f.arrivals), f.retries, f.deadline_s, elapsed)

    async def _send_home(self, slot: FleetSlot) -> None:
        with contextlib.suppress(FleetLinkError, asyncio.CancelledError):
            await slot.client.return_to_launch()

    # -------------------------------------------------------------- a round

    async def run_round(self, t: int) -> RoundRecord:
        """Round ``t``: sense, update, clean, update (steps 1-10)."""
        assert self.planner is not None, "discover() first"
        planner = self.planner
        self.round = t
        timings: dict[str, float] = {}
        total = self.config.max_rounds or self.scenario.run.max_rounds
        self._notify("round_started", round=t)
        uavs = self.available("uav", t)
        self._pub("publish_round", t, "sensing", total_rounds=total)
        self._event("round_started", f"round {t}: sensing with {', '.join(uavs) or 'no UAV'}")
        truth = self._truth_now()
        splan, timings["sensing_solve"] = await self._solve(
            lambda: planner.sensing_plan(t, truth, uavs))
        self._publish_plan(t, "sensing", splan, timings["sensing_solve"])
        sensing = await self._fly_phase("sensing", splan, timings)
        values = {(name, site): v for name, out in sensing.items()
                  for site, v in self._values_of(out)}
        readings = readings_in_plan_order(splan, values, t)
        arrivals = [a for out in sensing.values() for a in self._arrivals_of(out)]
        t0 = self.now()
        planner.ingest_readings(t, readings)
        belief_at = self._publish_belief(t)
        timings["sensing_update"] = belief_at - t0
        # cleaning
        ugvs = self.available("ugv", t)
        self._pub("publish_round", t, "cleaning")
        truth = self._truth_now()
        cplan, timings["cleaning_solve"] = await self._solve(
            lambda: planner.cleaning_plan(t, truth, ugvs))
        self._publish_plan(t, "cleaning", cplan, timings["cleaning_solve"])
        cleaning = await self._fly_phase("cleaning", cplan, timings)
        remains = {(name, site): bool(v >= 0.5) for name, out in cleaning.items()
                   for site, v in self._values_of(out)}
        reports = reports_in_visit_order(planner.cleaning_visits(cplan), remains, t)
        t0 = self.now()
        mu_before = planner.belief.mu.copy()
        planner.ingest_reports(t, reports)
        self._publish_belief(t)
        timings["cleaning_update"] = self.now() - t0
        record = RoundRecord(
            round=t, sensing_plan=splan, cleaning_plan=cplan, readings=tuple(readings),
            reports=tuple(reports), sensing=tuple(sensing.values()),
            cleaning=tuple(cleaning.values()), mu_before_reports=mu_before,
            mu_after=planner.belief.mu.copy(), mean_variance=float(planner.belief.var.mean()),
            sites_resolved_belief=int(planner.belief.resolved.sum()), timings=dict(timings),
            last_reading_to_belief_s=(belief_at - max(arrivals)) if arrivals else None,
            reading_to_belief_s=tuple(belief_at - a for a in arrivals),
            sensing_closed_at=timings.pop("sensing_closed_at", t0),
            belief_published_at=belief_at,
        )
        timings.pop("cleaning_closed_at", None)
        self._pub("publish_round", t, "closed")
        self._event("round_closed", f"round {t}: {len(readings)} reading(s), "
                    f"{len(reports)} cleaning report(s), "
                    f"{record.sites_resolved_belief} site(s) resolved in the belief")
        self.records.append(record)
        self._notify("round_closed", round=t, record=record)
        return record

    @staticmethod
    def _values_of(out: FlightOutcome) -> list[tuple[int, float]]:
        return [(s, out.values[s]) for s in out.received]

    @staticmethod
    def _arrivals_of(out: FlightOutcome) -> list[float]:
        return [out.arrivals[s] for s in out.received]

    def _publish_plan(self, t: int, phase: Literal["sensing", "cleaning"], plan: Plan,
                      solve_s: float) -> None:
        summary = {"objective": float(plan.objective), "feasible": bool(plan.feasible),
                   "vehicles": [r.vehicle for r in plan.routes], "solve_seconds": solve_s}
        self._pub("publish_round", t, phase, **{phase: summary})
        for route in plan.routes:
            self._pub("publish_route", route.vehicle, t, phase, route.sites, route.distance_km,
                      loads=route.loads if phase == "cleaning" else None)
        text = "; ".join(f"{r.vehicle}: {'-'.join(map(str, r.sites)) or 'stays'}"
                         for r in plan.routes)
        self._event("plan", f"{phase} plan (objective {plan.objective:.1f}, solved in "
                    f"{solve_s * 1000:.0f} ms): {text or 'no vehicle'}")

    # -------------------------------------------------------------- the round signal

    async def signal_round(self, new_round: int) -> int:
        """Tell the simulator's world that ``new_round`` begins; returns the retries used.

        Raises :class:`ServiceError` if the world does not confirm it.
        """
        if self.config.world_sysid is None:
            return 0
        world = self._world or self._find_world()
        if world is None:
            if not self.config.world_required:
                return 0
            raise ServiceError("the simulator's world component is gone")
        link, sysid = world
        retries = 0
        for attempt in range(self.config.command_attempts):
            retries += 1 if attempt else 0
            machine = CommandTransaction(
                sysid, 1, ROUND_COMMAND, (float(new_round),),
                timeout=self.config.client.command_timeout,
                retries=self.config.client.command_retries,
                gcs_system=link.config.source_system, gcs_component=link.config.source_component)
            res = await run_machine(link, sysid, machine)
            retries += res.retries
            if res.ok and res.result_param2 == new_round:
                self.counters.retries += retries
                return retries
            log.info("round signal %d attempt %d: %s (world round %s)", new_round, attempt + 1,
                     res.error, res.result_param2)
        self.counters.retries += retries
        raise ServiceError(f"the simulator's world did not step to round {new_round}")

    # -------------------------------------------------------------- the mission

    def finished(self, record: RoundRecord) -> bool:
        """The stop rule after a round (default: every site resolved in the belief)."""
        if self._is_finished is not None:
            return bool(self._is_finished(record))
        assert self.planner is not None
        return bool(self.planner.belief.resolved.all())

    async def run(self) -> MissionOutcome:
        """Run rounds until :meth:`finished` or T; :meth:`discover` must have run."""
        if self.planner is None:
            await self.discover()
        total = self.config.max_rounds or self.scenario.run.max_rounds
        self._state_task = asyncio.get_running_loop().create_task(self._state_loop())
        finished, t_end = False, total
        try:
            for t in range(1, total + 1):
                record = await self.run_round(t)
                if self.finished(record):
                    finished, t_end = True, t
                    break
                if t < total:
                    t0 = self.now()
                    await self.signal_round(t + 1)
                    record.timings["round_signal"] = self.now() - t0  # type: ignore[index]
        finally:
            self._state_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._state_task
            self._state_task = None
        self._pub("publish_round", t_end, "finished")
        why = "every site is safe" if finished else f"the horizon T = {total} was reached"
        self._event("mission_finished", f"mission ended after round {t_end}: {why}")
        for slot in self.slots.values():
            if slot.alive:
                self._set_status(slot, "idle", "mission finished")
        return MissionOutcome(tuple(self.records), finished, t_end, self.counters.as_dict())

    def close(self) -> None:
        """Drop the link subscriptions and vehicle clients (idempotent; links stay open)."""
        if self._closed:
            return
        self._closed = True
        for sub in self._subs:
            sub.close()
        self._subs.clear()
        for slot in self.slots.values():
            slot.client.close()


def _result_retries(res: Any) -> int:
    """Retries inside one fleet_link result (upload+verify, command, start sequence)."""
    total = 0
    for name in ("upload", "download"):
        part = getattr(res, name, None)
        if part is not None:
            total += int(getattr(part, "retries", 0) or 0)
    steps = getattr(res, "steps", None)
    if steps:
        total += sum(int(r.retries) for _, r in steps)
    if not hasattr(res, "upload") and not steps:
        total += int(getattr(res, "retries", 0) or 0)
    return total
