"""The fleet facade: what a mission's links hear as typed events, and typed commands.

:class:`Fleet` holds the mission's open :class:`~fleet_link.link.MavlinkLink` objects
(one or many; a vehicle is believed only on the link it heartbeats on) and is the one
place where an application meets MAVLink: message names, MAV_* constants, the
readings carrier and the mission protocol stay behind it. It composes fleet_link's
pieces: a :class:`~fleet_link.client.VehicleClient` per fleet member, the links'
registries, one :class:`~fleet_link.readings.ReadingCollector`,
:func:`~fleet_link.routes.route_to_mission`, a
:class:`~fleet_link.status.StatusTextAssembler` per member and, for the simulator
world's round signal, a :class:`~fleet_link.commands.CommandTransaction`.

Before :meth:`Fleet.adopt` it only answers :meth:`Fleet.vehicles`,
:meth:`Fleet.world_present` and, when the fleet is not heard, :meth:`Fleet.link_trouble`
and :meth:`Fleet.unverified_signers` (discovery); once the members are adopted it calls one
listener, on the event loop and in arrival order, with the events of
:mod:`fleet_link.fleet.events`:

* ``VehicleSeen`` (a vehicle's first heartbeat on a link), ``LinkLost`` and
  ``LinkBack`` (a member's heartbeats stopped / resumed on its own link);
* ``ArmedChanged`` (a member's HEARTBEAT armed flag when it differs from the last one
  reported, and the first one after every ``StartMission``);
* ``ItemReached``, ``MissionDone`` (de-duplicated MISSION_ITEM_REACHED / MISSION_CURRENT
  progress) and ``CurrentItem`` (every MISSION_CURRENT);
* ``HazardReading``, ``CleaningReport`` (DEBUG_FLOAT_ARRAY readings the collector
  attributed to a site of a member's mission) and ``ReadingsRefused`` (how many it
  dropped);
* ``StatusLine`` (a member's STATUSTEXT of severity WARNING or worse);
* ``FenceBreached`` (a member breached its geofence: ArduPilot's FENCE_STATUS turning to
  breached, or a STATUSTEXT that says a fence was breached or violated);
* ``BatteryChanged`` (a member's pack changed its percent or failsafe state:
  :mod:`fleet_link.fleet.readiness`);
* ``ForeignSysid`` (a member's sysid heard on another member's link: a spoof, dropped
  and counted in :attr:`Fleet.foreign_dropped`; a reading so heard also counts as
  refused).

:meth:`Fleet.execute` carries out the commands of :mod:`fleet_link.fleet.commands`:
``UploadRoute`` (sites -> mission for the member's firmware, with each leg's detour
corners, uploaded and verified), ``UploadGeofence`` (the fence and rally points, each
uploaded and verified: :mod:`fleet_link.fleet.geofence_transfer`),
``ArmVehicle``, ``StartMission``, ``ReturnHome``, ``StepWorld`` (the simulator world's
round signal, :data:`ROUND_COMMAND`), ``ReadHolding`` (what a member holds now, for a
resume), ``SwapPack`` (the world's field team swaps a member's pack) and
``ReadPreflight`` (a member's fix, pre-arm check, pack and home). At most ``max_concurrency`` transfers and commands are in flight at once
across the fleet.
"""

from __future__ import annotations

import asyncio
import logging
import re
from collections.abc import Awaitable, Callable, Iterable, Mapping, Sequence
from typing import Any, Literal, overload

from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.client import ClientConfig, VehicleClient
from fleet_link.commands import CommandTransaction, MissionEvent
from fleet_link.driver import run_machine
from fleet_link.errors import FleetLinkError
from fleet_link.firmware import Flavor, VehicleKind
from fleet_link.fleet.commands import (
    ArmVehicle,
    CommandOutcome,
    GeofenceResult,
    Holding,
    Legs,
    PreflightReport,
    ReadHolding,
    ReadPreflight,
    ReturnHome,
    StartMission,
    StepWorld,
    SwapPack,
    UploadGeofence,
    UploadResult,
    UploadRoute,
    WorldStep,
)
from fleet_link.fleet.events import (
    ArmedChanged,
    CleaningReport,
    CurrentItem,
    FenceBreached,
    FleetEvent,
    ForeignSysid,
    HazardReading,
    ItemReached,
    LinkBack,
    LinkLost,
    MissionDone,
    ReadingsRefused,
    StatusLine,
    VehicleSeen,
)
from fleet_link.fleet.geofence_transfer import transfer_geofence
from fleet_link.fleet.readiness import Readiness, read_preflight, swap_pack
from fleet_link.geo import GeoPoint, Site, enu_km_to_geodetic
from fleet_link.link import MavlinkLink, Subscription
from fleet_link.link_report import link_trouble, unverified_signers
from fleet_link.mission.items import MissionItem, missions_equal
from fleet_link.readings import ReadingCollector, ReadingKind, mission_id_for_items
from fleet_link.registry import (
    RegistryEvent,
    SysidClash,
    VehicleAppeared,
    VehicleInfo,
    VehicleLost,
    VehicleReturned,
)
from fleet_link.routes import RouteConfig, route_to_mission
from fleet_link.status import StatusTextAssembler
from fleet_link.telemetry import ArmedState, Battery, Position

