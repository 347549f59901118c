"""The planner service: a thin asyncio shell around :class:`planner.mission.machine.MissionRun`.

Everything the mission decides is decided by the machine; this shell only

* turns the fleet's typed events (:class:`fleet_link.fleet.facade.Fleet`: readings, mission
  progress, armed state, lost and returning vehicles, status warnings) into machine
  events, committed to the journal before the machine sees them
  (:class:`planner.mission.replay.JournaledMission`);
* runs each machine step in a one-thread executor (a step may solve a VRPP) and hands
  its actions to :class:`planner.service.actions.ActionRunner` (fleet commands, whose
  results come back here as events, and the bus); every task it starts is tracked and
  cancelled on :meth:`PlannerService.close`;
* fires the machine's timer (:meth:`MissionRun.next_timer`);
* on a resume, rebuilds nothing itself: the machine comes from the journal
  (:func:`planner.mission.replay.restore`) and the vehicles say what they hold now
  (:class:`~planner.mission.events.Resumed`).

It names no MAVLink message and imports no fleet_link module but the facade
(tests/test_package_graph.py); :func:`planner.service.wiring.open_mission` builds it.
The machine's clock is the wall clock (``time.time``), so that deadlines recorded
before a crash still mean something after it.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import time
from collections.abc import Awaitable, Callable
from typing import Any

import numpy as np

from fleet_link.fleet.events import (
    ArmedChanged,
    BatteryChanged,
    CleaningReport,
    FenceBreached,
    FleetEvent,
    HazardReading,
    ItemReached,
    LinkBack,
    LinkLost,
    MissionDone,
    ReadingsRefused,
    StatusLine,
)
from fleet_link.fleet.facade import Fleet
from hazmodel.scenario import Scenario
from planner.bus.planner_side import PlannerBus
from planner.errors import MissionError
from planner.mission import events as ev
from planner.mission.data import RoundRecord
from planner.mission.journal import Journal
from planner.mission.machine import MissionRun
from planner.mission.replay import JournaledMission
from planner.routing.sensing import warm_up
from planner.service.actions import ActionRunner
from planner.service.config import MissionOutcome, Role, ServiceConfig, ServiceError
from planner.service.discovery import find_roles

log = logging.getLogger(__name__)

__all__ = ["PlannerService"]

#: seconds without events after which the journal writes the actions it holds
IDLE_FLUSH_S = 0.05


class PlannerService:
    """Runs one mission over a fleet (see the module docstring).

    Args:
        scenario, positions_km: the mission's scenario and site layout.
        fleet: the :class:`~fleet_link.fleet.facade.Fleet` over the mission's open links.
        config: :class:`ServiceConfig`.
        bus: an open :class:`~planner.bus.planner_side.PlannerBus`, or None.
        journal: an open :class:`~planner.mission.journal.Journal`, or None.
        machine: a machine restored from a journal (a resume), else a new one is made.
        truth: the true hazards now (rehearsal only: strategies that use them).
        verdict: the external stop rule (rehearsal: the sim's truth); None is the belief's.
        now: the machine's clock (default: the wall clock).
    """

    def __init__(
        self, scenario: Scenario, positions_km: np.ndarray, fleet: Fleet,
        config: ServiceConfig | None = None, *, bus: PlannerBus | None = None,
        journal: Journal | None = None, machine: MissionRun | None = None,
        truth: Callable[[], np.ndarray] | None = None,
        verdict: Callable[[], bool] | None = None,
        now: Callable[[], float] = time.time,
    ) -> None:
        scenario = scenario.assumed()  # the planner's side never sees the world's [truth]
        self.scenario = scenario
        self.config = config or ServiceConfig()
        self.positions_km = np.asarray(positions_km, dtype=float)
        self.machine = machine or MissionRun(
            scenario, self.positions_km,
            self.config.mission_config(
                stop_rule="external" if verdict is not None else "belief"))
        self.resuming = machine is not None
        self.mission = JournaledMission(self.machine, journal)
        self.fleet = fleet
        self.now = now
        self.actions = ActionRunner(scenario, self.positions_km, fleet, self.config,
                                    self.machine, bus=bus, feed=lambda e: self.feed(e),
                                    spawn=self._spawn, truth=truth, verdict=verdict)
        self.roles: list[Role] = []
        self._names: dict[int, str] = {}  # sysid -> role name
        self._queue: asyncio.Queue = asyncio.Queue()
        self._tasks: set[asyncio.Task] = set()
        self._executor = concurrent.futures.ThreadPoolExecutor(1, "hazfleet-mission")
        self.step_seconds: list[tuple[str, float]] = []  # (event kind, seconds) per step
        self._packs = any(m is not None for m in self.machine.packs.models.values())
        self._closed = False

    @property
    def links(self) -> list[Any]:
        return self.fleet.links

    @property
    def slots(self) -> dict[str, Any]:
        """The roles by name, each with its fleet member (``.role``, ``.client``)."""
        return self.actions.slots

    def add_listener(self, callback: Callable[[str, dict[str, Any]], None]) -> None:
        """``callback(kind, info)`` on the mission's milestones (see
        :meth:`ActionRunner.add_listener`)."""
        self.actions.add_listener(callback)

    @property
    def records(self) -> list[RoundRecord]:
        return self.machine.records

    @property
    def counters(self) -> Any:
        return self.machine.counters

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

    def operator(self, action: str, vehicle: str | None = None, who: str = "") -> None:
        """An operator command for the machine (journaled like every event)."""
        self.feed(ev.Operator(action, vehicle, who))

    # -------------------------------------------------------------- the fleet

    async def discover(self) -> list[Role]:
        """Wait for the fleet and name its roles (:func:`planner.service.discovery.find_roles`:
        on a resume the journaled ones), adopt them and listen to them."""
        roles = await find_roles(self.fleet, self.config, self.scenario,
                                 self.machine if self.resuming else None)
        self._names = {role.sysid: role.name for role in roles}
        self.fleet.adopt(((role.sysid, role.kind) for role in roles), self._on_fleet_event)
        self.actions.take_roles(roles)
        log.info("fleet: %s", ", ".join(f"{r.name}=sysid {r.sysid}" for r in roles))
        self.roles = roles
        return roles

    def _on_fleet_event(self, event: FleetEvent) -> None:
        """What the fleet heard, as the machine's event (journaled when the loop takes it)."""
        if isinstance(event, ReadingsRefused):
            self.feed(ev.ReadingRefused(event.count))
            return
        name = self._names.get(event.sysid)
        if name is None:
            return  # not a member (a new vehicle, the world)
        if isinstance(event, HazardReading | CleaningReport):
            kind = "hazard" if isinstance(event, HazardReading) else "cleaning"
            self.feed(ev.ReadingIn(name, kind, event.mission_id, event.site, event.value))
        elif isinstance(event, ArmedChanged):
            self.feed(ev.Armed(name, event.armed))
        elif isinstance(event, ItemReached | MissionDone):
            kind = "reached" if isinstance(event, ItemReached) else "finished"
            self.feed(ev.Progress(name, kind, event.seq))
        elif isinstance(event, StatusLine):
            self.feed(ev.VehicleSays(name, event.level, event.text))
        elif isinstance(event, LinkLost):
            self.feed(ev.VehicleLost(name, event.silent_for))
        elif isinstance(event, LinkBack):
            self.feed(ev.VehicleBack(name))
        elif isinstance(event, FenceBreached):
            self.feed(ev.FenceBreach(name, event.text))
        elif isinstance(event, BatteryChanged) and self._packs:  # a scenario's packs
            self.feed(ev.BatteryIs(name, event.pct, event.time_left_s, event.critical))

    # -------------------------------------------------------------- the loop

    async def run(self) -> MissionOutcome:
        """Run the mission to its end; :meth:`discover` first (done here if not yet)."""
        if not self.slots:
            await self.discover()
        # the sensing search compiled (or loaded from numba's cache) before the first
        # round, in the machine's thread, not in round 1's plan while the vehicles wait
        await asyncio.get_running_loop().run_in_executor(
            self._executor, warm_up, self.scenario.routing.sensing)
        state_loop = self.actions.begin()
        fleet = ev.FleetFound(tuple((r.name, r.sysid, r.kind) for r in self.roles))
        await self._step(fleet)
        if self.resuming:
            await self._step(ev.Resumed(await self.actions.vehicle_reports()))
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
                return ev.TimerFired()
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
            self.actions.carry_out(action, spent)
        if any(isinstance(a, ev.RoundEnds) for a in actions):
            await self._journal_call("checkpoint")  # between rounds, not inside one

    async def settled(self) -> None:
        """Wait for a step that may still run in the machine's thread (after a cancel)."""
        await asyncio.get_running_loop().run_in_executor(self._executor, lambda: None)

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
        """Release the fleet (its links stay open), cancel tasks, close the journal
        (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for task in list(self._tasks):
            task.cancel()
        self.fleet.close()
        self._executor.shutdown(wait=True)
        if self.mission.journal is not None:
            self.mission.journal.close()
