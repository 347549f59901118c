"""The planner service: a thin asyncio shell around :class:`planner.mission.machine.MissionRun`.

Everything the mission decides is decided by the machine; this shell only

* turns what the links hear into machine events (readings through
  :class:`fleet_link.readings.ReadingCollector`, mission progress, armed state,
  lost and returning vehicles, STATUSTEXT warnings), committed to the journal
  before the machine sees them (:class:`planner.mission.replay.JournaledMission`);
* runs each machine step in a one-thread executor (a step may solve a VRPP);
* carries the actions out through :mod:`fleet_link` (upload and verify, arm, start,
  return to launch, the world's round signal) and on the Zenoh bus, and feeds the
  results back; every task it starts is tracked and cancelled on :meth:`close`;
* fires the machine's timer (:meth:`MissionRun.next_timer`);
* on a resume, rebuilds nothing itself: the machine comes from the journal
  (:func:`planner.mission.replay.restore`) and the shell reports what the vehicles say
  now (:class:`~planner.mission.events.Resumed`).

The machine's clock is the wall clock (``time.time``), so that deadlines
recorded before a crash still mean something after it.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fleet_link.client import ArmedState, VehicleClient, run_machine
from fleet_link.commands import CommandTransaction, MissionEvent
from fleet_link.errors import FleetLinkError
from fleet_link.firmware import VehicleKind
from fleet_link.geo import GeoPoint, sites_from_local_km
from fleet_link.link import MavlinkLink, Subscription
from fleet_link.mission.items import missions_equal
from fleet_link.readings import ReadingCollector, ReadingKind, mission_id_for_items
from fleet_link.registry import RegistryEvent
from fleet_link.registry import VehicleLost as LinkVehicleLost
from fleet_link.registry import VehicleReturned as LinkVehicleReturned
from fleet_link.routes import RouteConfig, route_to_mission
from fleet_link.status import StatusTextAssembler
from hazmodel.scenario import Scenario
from planner.bus.errors import BusError
from planner.bus.monitor_side import CONTROL_ACTIONS
from planner.bus.planner_side import PlannerBus
from planner.errors import MissionError
from planner.mission.data import RoundRecord
from planner.mission.events import (
    Arm,
    Armed,
    CommandDone,
    FleetFound,
    MissionEnded,
    NeedTruth,
    NeedVerdict,
    Operator,
    Progress,
    Publish,
    ReadingAccepted,
    ReadingIn,
    ReadingRefused,
    Resumed,
    RoundBegins,
    RoundEnds,
    SendHome,
    SignalRound,
    Start,
    TimerFired,
    TruthIs,
    Upload,
    UploadDone,
    VehicleBack,
    VehicleLost,
    VehicleReport,
    VehicleSays,
    VerdictIs,
    Watch,
    WorldStepped,
)
from planner.mission.journal import Journal
from planner.mission.machine import MissionRun
from planner.mission.replay import JournaledMission
from planner.service.config import (
    ROUND_COMMAND,
    MissionOutcome,
    Role,
    ServiceConfig,
    ServiceError,
    assign_roles,
)

log = logging.getLogger(__name__)

__all__ = ["PlannerService", "run_until_stopped"]

_AUTOPILOT_INVALID = 8
_MISSION_STATE_COMPLETE = 5
#: seconds without events after which the journal writes the actions it holds
IDLE_FLUSH_S = 0.05


@dataclass
class _Slot:
    role: Role
    link: MavlinkLink
    client: VehicleClient
    status: str = "idle"
    task: str = ""
    round: int | None = None
    reached: int = 0
    total: int = 0
    armed_fed: bool | None = None  # the last armed state given to the machine

    @property
    def name(self) -> str:
        return self.role.name


class PlannerService:
    """Runs one mission over MAVLink (see the module docstring).

    Args:
        scenario, positions_km: the mission's scenario and site layout.
        links: open :class:`~fleet_link.link.MavlinkLink` objects.
        config: :class:`ServiceConfig`.
        bus: an open :class:`~planner.bus.PlannerBus`, or None.
        journal: an open :class:`~planner.mission.journal.Journal`, or None.
        machine: a machine restored from a journal (a resume), else a new one is made.
        truth: the true hazards now (rehearsal only: strategies that use them).
        verdict: the external stop rule (rehearsal: the sim's truth); None is the belief's.
        now: the machine's clock (default: the wall clock).
    """

    def __init__(
        self, scenario: Scenario, positions_km: np.ndarray, links: Sequence[MavlinkLink],
        config: ServiceConfig | None = None, *, bus: PlannerBus | None = None,
        journal: Journal | None = None, machine: MissionRun | None = None,
        truth: Callable[[], np.ndarray] | None = None,
        verdict: Callable[[], bool] | None = None,
        now: Callable[[], float] = time.time,
    ) -> None:
        self.scenario = scenario
        self.config = config or ServiceConfig()
        self.positions_km = np.asarray(positions_km, dtype=float)
        self.machine = machine or MissionRun(
            scenario, self.positions_km,
            self.config.mission_config(
                stop_rule="external" if verdict is not None else "belief"))
        self.resuming = machine is not None
        self.mission = JournaledMission(self.machine, journal)
        self.links = list(links)
        self.bus = bus
        self._truth = truth
        self._verdict = verdict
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
        self.slots: dict[str, _Slot] = {}
        self._by_sysid: dict[int, _Slot] = {}
        self._subs: list[Subscription] = []
        self._sem = asyncio.Semaphore(self.config.max_concurrency)
        self._queue: asyncio.Queue = asyncio.Queue()
        self._tasks: set[asyncio.Task] = set()
        self._listeners: list[Callable[[str, dict[str, Any]], None]] = []
        self._executor = concurrent.futures.ThreadPoolExecutor(1, "hazfleet-mission")
        self._dropped_seen = 0
        self.foreign_dropped = 0  # fleet members' messages heard on another member's link
        self._status_texts: dict[int, StatusTextAssembler] = {}
        self._mission_current: dict[int, tuple[int, int, int]] = {}  # sysid -> seq, total, state
        self._world: tuple[MavlinkLink, int] | None = None
        self.step_seconds: list[tuple[str, float]] = []  # (event kind, seconds) per step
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

    @property
    def records(self) -> list[RoundRecord]:
        return self.machine.records

    @property
    def counters(self) -> Any:
        return self.machine.counters

    # -------------------------------------------------------------- tasks

    def _spawn(self, coro: Awaitable[Any], what: str) -> asyncio.Task:
        task = asyncio.get_running_loop().create_task(coro, name=f"hazfleet {what}")
        self._tasks.add(task)

        def done(t: asyncio.Task) -> None:
            self._tasks.discard(t)
            if not t.cancelled() and t.exception() is not None:
                log.error("%s failed: %s", what, t.exception())

        task.add_done_callback(done)
        return task

    def feed(self, event: Any) -> None:
        """Queue an event for the machine (from the loop's thread)."""
        self._queue.put_nowait(event)

    # -------------------------------------------------------------- discovery

    async def discover(self) -> list[Role]:
        """Wait (up to ``discovery_timeout_s``) for the fleet; assign roles; attach listeners.

        On a resume, waits for the journaled fleet. Raises :class:`ServiceError` when no
        UAV or no rover (or no required world) heartbeats.
        """
        if self.resuming:
            want_uav = sum(v.kind == "uav" for v in self.machine.vehicles.values())
            want_ugv = len(self.machine.vehicles) - want_uav
        else:
            want_uav, want_ugv = self.scenario.fleet.uavs, self.scenario.fleet.ugvs
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.config.discovery_timeout_s
        while True:
            found = [(link, i) for link in self.links for i in link.registry.vehicles()]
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
        if self.resuming:
            # the journaled roles, by sysid, whoever heartbeats now: a vehicle that does not
            # is reported absent (and lost); a new one gets no role
            roles = [Role(v.name, v.sysid, v.kind) for v in self.machine.vehicles.values()]
            missing = [r.name for r in roles if r.sysid not in link_of]
            if missing:
                log.warning("resume: %s do(es) not heartbeat", ", ".join(missing))
        for role in roles:
            link = link_of.get(role.sysid, self.links[0])
            client = VehicleClient(link, role.sysid, config=self.config.client)
            slot = _Slot(role, link, client)
            self.slots[role.name] = slot
            self._by_sysid[role.sysid] = slot
            self._subs.append(client.add_listener(
                lambda ev, slot=slot: self._on_vehicle_event(slot, ev)))
        for link in self.links:
            # each with its link: a fleet member is believed only on its own link
            self._subs.append(link.subscribe(
                None, lambda msg, peer, link=link: self._on_message(msg, peer, link)))
            self._subs.append(link.add_event_listener(
                lambda event, link=link: self._on_registry_event(event, link)))
        if self.bus is not None:
            loop = asyncio.get_running_loop()

            def refusal(action: str, vehicle: str | None) -> str | None:
                if action not in CONTROL_ACTIONS:
                    return f"unknown action {action!r} ({', '.join(CONTROL_ACTIONS)})"
                if action == "recall" and vehicle is None:
                    return f"recall needs a vehicle ({', '.join(self.slots)})"
                if vehicle is not None and action in ("pause", "abort"):
                    return f"{action} takes no vehicle"
                if vehicle is not None and vehicle not in self.slots:
                    return (f"no vehicle {vehicle!r} in this mission "
                            f"({', '.join(self.slots)})")
                if self.machine.ended is not None:
                    return "the mission has ended"
                return None

            def on_control(action: str, vehicle: str | None, who: str) -> str | None:
                # on a Zenoh thread: check, queue for the machine (which journals it and
                # reports it on the events topic, accepted or refused), acknowledge
                reason = refusal(action, vehicle)
                loop.call_soon_threadsafe(
                    self.feed, Operator(action, vehicle, who, refused=reason or ""))
                return reason

            def on_malformed(reason: str) -> None:
                loop.call_soon_threadsafe(self.feed, Operator("", None, "", refused=reason))

            try:
                self.bus.serve_control(on_control, on_malformed=on_malformed)
            except BusError as error:
                log.warning("operator control unavailable: %s", error)
        log.info("fleet: %s", ", ".join(f"{r.name}=sysid {r.sysid}" for r in roles))
        self.roles = roles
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

    # -------------------------------------------------------------- what the links hear

    def _on_message(self, msg: Any, _peer: Any, link: MavlinkLink | None = None) -> None:
        kind = msg.get_type()
        slot = self._by_sysid.get(msg.get_srcSystem())
        if link is not None and slot is not None and slot.link is not link:
            # a fleet member's sysid on another member's link (whose registry lets the
            # first address heartbeating it own it there): spoofed, never believed
            self.foreign_dropped += 1
            if kind == "DEBUG_FLOAT_ARRAY":
                self.feed(ReadingRefused(1))
            return
        if kind == "STATUSTEXT":
            self._on_status_text(msg)
        elif kind == "MISSION_CURRENT":
            self._mission_current[msg.get_srcSystem()] = (
                int(msg.seq), int(getattr(msg, "total", 0) or 0),
                int(getattr(msg, "mission_state", 0) or 0))
        elif kind == "DEBUG_FLOAT_ARRAY":
            got = self.collector.accept_message(msg)
            dropped = self.collector.counters.dropped
            if dropped > self._dropped_seen:
                self.feed(ReadingRefused(dropped - self._dropped_seen))
                self._dropped_seen = dropped
            slot = self._by_sysid.get(got.sysid) if got is not None else None
            if got is not None and slot is not None:
                kind_ = "hazard" if got.reading.kind == ReadingKind.HAZARD else "cleaning"
                self.feed(ReadingIn(slot.name, kind_, got.reading.mission_id, got.site_id,
                                    float(got.reading.value)))

    def _on_status_text(self, msg: Any) -> None:
        slot = self._by_sysid.get(msg.get_srcSystem())
        if slot is None:
            return
        line = self._status_texts.setdefault(slot.role.sysid, StatusTextAssembler()).receive(msg)
        if line is not None and line.is_warning and line.text:
            self.feed(VehicleSays(slot.name, "error" if line.is_error else "warning", line.text))

    def _on_vehicle_event(self, slot: _Slot, event: Any) -> None:
        if isinstance(event, ArmedState):
            if event.armed != slot.armed_fed:  # a change: heartbeats repeat themselves
                slot.armed_fed = event.armed
                self.feed(Armed(slot.name, event.armed))
        elif isinstance(event, MissionEvent) and event.kind in ("reached", "finished"):
            self.feed(Progress(slot.name, event.kind, int(event.seq)))

    def _on_registry_event(self, event: RegistryEvent, link: MavlinkLink | None = None) -> None:
        info = getattr(event, "info", None)  # a SysidClash has none: counted by the registry
        slot = self._by_sysid.get(info.sysid) if info is not None else None
        if slot is None or (link is not None and slot.link is not link):
            return  # (a fleet member's sysid lost or back on another link: not the member)
        if isinstance(event, LinkVehicleLost):
            self.feed(VehicleLost(slot.name, float(event.silent_for)))
        elif isinstance(event, LinkVehicleReturned):
            self.feed(VehicleBack(slot.name))

    # -------------------------------------------------------------- the loop

    async def run(self) -> MissionOutcome:
        """Run the mission to its end; :meth:`discover` first (done here if not yet)."""
        if not self.slots:
            await self.discover()
        if self.scenario.routing.sensing.solver == "ils":
            # compiled (or loaded from numba's cache) before the first round, in the
            # machine's thread, not in round 1's plan while the vehicles wait
            from planner.routing.ils import warm_up

            await asyncio.get_running_loop().run_in_executor(self._executor, warm_up)
        self._publish_area()
        state_loop = self._spawn(self._state_loop(), "state publisher")
        fleet = FleetFound(tuple((r.name, r.sysid, r.kind) for r in self.roles))
        await self._step(fleet)
        if self.resuming:
            await self._step(Resumed(await self._vehicle_reports()))
        while self.machine.ended is None:
            event = await self._next_event()
            await self._step(event)
        await self._drain({state_loop})
        await self._journal_call("flush")
        return self.outcome()

    async def _drain(self, keep: set[asyncio.Task]) -> None:
        """After the end: let the last requests (vehicles sent home) finish, up to
        ``drain_s``, and give their answers to the machine (so none is asked again on a
        resume)."""
        pending = self._tasks - keep
        if pending:
            await asyncio.wait(pending, timeout=self.config.drain_s)
        while not self._queue.empty():
            await self._step(self._queue.get_nowait())

    async def _next_event(self) -> Any:
        """The next event: queued, or the machine's timer. After ``IDLE_FLUSH_S`` with
        nothing to do, the journal's queued actions are written (readers see them)."""
        flushed = False
        while True:
            if not self._queue.empty():
                return self._queue.get_nowait()
            due = self.machine.next_timer()
            now = self.now()
            if due is not None and due <= now:
                return TimerFired()
            timeout = None if due is None else due - now
            if not flushed:
                timeout = IDLE_FLUSH_S if timeout is None else min(timeout, IDLE_FLUSH_S)
            try:
                return await asyncio.wait_for(self._queue.get(), timeout)
            except TimeoutError:
                if not flushed:
                    flushed = True
                    await self._journal_call("flush")

    async def _journal_call(self, what: str) -> None:
        journal = self.mission.journal
        if journal is not None:
            await asyncio.get_running_loop().run_in_executor(self._executor,
                                                             getattr(journal, what))

    async def _step(self, event: Any) -> None:
        loop = asyncio.get_running_loop()
        now = self.now()
        t0 = time.perf_counter()
        try:
            actions = await loop.run_in_executor(self._executor, self.mission.step, event, now)
        except MissionError as error:
            raise ServiceError(str(error)) from None
        spent = time.perf_counter() - t0
        self.step_seconds.append((type(event).KIND, spent))
        for action in actions:
            self._carry_out(action, spent)
        if any(isinstance(a, RoundEnds) for a in actions):
            await self._journal_call("checkpoint")  # between rounds, not inside one

    def outcome(self, stopped_in: str = "") -> MissionOutcome:
        """Where the mission stands: its end, or (interrupted) the rounds so far."""
        m = self.machine
        ended = m.ended
        if ended is not None:
            return MissionOutcome(tuple(m.records), ended.finished, ended.termination_round,
                                  m.counters.as_dict(), ended)
        last = m.records[-1].round if m.records else 0
        return MissionOutcome(tuple(m.records), False, last, m.counters.as_dict(), None,
                              stopped_in or f"round {m.round}, {m.stage.value} ({m.phase})")

    # -------------------------------------------------------------- actions

    def _carry_out(self, action: Any, step_s: float) -> None:
        if isinstance(action, Publish):
            self._publish(action, step_s)
        elif isinstance(action, Upload):
            self._spawn(self._upload(action), f"upload {action.vehicle}")
        elif isinstance(action, Arm):
            self._spawn(self._command(action.vehicle, action.flight, "arm"), "arm")
        elif isinstance(action, Start):
            self._spawn(self._command(action.vehicle, action.flight, "start"), "start")
        elif isinstance(action, SendHome):
            self._spawn(self._command(action.vehicle, 0, "home"), "return to launch")
        elif isinstance(action, SignalRound):
            self._spawn(self._signal_round(action.round), "round signal")
        elif isinstance(action, Watch):
            sysid = self.slots[action.vehicle].role.sysid
            self.collector.register_mission(sysid, action.mission_id,
                                            {seq: site for site, seq in action.site_seqs})
        elif isinstance(action, NeedTruth):
            if self._truth is None:
                raise ServiceError(f"strategy {self.machine.config.strategy} needs the true "
                                   "hazards, which only a rehearsal has")
            self.feed(TruthIs(action.round, action.phase,
                              tuple(float(x) for x in self._truth())))
        elif isinstance(action, NeedVerdict):
            if self._verdict is None:
                raise ServiceError("the mission's stop rule needs a verdict nobody gives")
            self._notify("verdict", round=action.round)
            self.feed(VerdictIs(action.round, bool(self._verdict())))
        elif isinstance(action, ReadingAccepted):
            self._notify("reading" if action.phase == "sensing" else "report",
                         round=action.round, vehicle=action.vehicle, site=action.site,
                         value=action.value)
        elif isinstance(action, RoundBegins):
            self._notify("round_started", round=action.round)
        elif isinstance(action, RoundEnds):
            self._notify("round_closed", round=action.round, record=self.machine.records[-1])
        elif isinstance(action, MissionEnded):
            if action.error:
                log.error("mission failed: %s", action.error)

    async def _bounded(self, coro: Awaitable[Any]) -> Any:
        async with self._sem:
            return await coro

    async def _upload(self, a: Upload) -> None:
        slot = self.slots[a.vehicle]
        kind = VehicleKind.COPTER if slot.role.kind == "uav" else VehicleKind.ROVER
        try:
            mission = route_to_mission(a.sites, self.sites, self.home, kind,
                                       config=self.route_config, flavor=slot.client.flavor)
        except FleetLinkError as error:
            self.feed(UploadDone(a.vehicle, a.flight, False, error=f"cannot build: {error}"))
            return
        try:
            res = await self._bounded(slot.client.upload_route(
                mission, collector=self.collector, verify=True))
        except FleetLinkError as error:
            self.feed(UploadDone(a.vehicle, a.flight, False, error=str(error)))
            return
        self.feed(UploadDone(
            a.vehicle, a.flight, bool(res.ok), retries=_result_retries(res),
            error=res.error or "", mission_id=mission.mission_id if res.ok else 0,
            site_seqs=tuple(sorted((site, seq) for seq, site in mission.seq_to_site.items()))
            if res.ok else (), items=len(mission.upload_items) if res.ok else 0))

    async def _command(self, vehicle: str, flight: int, what: str) -> None:
        client = self.slots[vehicle].client
        op = {"arm": client.arm, "start": lambda: client.start_mission(arm_first=False),
              "home": client.return_to_launch}[what]
        try:
            res = await self._bounded(op())
        except FleetLinkError as error:
            self.feed(CommandDone(vehicle, flight, what, False, error=str(error)))
            return
        self.feed(CommandDone(vehicle, flight, what, bool(res.ok), _result_retries(res),
                              res.error or ""))
        if what == "start":
            self.slots[vehicle].armed_fed = None  # the machine hears the next heartbeat

    async def _signal_round(self, new_round: int) -> None:
        world = self._world or self._find_world()
        if world is None:
            if self.config.world_required:
                self.feed(WorldStepped(new_round, False))
            else:
                self.feed(WorldStepped(new_round, True, present=False))
            return
        link, sysid = world
        retries = 0
        for attempt in range(self.config.mission.command_attempts):
            retries += 1 if attempt else 0
            machine = CommandTransaction(
                sysid, 1, ROUND_COMMAND, (float(new_round),),
                timeout=self.config.client.command_timeout,
                retries=self.config.client.command_retries,
                gcs_system=link.config.source_system, gcs_component=link.config.source_component)
            res = await run_machine(link, sysid, machine)
            retries += res.retries
            if res.ok and res.result_param2 == new_round:
                self.feed(WorldStepped(new_round, True, retries=retries))
                return
            log.info("round signal %d attempt %d: %s (world round %s)", new_round, attempt + 1,
                     res.error, res.result_param2)
        self.feed(WorldStepped(new_round, False, retries=retries))

    # -------------------------------------------------------------- resume

    async def _vehicle_reports(self) -> tuple[VehicleReport, ...]:
        """What every vehicle says of itself now: its mission (downloaded), its
        MISSION_CURRENT (waited for up to ``resume_wait_s``) and armed state."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.config.resume_wait_s
        while (loop.time() < deadline
               and any(s.role.sysid not in self._mission_current for s in self.slots.values())):
            await asyncio.sleep(0.05)

        async def one(slot: _Slot) -> VehicleReport:
            info = slot.client.info
            if info is None or info.lost:
                return VehicleReport(slot.name, False)
            mission_id = None
            try:
                res = await self._bounded(slot.client.download_mission())  # in user terms
                if res.ok and res.items:
                    mission_id = self._held_mission_id(slot, res.items)
            except FleetLinkError as error:
                log.warning("%s: cannot read its mission on resume: %s", slot.name, error)
            cur = self._mission_current.get(slot.role.sysid)
            finished = False
            if cur is not None:
                seq, total, state = cur
                finished = state == _MISSION_STATE_COMPLETE or (0 < total <= seq)
            return VehicleReport(slot.name, True, bool(info.armed), mission_id,
                                 None if cur is None else cur[0], finished)

        return tuple(await asyncio.gather(*(one(s) for s in self.slots.values())))

    def _held_mission_id(self, slot: _Slot, items: Sequence[Any]) -> int:
        """The id of the mission a vehicle holds (downloaded, user terms). If it is the
        mission of the vehicle's open flight, that flight's id: the mission is rebuilt from
        the flight's sites and compared as an upload is verified (a download differs from
        the upload in ways the firmware allows: ArduPilot reports its own home at seq 0 and
        GLOBAL_RELATIVE_ALT for _INT frames, so a hash of the raw download would not match).
        """
        home = (self.home.lat, self.home.lon, self.home.alt)
        fallback = mission_id_for_items(slot.client.flavor.prepare_upload(items, home))
        flight = self.machine.open_flights().get(slot.name)
        if flight is None:
            return fallback
        kind = VehicleKind.COPTER if slot.role.kind == "uav" else VehicleKind.ROVER
        try:
            rebuilt = route_to_mission(flight[1], self.sites, self.home, kind,
                                       config=self.route_config, flavor=slot.client.flavor)
        except FleetLinkError:
            return fallback
        if rebuilt.mission_id == flight[0] and missions_equal(rebuilt.items, tuple(items)):
            return rebuilt.mission_id
        return fallback

    # -------------------------------------------------------------- the bus

    def _pub(self, method: str, *args: Any, **kw: Any) -> None:
        if self.bus is None:
            return
        try:
            getattr(self.bus, method)(*args, **kw)
        except BusError as error:
            log.warning("bus %s failed: %s", method, error)

    def _publish(self, action: Publish, step_s: float) -> None:
        f = dict(action.fields)
        topic = action.topic
        if topic == "event":
            level = f.get("level", "info")
            log.log(logging.WARNING if level in ("warning", "error") else logging.INFO,
                    "round %s: %s%s", f.get("round"),
                    f"{f['vehicle']}: " if f.get("vehicle") else "", f["message"])
            self._pub("publish_event", f["kind"], f["message"], level=level,
                      vehicle=f.get("vehicle"), round_index=f.get("round"))
            if f["kind"] in ("vehicle_lost", "vehicle_returned"):
                self._notify(f["kind"], round=f.get("round"), vehicle=f.get("vehicle"))
        elif topic == "round":
            for phase in ("sensing", "cleaning"):
                if phase in f:
                    f[phase] = {**f[phase], "solve_seconds": step_s}
            self._pub("publish_round", f.pop("round"), f.pop("phase"), **f)
        elif topic == "belief":
            self._pub("publish_belief", f["round"], f["mu"], f["sigma"], f["resolved"])
        elif topic == "route":
            self._pub("publish_route", f["vehicle"], f["round"], f["phase"], f["sites"],
                      f["distance_km"], loads=f.get("loads"))
        elif topic == "vehicle":
            slot = self.slots.get(f["vehicle"])
            if slot is not None:
                slot.status, slot.task, slot.round = f["status"], f["task"], f["round"]
                slot.reached, slot.total = f["reached"], f["total"]
                self._publish_vehicle(slot)
        elif topic in ("link_alive", "link_lost"):
            self._pub(topic, f["vehicle"])

    def _publish_area(self) -> None:
        """The operating area on the bus (once, before round 1): the maps place the sites
        with it (hazmodel.projection)."""
        self._pub("publish_area", self.scenario.sites.half_width_km, self.positions_km,
                  home=(self.home.lat, self.home.lon, self.home.alt))

    def _publish_vehicle(self, slot: _Slot) -> None:
        pos = slot.client.position
        bat = slot.client.battery
        battery = None
        if bat is not None and bat.remaining_pct is not None:
            battery = float(min(100, max(0, bat.remaining_pct)))
        self._pub("publish_vehicle", slot.name, sysid=slot.role.sysid, kind=slot.role.kind,
                  status=slot.status, flavor=slot.client.flavor.name, task=slot.task,
                  round_index=slot.round, reached=min(slot.reached, slot.total),
                  total=slot.total, lat=None if pos is None else pos.lat,
                  lon=None if pos is None else pos.lon, battery=battery)

    async def _state_loop(self) -> None:
        while True:
            await asyncio.sleep(self.config.state_period_s)
            for slot in self.slots.values():
                self._publish_vehicle(slot)

    # -------------------------------------------------------------- operator

    def operator(self, action: str, vehicle: str | None = None, who: str = "") -> None:
        """An operator command for the machine (journaled like every event)."""
        self.feed(Operator(action, vehicle, who))

    # -------------------------------------------------------------- closing

    async def aclose(self) -> None:
        """Cancel every task this service started, then :meth:`close`."""
        tasks = list(self._tasks)
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        self.close()

    def close(self) -> None:
        """Drop subscriptions and clients, cancel tasks, close the journal (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for task in list(self._tasks):
            task.cancel()
        for sub in self._subs:
            sub.close()
        self._subs.clear()
        for slot in self.slots.values():
            slot.client.close()
        self._executor.shutdown(wait=True)
        if self.mission.journal is not None:
            self.mission.journal.close()


async def run_until_stopped(service: PlannerService,
                            stop: asyncio.Event | None) -> MissionOutcome:
    """``service.run()``, or, once ``stop`` is set (Ctrl-C, SIGTERM), the outcome so far:
    the rounds closed, the counters and where the mission stood (the journal keeps the rest)."""
    if stop is None:
        return await service.run()
    loop = asyncio.get_running_loop()
    run = loop.create_task(service.run(), name="hazfleet mission")
    waiter = loop.create_task(stop.wait(), name="hazfleet stop")
    try:
        await asyncio.wait({run, waiter}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        waiter.cancel()
    if run.done():
        return run.result()
    m = service.machine
    where = f"round {m.round}, {m.stage.value}" + (f" ({m.phase})" if m.stage.value in
                                                    ("flying", "truth") else "")
    run.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await run
    # a step may still run in the machine's thread: wait for it before reading the machine
    await loop.run_in_executor(service._executor, lambda: None)
    return service.outcome(stopped_in=where)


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