__all__ = ["ROUND_COMMAND", "Fleet", "Member"]

log = logging.getLogger(__name__)

#: COMMAND_LONG of the simulator's round signal (MAV_CMD_USER_1 = 31010, param1 = the new
#: round; the world's ACK carries the round it is in as result_param2; docs/sitl.md)
ROUND_COMMAND = mavlink2.MAV_CMD_USER_1
_AUTOPILOT_INVALID = mavlink2.MAV_AUTOPILOT_INVALID  # the world component is no autopilot
_MISSION_STATE_COMPLETE = mavlink2.MISSION_STATE_COMPLETE  # MISSION_CURRENT.mission_state
#: a STATUSTEXT that says a geofence was breached (PX4's and ArduPilot's wordings)
_BREACH_TEXT = re.compile(r"(geo)?fence.*(breach|violat)", re.IGNORECASE)


# ---------------------------------------------------------------------------- members
class Member:
    """One adopted vehicle: its link, its client, what it last told us."""

    def __init__(self, sysid: int, kind: VehicleKind, link: MavlinkLink,
                 config: ClientConfig) -> None:
        self.sysid = sysid
        self.kind = kind
        self.link = link
        self.client = VehicleClient(link, sysid, config=config)
        self.texts = StatusTextAssembler()
        self.armed_reported: bool | None = None
        self.fence_breached = False  # ArduPilot's FENCE_STATUS.breach_status, last heard
        self.ready = Readiness(sysid)  # its pack, fix, pre-arm check and home

    @property
    def info(self) -> VehicleInfo | None:
        """Its registry record (None before its first heartbeat)."""
        return self.client.info

    @property
    def flavor(self) -> Flavor:
        return self.client.flavor

    @property
    def position(self) -> Position | None:
        return self.client.position

    @property
    def battery(self) -> Battery | None:
        return self.client.battery


