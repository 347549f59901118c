"""The service's hands: the mission machine's actions carried out on the fleet and the bus.

:class:`ActionRunner` takes each action :class:`planner.mission.machine.MissionRun`
returns (from :class:`planner.service.shell.PlannerService`'s loop) and carries it out:
fleet commands through the facade (:class:`fleet_link.fleet.facade.Fleet`: upload and verify,
arm, start, return home, the world's round signal) as tracked tasks whose results go
back to the machine as events (``UploadDone``, ``CommandDone``, ``WorldStepped``), the
truth and the verdict a rehearsal gives, the bus messages, and the service's listener
notifications. It also holds the fleet's roles (each with its member), serves the operator's
control queryable on the bus, and on a resume asks every vehicle what it holds now.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from fleet_link.fleet.commands import (
    ArmVehicle,
    ReadHolding,
    ReadPreflight,
    ReturnHome,
    StartMission,
    StepWorld,
    SwapPack,
    UploadGeofence,
    UploadRoute,
    WorldStep,
)
from fleet_link.fleet.facade import Fleet, Member
from fleet_link.fleet.fence import FenceCircle, FencePolygon, Geofence
from hazmodel.area import AreaSpec
from hazmodel.ground_files import scenario_ground
from hazmodel.scenario import Scenario
from planner.bus.errors import BusError
from planner.bus.monitor_side import CONTROL_ACTIONS
from planner.bus.planner_side import PlannerBus
from planner.mission import events as ev
from planner.mission.machine import MissionRun
from planner.mission.publish import EventKind, Publication, PublishEvent
from planner.service.config import Role, ServiceConfig, ServiceError
from planner.service.publisher import MissionPublisher, VehicleTelemetry

__all__ = ["ActionRunner"]

log = logging.getLogger(__name__)

#: the machine's vehicle commands: the fleet's command, the machine's name, the task's
_COMMANDS = {ev.Arm: (ArmVehicle, "arm", "arm"), ev.Start: (StartMission, "start", "start"),
             ev.SendHome: (ReturnHome, "home", "return to launch")}


def geofence_of(area: AreaSpec) -> Geofence:
    """The scenario's area, zones and rally points as the fleet uploads them."""
    return Geofence(
        tuple(FencePolygon(p.inclusion, tuple(p.points)) for p in area.polygons),
        tuple(FenceCircle(c.inclusion, c.lat, c.lon, c.radius_m) for c in area.circles),
        tuple((r.lat, r.lon, r.alt) for r in area.rally))


@dataclass
class _Slot:
    """A role of the mission bound to its fleet member."""

    role: Role
    client: Member  # the fleet's member: position, battery, flavour

    @property
    def name(self) -> str:
        return self.role.name