# ------------------------------------------------------------------------------ fleet
class Fleet:
    """A mission's fleet over its links (see the module docstring).

    Args:
        links: open links (closed by their opener, not here).
        home, sites: the geodetic home and the sites by id, for routes.
        route: how a route becomes a mission.
        client: the clients' timeouts and retries.
        max_concurrency: transfers and commands in flight at once across the fleet.
        world_sysid: the simulator world component (None: there is none).
    """

    def __init__(self, links: Sequence[MavlinkLink], *, home: GeoPoint,
                 sites: Mapping[int, Site], route: RouteConfig | None = None,
                 client: ClientConfig | None = None, max_concurrency: int = 8,
                 world_sysid: int | None = None) -> None:
        self.links = list(links)
        self.home = home
        self.sites = dict(sites)
        self.route = route or RouteConfig()
        self.client_config = client or ClientConfig()
        self.world_sysid = world_sysid
        self.collector = ReadingCollector()
        self.foreign_dropped = 0
        self._sem = asyncio.Semaphore(max_concurrency)
        self._members: dict[int, Member] = {}
        self._subs: list[Subscription] = []
        self._listener: Callable[[FleetEvent], None] = lambda _event: None
        self._dropped_seen = 0
        self._current: dict[int, tuple[int, int, int]] = {}  # sysid -> seq, total, state
        self._world: tuple[MavlinkLink, int] | None = None

    # ------------------------------------------------------------------ discovery
    def vehicles(self) -> list[VehicleInfo]:
        """The live vehicles heard on every link, link by link."""
        return [info for link in self.links for info in link.registry.vehicles()]

    def world_present(self) -> bool:
        """A live world component heartbeats (found once, then kept)."""
        return self._find_world() is not None

    def link_trouble(self) -> str:
        """Why the links may not hear the fleet, in one line ("" if nothing shows): a
        signing mismatch, or links that heard nothing (:mod:`fleet_link.link_report`)."""
        return link_trouble(self.links)

    def unverified_signers(self, sysids: Iterable[int]) -> str:
        """On links without a key: the line saying that vehicles ``sysids`` sign (and so
        drop every command sent unsigned), or "" when none does."""
        return unverified_signers(self.links, sysids)

    def _find_world(self) -> tuple[MavlinkLink, int] | None:
        if self.world_sysid is None:
            return None
        for link in self.links:
            info = link.registry.get(self.world_sysid, 1)
            if info is not None and info.autopilot == _AUTOPILOT_INVALID and not info.lost:
                self._world = (link, self.world_sysid)
                return self._world
        return None

    def adopt(self, members: Iterable[tuple[int, Literal["uav", "ugv"]]],
              listener: Callable[[FleetEvent], None]) -> None:
        """Make ``(sysid, kind)`` the fleet's members ("uav": a multicopter, "ugv": a rover),
        each on the link it heartbeats on now (the first link if none), and start calling
        ``listener`` with the fleet's events."""
        link_of = {info.sysid: link for link in self.links for info in link.registry.vehicles()}
        self._listener = listener
        for sysid, kind in members:
            member = Member(sysid, VehicleKind.COPTER if kind == "uav" else VehicleKind.ROVER,
                            link_of.get(sysid, self.links[0]), self.client_config)
            self._members[sysid] = member
            self._subs.append(member.client.add_listener(
                lambda event, m=member: self._on_client_event(m, event)))
        for link in self.links:
            self._subs.append(link.subscribe(
                None, lambda msg, _peer, link=link: self._on_message(msg, link)))
            self._subs.append(link.add_event_listener(
                lambda event, link=link: self._on_registry_event(event, link)))

    def member(self, sysid: int) -> Member:
        """The adopted member ``sysid`` (KeyError if it is none)."""
        return self._members[sysid]

    def link_of(self, sysid: int) -> MavlinkLink:
        """The link member ``sysid`` is believed on."""
        return self._members[sysid].link

    def watch(self, sysid: int, mission_id: int, site_seqs: Iterable[tuple[int, int]]) -> None:
        """Attribute readings of mission ``mission_id`` of ``sysid``: ``(site, seq)`` pairs."""
        self.collector.register_mission(sysid, mission_id, {seq: site for site, seq in site_seqs})

    # -------------------------------------------------------------- what they say
    def _on_message(self, msg: Any, link: MavlinkLink) -> None:
        kind = msg.get_type()
        sysid = msg.get_srcSystem()
        member = self._members.get(sysid)
        if member is not None and member.link is not link:
            # a member's sysid on another member's link (whose registry lets the first
            # address heartbeating it own it there): spoofed, never believed
            self.foreign_dropped += 1
            self._listener(ForeignSysid(sysid))
            if kind == "DEBUG_FLOAT_ARRAY":
                self._listener(ReadingsRefused(1))
            return
        if kind == "STATUSTEXT":
            line = member.texts.receive(msg) if member is not None else None
            if line is not None and line.is_warning and line.text:
                self._listener(StatusLine(sysid, "error" if line.is_error else "warning",
                                          line.text))
                if _BREACH_TEXT.search(line.text):
                    self._listener(FenceBreached(sysid, line.text))
        elif kind == "FENCE_STATUS" and member is not None:
            breached = bool(msg.breach_status)
            if breached and not member.fence_breached:
                self._listener(FenceBreached(sysid, f"FENCE_STATUS: breach {msg.breach_count}"))
            member.fence_breached = breached
        elif kind == "MISSION_CURRENT":
            current = (int(msg.seq), int(getattr(msg, "total", 0) or 0),
                       int(getattr(msg, "mission_state", 0) or 0))
            self._current[sysid] = current
            if member is not None:
                self._listener(CurrentItem(sysid, current[0], current[1],
                                           current[2] == _MISSION_STATE_COMPLETE))
        elif kind == "DEBUG_FLOAT_ARRAY":
            self._on_reading(msg)
        elif member is not None and msg.get_srcComponent() == 1:
            changed = member.ready.observe(msg)  # BATTERY_STATUS, GPS_RAW_INT, ...
            if changed is not None:
                self._listener(changed)

    def _on_reading(self, msg: Any) -> None:
        got = self.collector.accept_message(msg)
        dropped = self.collector.counters.dropped
        if dropped > self._dropped_seen:
            self._listener(ReadingsRefused(dropped - self._dropped_seen))
            self._dropped_seen = dropped
        if got is not None and got.sysid in self._members:
            kind = HazardReading if got.reading.kind == ReadingKind.HAZARD else CleaningReport
            self._listener(kind(got.sysid, got.reading.mission_id, got.site_id,
                                float(got.reading.value)))

    def _on_client_event(self, member: Member, event: Any) -> None:
        if isinstance(event, ArmedState):
            if event.armed != member.armed_reported:  # a change: heartbeats repeat themselves
                member.armed_reported = event.armed
                self._listener(ArmedChanged(member.sysid, event.armed))
        elif isinstance(event, MissionEvent) and event.kind == "reached":
            self._listener(ItemReached(member.sysid, int(event.seq)))
        elif isinstance(event, MissionEvent) and event.kind == "finished":
            self._listener(MissionDone(member.sysid, int(event.seq)))

    def _on_registry_event(self, event: RegistryEvent, link: MavlinkLink) -> None:
        if isinstance(event, SysidClash):
            return  # counted by the registry
        member = self._members.get(event.info.sysid)
        if member is not None and member.link is not link:
            return  # a member's sysid lost or back on another link: not the member
        if isinstance(event, VehicleAppeared):
            self._listener(VehicleSeen(event.info.sysid, event.info.kind.value))
        elif member is not None and isinstance(event, VehicleLost):
            self._listener(LinkLost(member.sysid, float(event.silent_for)))
        elif member is not None and isinstance(event, VehicleReturned):
            self._listener(LinkBack(member.sysid))

    # ------------------------------------------------------------------ commands
    @overload
    async def execute(self, command: UploadRoute) -> UploadResult: ...
    @overload
    async def execute(self, command: UploadGeofence) -> GeofenceResult: ...
    @overload
    async def execute(self, command: ArmVehicle | StartMission | ReturnHome
                      ) -> CommandOutcome: ...
    @overload
    async def execute(self, command: StepWorld) -> WorldStep: ...
    @overload
    async def execute(self, command: ReadHolding) -> Holding: ...
    @overload
    async def execute(self, command: SwapPack) -> CommandOutcome: ...
    @overload
    async def execute(self, command: ReadPreflight) -> PreflightReport: ...

    async def execute(self, command: Any) -> Any:
        """Carry ``command`` out and return its result (see the module docstring)."""
        if isinstance(command, UploadRoute):
            return await self._upload(self._members[command.sysid], command)
        if isinstance(command, UploadGeofence):
            member = self._members[command.sysid]
            return await self._bounded(transfer_geofence(member.client, command))
        if isinstance(command, ArmVehicle | StartMission | ReturnHome):
            return await self._command(self._members[command.sysid], command)
        if isinstance(command, StepWorld):
            return await self._step_world(command.round, command.attempts)
        if isinstance(command, ReadHolding):
            return await self._holding(self._members[command.sysid], command)
        cfg = self.client_config
        if isinstance(command, SwapPack):
            return await swap_pack(self._world or self._find_world(), command.sysid,
                                   timeout=cfg.command_timeout, retries=cfg.command_retries)
        if isinstance(command, ReadPreflight):
            member = self._members[command.sysid]
            info = member.info
            return await self._bounded(read_preflight(
                member.link, member.ready, info is not None and not info.lost, self.home,
                wait_s=command.wait_s, timeout=cfg.command_timeout,
                retries=cfg.command_retries))
        raise TypeError(f"not a fleet command: {command!r}")

    async def _bounded(self, operation: Awaitable[Any]) -> Any:
        async with self._sem:
            return await operation

    def _via(self, via_km: Legs) -> tuple[tuple[GeoPoint, ...], ...]:
        """Detour corners in km east and north of home, made geodetic around it."""
        return tuple(tuple(enu_km_to_geodetic(e, n, self.home) for e, n in leg)
                     for leg in via_km)

    async def _upload(self, member: Member, command: UploadRoute) -> UploadResult:
        try:
            mission = route_to_mission(command.sites, self.sites, self.home, member.kind,
                                       config=self.route, flavor=member.flavor,
                                       via=self._via(command.via_km),
                                       home_waypoint=command.home_waypoint)
        except FleetLinkError as error:
            return UploadResult(False, error=f"cannot build: {error}")
        try:
            res = await self._bounded(member.client.upload_route(
                mission, collector=self.collector, verify=True))
        except FleetLinkError as error:
            return UploadResult(False, error=str(error))
        retries = res.upload.retries + (res.download.retries if res.download is not None else 0)
        if not res.ok:
            return UploadResult(False, retries, res.error or "")
        return UploadResult(True, retries, res.error or "", mission.mission_id,
                            tuple(sorted((site, seq) for seq, site in mission.seq_to_site.items())),
                            len(mission.upload_items))

    async def _command(self, member: Member,
                       command: ArmVehicle | StartMission | ReturnHome) -> CommandOutcome:
        client = member.client
        try:
            if isinstance(command, StartMission):
                started = await self._bounded(client.start_mission(arm_first=False))
                member.armed_reported = None  # the next heartbeat is reported
                return CommandOutcome(started.ok, sum(r.retries for _, r in started.steps),
                                      started.error or "")
            op = client.arm() if isinstance(command, ArmVehicle) else client.return_to_launch()
            res = await self._bounded(op)
        except FleetLinkError as error:
            return CommandOutcome(False, error=str(error))
        return CommandOutcome(res.ok, res.retries, res.error or "")

    async def _step_world(self, new_round: int, attempts: int) -> WorldStep:
        world = self._world or self._find_world()
        if world is None:
            return WorldStep(False)
        link, sysid = world
        cfg = self.client_config
        retries = 0
        for attempt in range(attempts):
            retries += 1 if attempt else 0
            machine = CommandTransaction(
                sysid, 1, ROUND_COMMAND, (float(new_round),), timeout=cfg.command_timeout,
                retries=cfg.command_retries, gcs_system=link.config.source_system,
                gcs_component=link.config.source_component)
            res = await run_machine(link, sysid, machine)
            retries += res.retries
            if res.ok and res.result_param2 == new_round:
                return WorldStep(True, True, retries)
            log.info("round signal %d attempt %d: %s (world round %s)", new_round, attempt + 1,
                     res.error, res.result_param2)
        return WorldStep(True, False, retries)

    async def wait_for_progress(self, sysids: Iterable[int], timeout: float) -> None:
        """Wait (up to ``timeout`` s) until each of ``sysids`` has sent a MISSION_CURRENT."""
        want = set(sysids)
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while loop.time() < deadline and not want <= self._current.keys():
            await asyncio.sleep(0.05)

    async def _holding(self, member: Member, command: ReadHolding) -> Holding:
        info = member.info
        if info is None or info.lost:
            return Holding(False)
        mission_id = None
        try:
            res = await self._bounded(member.client.download_mission())  # in user terms
            if res.ok and res.items:
                mission_id = self._held_mission_id(member, res.items, command)
        except FleetLinkError as error:
            log.warning("vehicle %d: cannot read its mission on resume: %s", member.sysid, error)
        cur = self._current.get(member.sysid)
        if cur is None:
            return Holding(True, bool(info.armed), mission_id)
        seq, total, state = cur
        return Holding(True, bool(info.armed), mission_id, seq,
                       state == _MISSION_STATE_COMPLETE or (0 < total <= seq))

    def _held_mission_id(self, member: Member, items: Sequence[MissionItem],
                         command: ReadHolding) -> int:
        """The id of the mission a vehicle holds (downloaded, user terms). If it is
        ``flight``'s mission, that id: the mission is rebuilt from the flight's sites and
        compared as an upload is verified (a download differs from the upload in ways the
        firmware allows: ArduPilot reports its own home at seq 0 and GLOBAL_RELATIVE_ALT
        for _INT frames, so a hash of the raw download would not match)."""
        home = (self.home.lat, self.home.lon, self.home.alt)
        fallback = mission_id_for_items(member.flavor.prepare_upload(items, home))
        flight = command.flight
        if flight is None:
            return fallback
        try:
            rebuilt = route_to_mission(flight[1], self.sites, self.home, member.kind,
                                       config=self.route, flavor=member.flavor,
                                       via=self._via(command.via_km),
                                       home_waypoint=command.home_waypoint)
        except FleetLinkError:
            return fallback
        if rebuilt.mission_id == flight[0] and missions_equal(rebuilt.items, tuple(items)):
            return rebuilt.mission_id
        return fallback

    # -------------------------------------------------------------------- closing
    def close(self) -> None:
        """Stop listening and drop the members' clients (the links stay open). Idempotent."""
        for sub in self._subs:
            sub.close()
        self._subs.clear()
        for member in self._members.values():
            member.client.close()
        self._listener = lambda _event: None