class ActionRunner:
    """Carries out the machine's actions (see the module docstring).

    ``feed`` queues an event for the machine, ``spawn(coro, what)`` starts a tracked
    task (both the service's); ``truth``/``verdict`` as for the service.
    """

    def __init__(self, scenario: Scenario, positions_km: np.ndarray, fleet: Fleet,
                 config: ServiceConfig, machine: MissionRun, *, bus: PlannerBus | None,
                 feed: Callable[[Any], None],
                 spawn: Callable[[Awaitable[Any], str], asyncio.Task],
                 truth: Callable[[], np.ndarray] | None = None,
                 verdict: Callable[[], bool] | None = None) -> None:
        self.scenario = scenario
        self.positions_km = positions_km
        self.home = scenario.home
        self.fleet = fleet
        self.config = config
        self.machine = machine
        self.bus = bus
        self._feed = feed
        self._spawn = spawn
        self._truth = truth
        self._verdict = verdict
        self.slots: dict[str, _Slot] = {}
        fence = scenario.area.fence
        self.geofence = None if fence is None else geofence_of(fence)
        # with rally points, RTL goes to the nearest of them or home: missions end at home
        self.home_waypoint = bool(fence is not None and fence.rally)
        self.publisher = MissionPublisher(bus, self._telemetry)
        self._listeners: list[Callable[[str, dict[str, Any]], None]] = []

    # -------------------------------------------------------------- listeners (tests, tools)

    def add_listener(self, callback: Callable[[str, dict[str, Any]], None]) -> None:
        """``callback(kind, info)`` on ``round_started``, ``reading``, ``report``,
        ``vehicle_lost``, ``vehicle_returned``, ``verdict``, ``round_closed`` (on the loop;
        must not block)."""
        self._listeners.append(callback)

    def _notify(self, kind: str, **info: Any) -> None:
        for cb in list(self._listeners):
            try:
                cb(kind, info)
            except Exception:
                log.exception("service listener failed on %s", kind)

    # -------------------------------------------------------------- roles and control

    def take_roles(self, roles: list[Role]) -> None:
        """Bind each role to its fleet member (adopted already); serve operator control."""
        self.slots = {role.name: _Slot(role, self.fleet.member(role.sysid)) for role in roles}
        if self.bus is None:
            return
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
                self._feed, ev.Operator(action, vehicle, who, refused=reason or ""))
            return reason

        def on_malformed(reason: str) -> None:
            loop.call_soon_threadsafe(self._feed, ev.Operator("", None, "", refused=reason))

        try:
            self.bus.serve_control(on_control, on_malformed=on_malformed)
        except BusError as error:
            log.warning("operator control unavailable: %s", error)

    def begin(self) -> asyncio.Task:
        """Before round 1: the operating area on the bus, then the vehicles' states every
        ``state_period_s`` (the returned task)."""
        home = self.home
        ground = scenario_ground(self.scenario)
        self.publisher.publish_area(self.scenario.sites.half_width_km, self.positions_km,
                                    (home.lat, home.lon, home.alt), self.scenario.site_names(),
                                    None if ground is None else ground.outlines())
        return self._spawn(self.publisher.state_loop(self.config.state_period_s),
                           "state publisher")

    # -------------------------------------------------------------- actions

    def carry_out(self, action: Any, step_s: float) -> None:
        """Carry out one action of a step that took ``step_s`` seconds."""
        if isinstance(action, Publication):
            self.publisher.publish(action, step_s)
            if isinstance(action, PublishEvent) and action.kind in (
                    EventKind.VEHICLE_LOST, EventKind.VEHICLE_RETURNED):
                self._notify(action.kind.value, round=action.round, vehicle=action.vehicle)
        elif isinstance(action, ev.Upload):
            self._ask(UploadRoute(self._sysid(action.vehicle), action.sites,
                                  self._corners(action.sites), self.home_waypoint),
                      lambda r, a=action: ev.UploadDone(a.vehicle, a.flight, r.ok, r.retries,
                                                        r.error, r.mission_id, r.site_seqs,
                                                        r.items),
                      f"upload {action.vehicle}")
        elif isinstance(action, ev.UploadFence):
            if self.geofence is None:
                raise ServiceError("the mission asks for a geofence its scenario has not")
            self._ask(UploadGeofence(self._sysid(action.vehicle), self.geofence, action.check),
                      lambda r, v=action.vehicle: ev.FenceDone(
                          v, r.ok, r.retries, r.error, r.uploaded, r.fence_items,
                          r.rally_items), f"geofence {action.vehicle}")
        elif isinstance(action, ev.Arm | ev.Start | ev.SendHome):
            command, what, task = _COMMANDS[type(action)]
            flight = 0 if isinstance(action, ev.SendHome) else action.flight
            self._ask(command(self._sysid(action.vehicle)),
                      lambda r, v=action.vehicle, f=flight, w=what: ev.CommandDone(
                          v, f, w, r.ok, r.retries, r.error), task)
        elif isinstance(action, ev.SignalRound):
            self._ask(StepWorld(action.round, self.config.mission.command_attempts),
                      lambda r, n=action.round: self._world_stepped(n, r), "round signal")
        elif isinstance(action, ev.SwapPack):
            self._spawn(self._swap(action.vehicle), f"swap {action.vehicle}")
        elif isinstance(action, ev.CheckPreflight):
            self._ask(ReadPreflight(self._sysid(action.vehicle), self.config.preflight_wait_s),
                      lambda r, v=action.vehicle: ev.PreflightDone(
                          v, r.heard, r.armable, r.gps_fix, r.battery_pct, r.home_m),
                      f"preflight {action.vehicle}")
        elif isinstance(action, ev.PreflightTable):
            self._notify("preflight", table=action)
        elif isinstance(action, ev.Watch):
            self.fleet.watch(self._sysid(action.vehicle), action.mission_id, action.site_seqs)
        elif isinstance(action, ev.NeedTruth):
            if self._truth is None:
                raise ServiceError(f"strategy {self.machine.config.strategy} needs the true "
                                   "hazards, which only a rehearsal has")
            self._feed(ev.TruthIs(action.round, action.phase,
                                  tuple(float(x) for x in self._truth())))
        elif isinstance(action, ev.NeedVerdict):
            if self._verdict is None:
                raise ServiceError("the mission's stop rule needs a verdict nobody gives")
            self._notify("verdict", round=action.round)
            self._feed(ev.VerdictIs(action.round, bool(self._verdict())))
        elif isinstance(action, ev.ReadingAccepted):
            self._notify("reading" if action.phase == "sensing" else "report",
                         round=action.round, vehicle=action.vehicle, site=action.site,
                         value=action.value)
        elif isinstance(action, ev.RoundBegins):
            self._notify("round_started", round=action.round)
        elif isinstance(action, ev.RoundEnds):
            self._notify("round_closed", round=action.round, record=self.machine.records[-1])
        elif isinstance(action, ev.MissionEnded):
            if action.error:
                log.error("mission failed: %s", action.error)

    def _sysid(self, vehicle: str) -> int:
        return self.slots[vehicle].role.sysid

    def _corners(self, sites: tuple[int, ...]) -> tuple:
        """Each leg's detour corners around the no-go zones (km), none without an area."""
        planner = self.machine.planner
        if planner is None or planner.travel is None:
            return ()
        return planner.travel.route_corners(sites)

    def _ask(self, command: Any, answer: Callable[[Any], Any], what: str) -> None:
        """Carry ``command`` out on the fleet as a tracked task; feed ``answer(result)``."""

        async def ask() -> None:
            self._feed(answer(await self.fleet.execute(command)))

        self._spawn(ask(), what)

    async def _swap(self, vehicle: str) -> None:
        """The world's field team swaps the pack; without one, the operator is told."""
        res = await self.fleet.execute(SwapPack(self._sysid(vehicle)))
        if not res.ok:
            log.warning("%s: swap its pack (%s)", vehicle, res.error)
            if self.bus is not None:
                self.publisher.publish(PublishEvent(
                    EventKind.BATTERY, f"swap the pack by hand: {res.error}", "warning",
                    vehicle, self.machine.round), 0.0)

    def _world_stepped(self, new_round: int, step: WorldStep) -> ev.WorldStepped:
        if step.present:
            return ev.WorldStepped(new_round, step.ok, retries=step.retries)
        if self.config.world_required:
            return ev.WorldStepped(new_round, False)
        return ev.WorldStepped(new_round, True, present=False)

    async def vehicle_reports(self) -> tuple[ev.VehicleReport, ...]:
        """What every vehicle says of itself now (a resume): its mission (downloaded, with
        its open flight's id if it is that flight's), its progress (waited for up to
        ``resume_wait_s``) and armed state."""
        slots = list(self.slots.values())
        await self.fleet.wait_for_progress((s.role.sysid for s in slots),
                                           self.config.resume_wait_s)
        flights = self.machine.open_flights()
        held = await asyncio.gather(*(self.fleet.execute(ReadHolding(
            s.role.sysid, flights.get(s.name),
            self._corners(flights[s.name][1]) if s.name in flights else (),
            self.home_waypoint)) for s in slots))
        return tuple(ev.VehicleReport(s.name, h.present, h.armed, h.mission_id, h.current_seq,
                                      h.finished) for s, h in zip(slots, held, strict=True))

    # -------------------------------------------------------------- the bus

    def _telemetry(self) -> dict[str, VehicleTelemetry]:
        """Every vehicle of the mission as its link sees it now (for its state on the bus)."""
        out = {}
        for slot in self.slots.values():
            pos, bat = slot.client.position, slot.client.battery
            out[slot.name] = VehicleTelemetry(
                slot.role.sysid, slot.role.kind, slot.client.flavor.name,
                None if pos is None else pos.lat, None if pos is None else pos.lon,
                None if bat is None else bat.remaining_pct, self.machine.packs.text(slot.name))
        return out
