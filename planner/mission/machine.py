"""The whole mission as one pure, synchronous, I/O-free state machine: :class:`MissionRun`.

In the style of aioquic's ``QuicConnection``: the caller feeds events with the time they
happened (:meth:`MissionRun.handle`), asks when the next timer is due
(:meth:`MissionRun.next_timer`) and fires it (:class:`TimerFired`), and carries out the
actions each call returns (:mod:`planner.mission.events`, the bus messages of
:mod:`planner.mission.publish`). It reads no clock, does no I/O and owns no randomness:
the same events at the same times give the same actions, which is what makes the journal,
resume and ``hazfleet replay`` work. Solves (PyVRP) run inside :meth:`handle`.

Here is the round loop of Algorithm 2 over :class:`planner.core.RoundPlanner`: sense (upload
every UAV route, then arm all, then start all, then wait), update, clean (the same: all rovers
armed before any starts, so those sharing a site arrive in the order the ground truth
assumes), update, the stop rule, the world's round signal; the stage changes only through
:data:`planner.mission.stages.STAGE_TRANSITIONS` (:meth:`MissionRun._move`). Its parts have
their own state: the phase's flights (:class:`planner.mission.phase.PhaseFlights`), the
rounds' records (:class:`planner.mission.rounds.RoundBook`), the operator and a restart
(:class:`planner.mission.control.Control`), the geofence (:class:`~.fencing.Fencing`), the
packs (:class:`~.battery.Packs`) and the preflight check (:class:`~.preflight.Preflight`).
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

from hazmodel.scenario import Scenario
from planner.bus.messages import EventLevel, VehicleStatus
from planner.core import RoundPlanner
from planner.errors import MissionError
from planner.mission.battery import Packs
from planner.mission.checks import Checks
from planner.mission.control import Control, Effect
from planner.mission.data import MissionConfig, MissionCounters, RoundRecord, VehicleState
from planner.mission.data import WorldEstimated as Estimated
from planner.mission.events import (
    Armed,
    BatteryIs,
    CommandDone,
    FenceBreach,
    FenceDone,
    FleetFound,
    HomeReason,
    MissionEnded,
    NeedTruth,
    NeedVerdict,
    Operator,
    Phase,
    PreflightDone,
    Progress,
    ReadingIn,
    ReadingRefused,
    Resumed,
    RoundBegins,
    RoundEnds,
    SendHome,
    SignalRound,
    TimerFired,
    TruthIs,
    UploadDone,
    VehicleBack,
    VehicleLost,
    VehicleSays,
    VerdictIs,
    WorldStepped,
)
from planner.mission.fencing import Fencing
from planner.mission.outbox import Outbox
from planner.mission.phase import PhaseFlights
from planner.mission.preflight import Preflight
from planner.mission.publish import (
    EventKind,
    PublishBelief,
    PublishLinkAlive,
    PublishLinkLost,
    PublishRound,
    RoundPhase,
    plan_publications,
)
from planner.mission.rounds import RoundBook
from planner.mission.stages import STAGE_TRANSITIONS, Stage, StageTrigger
from planner.mission.summary import state_summary
from planner.strategies.base import Strategy
from planner.strategies.registry import make_strategy

__all__ = ["MissionRun"]

E, G = EventKind, StageTrigger


class MissionRun(Checks):
    """One mission (see the module docstring). ``positions_km``: the site layout (n, 2).
    ``strategy``: the strategy to plan with, named ``config.strategy`` (default: a new
    :func:`~planner.strategies.registry.make_strategy` of that name)."""

    def __init__(self, scenario: Scenario, positions_km: np.ndarray,
                 config: MissionConfig | None = None, strategy: Strategy | None = None) -> None:
        self.scenario = scenario = scenario.assumed()  # the world's [truth] never reaches it
        self.config = config or MissionConfig()
        self.positions_km = np.asarray(positions_km, dtype=float)
        if self.positions_km.shape != (scenario.sites.count, 2):
            raise MissionError(f"{scenario.name}: {scenario.sites.count} sites expected, the "
                               f"layout has shape {self.positions_km.shape}")
        self._strategy = strategy or make_strategy(self.config.strategy)  # unknown: fails now
        if self._strategy.name != self.config.strategy:
            raise MissionError(f"the strategy is {self._strategy.name!r}, the mission's config "
                               f"names {self.config.strategy!r}")
        self.reading_range = self.config.reading_range(scenario)  # outside: refused, counted
        self.total_rounds = self.config.max_rounds or scenario.run.max_rounds
        self._stage = Stage.DISCOVERING
        self.round = 0
        self.phase = Phase.SENSING
        self.planner: RoundPlanner | None = None
        self.vehicles: dict[str, VehicleState] = {}
        self.counters = MissionCounters()
        self.ended: MissionEnded | None = None
        self._out = Outbox()
        self.control = Control()
        self.flights = PhaseFlights(scenario, self.config, self.vehicles, self.counters,
                                    self._out, self.reading_range)
        self.book = RoundBook()
        self.fencing = Fencing(scenario.has_ground, self.config, self.vehicles, self.counters,
                               self._out)
        self.packs = Packs(scenario, self.config, self.vehicles, self.counters, self._out)
        self.preflight = Preflight(self.config.preflight, self.vehicles, self._out)
        self._now = 0.0

    # ================================================================ the interface

    @property
    def stage(self) -> Stage:
        return self._stage

    @property
    def records(self) -> list[RoundRecord]:
        """The record of every closed round, in order."""
        return self.book.records

    @property
    def paused(self) -> bool:
        """The operator's pause holds (the mission stops after its round)."""
        return self.control.paused

    def next_timer(self) -> float | None:
        """When the earliest timer is due (the events' clock), or None."""
        due = [t for t in (self.flights.next_timer(), self.packs.next_timer()) if t is not None]
        return min(due, default=None)

    def handle(self, event: Any, now: float) -> list[Any]:
        """Feed one event that happened at ``now``; return the actions to carry out."""
        self._now = float(now)
        handler = self._HANDLERS.get(type(event))
        if handler is None:
            raise MissionError(f"not a mission event: {event!r}")
        if self._stage is Stage.ENDED and not isinstance(event, _AFTER_THE_END):
            if isinstance(event, ReadingIn | ReadingRefused):
                self.counters.readings_dropped += (event.count
                                                   if isinstance(event, ReadingRefused) else 1)
            return self._out.take()
        try:
            handler(self, event)
        except Exception:
            self._out.take()  # nothing of a refused event is carried out
            raise
        return self._out.take()

    def flight_states(self) -> dict[str, str]:
        """The current phase's flights: vehicle -> state (for tests and the monitor)."""
        return self.flights.states()

    def open_flights(self) -> dict[str, tuple[int, tuple[int, ...]]]:
        """The current phase's flights not yet ended: vehicle -> (mission id, sites)."""
        return self.flights.open_flights()

    def available(self, kind: Literal["uav", "ugv"]) -> list[str]:
        """The vehicles of ``kind`` this round plans for (alive, not resting, not recalled,
        fenced, not waiting for a pack)."""
        return [v.name for v in self.vehicles.values()
                if v.kind == kind and v.alive and not v.recalled and self.packs.allowed(v.name)
                and v.rest_until_round <= self.round and self.fencing.allowed(v.name)]

    def state_summary(self) -> dict[str, Any]:
        """A plain summary of where the mission stands (equal states give equal summaries):
        :func:`planner.mission.summary.state_summary`."""
        return state_summary(self)

    # ================================================================ the stage

    def _move(self, trigger: StageTrigger) -> Stage:
        """The one way the stage changes (:data:`~planner.mission.stages.STAGE_TRANSITIONS`)."""
        nxt = STAGE_TRANSITIONS.get((self._stage, trigger))
        if nxt is None:
            raise MissionError(f"no stage transition from {self._stage} on {trigger}")
        self._stage = nxt
        return nxt

    def _event(self, kind: EventKind, message: str, *, level: EventLevel = "info",
               vehicle: str | None = None) -> None:
        self._out.event(self.round, kind, message, level=level, vehicle=vehicle)

    def _status(self, vehicle: str, status: VehicleStatus, task: str, *,
                reached: int | None = None, total: int | None = None) -> None:
        """The vehicle's status; its progress is its flight's unless given."""
        flown, items = self.flights.progress_of(vehicle)
        self._out.status(self.round, vehicle, status, task,
                         reached=flown if reached is None else reached,
                         total=items if total is None else total)

    def _publish_belief(self) -> None:
        assert self.planner is not None
        b = self.planner.belief
        self._out.emit(PublishBelief.of(self.round, b.mu, b.var, b.resolved))

    def _end(self, finished: bool, reason: str, error: str = "") -> None:
        self._move(G.END)
        self.flights.stop_timers()
        t_end = self.round if finished else (self.round if error or reason.startswith("abort")
                                             else self.total_rounds)
        self.ended = MissionEnded(t_end, finished, reason, error)
        self._out.emit(PublishRound(t_end, RoundPhase.FINISHED))
        self._event(E.MISSION_FINISHED, f"mission ended after round {t_end}: {reason}",
                    level="error" if error else "info")
        for v in self.vehicles.values():
            if v.alive:
                self._status(v.name, "idle", "mission finished", reached=0, total=0)
        self._out.emit(self.ended)

    # ================================================================ discovery

    def _on_fleet(self, ev: FleetFound) -> None:
        if self._stage is not Stage.DISCOVERING:
            # a resumed shell rediscovers the fleet: it must be the journaled one
            now = sorted((n, s, k) for n, s, k in ev.vehicles)
            was = sorted((v.name, v.sysid, v.kind) for v in self.vehicles.values())
            if now != was:
                raise MissionError(f"the fleet changed: journaled {was}, found {now}")
            return
        for name, sysid, kind in ev.vehicles:
            if kind not in ("uav", "ugv"):
                raise MissionError(f"{name}: kind must be uav or ugv, got {kind!r}")
            self.vehicles[name] = VehicleState(name, int(sysid), kind)  # type: ignore[arg-type]
        uavs = [v.name for v in self.vehicles.values() if v.kind == "uav"]
        ugvs = [v.name for v in self.vehicles.values() if v.kind == "ugv"]
        if not uavs or not ugvs:
            raise MissionError(f"a mission needs a UAV and a rover (got {uavs + ugvs})")
        self.planner = RoundPlanner(self.positions_km, self.scenario, self._strategy,
                                    self.config.seed, uavs=uavs, ugvs=ugvs)
        for v in self.vehicles.values():
            self._out.emit(PublishLinkAlive(v.name))
            self._status(v.name, "idle", "waiting for round 1", reached=0, total=0)
        self._open()

    # ================================================================ the round loop

    def _begin_round(self, t: int) -> None:
        self.round = t
        self.book.begin()
        self._out.emit(RoundBegins(t))
        self._out.emit(PublishRound(t, RoundPhase.SENSING, total_rounds=self.total_rounds))
        uavs = self.available("uav")
        self._event(E.ROUND_STARTED, f"round {t}: sensing with {', '.join(uavs) or 'no UAV'}")
        self._plan_phase(Phase.SENSING)

    def _plan_phase(self, phase: Phase) -> None:
        """Plan ``phase`` once the packs it waits for are swapped (:class:`Packs`)."""
        self.phase = phase
        if self.packs.begin_phase(self._kind, self.round, self._now):
            self._move(G.WAIT_PACKS)
            return
        self._plan_now()

    def _plan_now(self) -> None:
        """Plan the phase now, or first ask for the truth if the strategy needs it."""
        assert self.planner is not None
        if self.planner.strategy.uses_truth:
            self._move(G.ASK_TRUTH)
            self._out.emit(NeedTruth(self.round, self.phase))
            return
        self._solve_and_fly(None)

    def _on_truth(self, ev: TruthIs) -> None:
        if self._stage is Stage.TRUTH and ev.round == self.round and ev.phase == self.phase:
            self._solve_and_fly(np.asarray(ev.hazard, dtype=float))  # else a stale answer

    def _solve_and_fly(self, truth: np.ndarray | None) -> None:
        assert self.planner is not None
        t, phase = self.round, self.phase
        sensing = phase is Phase.SENSING
        solve = self.planner.sensing_plan if sensing else self.planner.cleaning_plan
        names = self.available(self._kind)
        plan = solve(t, truth, names, self.packs.percents(self._kind, names))
        self.packs.planned()
        self.book.plans[phase] = plan
        for action in plan_publications(plan, phase, t, self.planner.travel):
            self._out.emit(action)
        self._move(G.FLY)
        self.flights.start(plan, phase, t)
        self._advance()

    def _advance(self) -> None:
        """Move the phase on (:meth:`PhaseFlights.advance`); close it once every flight ended."""
        if self._stage is Stage.FLYING and self.flights.advance():
            self._close_phase()

    # ---------------------------------------------------------------- the vehicles' answers

    def _on_answer(self, ev: UploadDone | CommandDone | Progress) -> None:
        """An upload's or command's result, a flight's progress: may move the phase on."""
        if _ANSWERS[type(ev)](self.flights, ev, self._now):
            self._advance()

    def _on_armed(self, ev: Armed) -> None:
        """A heartbeat's armed state (a disarm while running: the flight's abort grace)."""
        if ev.vehicle in self.vehicles:
            self.vehicles[ev.vehicle].armed = ev.armed
            self.flights.armed(ev.vehicle, ev.armed, self._now)

    def _on_reading(self, ev: ReadingIn) -> None:
        if self._stage is not Stage.FLYING:
            self.counters.readings_dropped += 1
        elif self.flights.reading(ev, self._now):
            self._advance()

    def _on_refused(self, ev: ReadingRefused) -> None:
        self.counters.readings_dropped += ev.count

    def _on_timer(self, _ev: TimerFired) -> None:
        self.flights.timers_due(self._now)
        if self._stage is Stage.PACKS and self.packs.timer_due(self._kind, self._now, self.round):
            self._plan_now()
        self._advance()

    # ---------------------------------------------------------------- vehicles

    def _on_lost(self, ev: VehicleLost) -> None:
        self._lost(ev.vehicle, f"no heartbeat for {ev.silent_for:.1f} s")

    def _lost(self, name: str, why: str) -> None:
        v = self.vehicles.get(name)
        if v is None or not v.alive:
            return
        v.alive = False
        self.fencing.lost(name)
        self.counters.vehicles_lost += 1
        self._out.emit(PublishLinkLost(v.name))
        self._status(v.name, "lost", why)
        self._event(E.VEHICLE_LOST, f"{why}; dropped from the round", level="warning",
                    vehicle=v.name)
        if self.flights.lose(v.name, self._now):
            self._advance()
        self._fenced()

    def _on_back(self, ev: VehicleBack) -> None:
        v = self.vehicles.get(ev.vehicle)
        if v is None or v.alive:
            return
        v.alive = True
        self.counters.vehicles_returned += 1
        self._out.emit(PublishLinkAlive(v.name))
        self._status(v.name, "idle", "back; planned from the next round", reached=0, total=0)
        self._event(E.VEHICLE_RETURNED, "heartbeats again; planned from the next round",
                    vehicle=v.name)

    def _on_says(self, ev: VehicleSays) -> None:
        if ev.vehicle in self.vehicles and self.control.first_said(self.round, ev):
            self._event(E.VEHICLE_SAYS, ev.text, level="error" if ev.level == "error"
                        else "warning", vehicle=ev.vehicle)

    # ---------------------------------------------------------------- operator and resume

    def _on_operator(self, ev: Operator) -> None:
        """The operator's command, as :meth:`Control.command` decides it."""
        order = self.control.command(ev, round_index=self.round,
                                     ended=self._stage is Stage.ENDED, vehicles=self.vehicles)
        self._event(order.kind, order.message, level=order.level, vehicle=order.vehicle)
        if order.effect is Effect.RESUME and self._stage is Stage.PAUSED:
            self._next_round()
        elif order.effect is Effect.REPLAN:
            self.vehicles[ev.vehicle].recalled = False
        elif order.effect is Effect.RECALL:
            self.vehicles[ev.vehicle].recalled = True
            self.flights.recall(ev.vehicle, HomeReason.RECALL, self._now)
            self._advance()
        elif order.effect is Effect.ABORT:
            for v in self.vehicles.values():
                v.recalled = True
                self.flights.recall(v.name, HomeReason.ABORT, self._now)
            self._end(False, "aborted by the operator")

    def _on_resumed(self, ev: Resumed) -> None:
        """The recorded state against what the vehicles say now (docs/journal.md), as
        :class:`Control` decides it; vehicles that do not answer are lost."""
        self.counters.resumes += 1
        self._event(E.RESUMED, f"planner restarted in round {self.round} ({self._stage.value}, "
                    f"{self.phase})", level="warning")
        present, absent = self.control.answering(ev.reports, self.vehicles)
        self._recheck(present)  # the geofence, the swaps, the preflight (Checks)
        for name, rep in present.items():
            v = self.vehicles[name]
            if not v.alive:
                self._on_back(VehicleBack(v.name))
            v.armed = rep.armed
            if v.homing:
                self._out.emit(SendHome(v.name, v.homing))
        again = self.control.ask_again(self._stage, self.round, self.phase)
        if again is not None:
            self._out.emit(again)
        elif self._stage is Stage.FLYING:
            self.flights.reconcile(present, self.control.reconcile, self._now)
        for name in absent:  # last: losing one may close the phase and plan the next
            self._lost(name, "does not answer after the planner's restart")
        self._advance()

    # ---------------------------------------------------------------- closing

    def _close_phase(self) -> None:
        assert self.planner is not None
        t = self.round
        self.packs.swap_spent(self._kind, t)  # swapped while the other kind flies
        outcomes = self.flights.outcomes(self.book.plans[self.phase])
        if self.phase is Phase.SENSING:
            self.planner.ingest_readings(t, self.book.sensing_closed(t, outcomes))
            self._publish_belief()
            self.flights.clear()
            self._out.emit(PublishRound(t, RoundPhase.CLEANING))
            self._plan_phase(Phase.CLEANING)
            return
        reports = self.book.cleaning_reports(
            t, outcomes, self.planner.cleaning_visits(self.book.plans[Phase.CLEANING]))
        mu_before = self.planner.belief.mu.copy()
        self.planner.ingest_reports(t, reports)
        self._publish_belief()
        self.flights.clear()
        b = self.planner.belief
        record = self.book.close(t, reports, outcomes, mu_before, b.mu, b.var, b.resolved,
                                 self.planner.world_estimates())
        est = None if record.estimates is None else Estimated.of(record.estimates)
        self._out.emit(PublishRound(t, RoundPhase.CLOSED, estimates=est and est.estimates))
        if est is not None:  # a strategy that learns the world: its estimates, journaled
            self._out.emit(est)
        self._event(E.ROUND_CLOSED, f"round {t}: {len(record.readings)} reading(s), "
                    f"{len(reports)} cleaning report(s), {record.sites_resolved_belief} site(s) "
                    "resolved in the belief")
        self._out.emit(RoundEnds(t, len(record.readings), len(reports),
                                 record.sites_resolved_belief, record.remaining_belief))
        if self.config.stop_rule == "external":
            self._move(G.ASK_VERDICT)
            self._out.emit(NeedVerdict(t))
            return
        self._after_verdict(bool(b.resolved.all()))

    def _on_verdict(self, ev: VerdictIs) -> None:
        if self._stage is Stage.VERDICT and ev.round == self.round:  # else a stale answer
            self._after_verdict(ev.done)

    def _after_verdict(self, done: bool) -> None:
        if done:
            self._end(True, "every site is safe")
        elif self.round >= self.total_rounds:
            self._end(False, f"the horizon T = {self.total_rounds} was reached")
        elif self.paused:
            self._move(G.HOLD)
            self._event(E.PAUSED, f"paused after round {self.round} by the operator")
        else:
            self._next_round()

    def _next_round(self) -> None:
        if self.config.world:
            self._move(G.SIGNAL_WORLD)
            self._out.emit(SignalRound(self.round + 1))
        else:
            self._begin_round(self.round + 1)

    def _on_world(self, ev: WorldStepped) -> None:
        if self._stage is not Stage.WORLD or ev.round != self.round + 1:
            return
        self.counters.retries += ev.retries
        if not ev.ok:
            self._end(False, "the world did not step",
                      error=f"the simulator's world did not step to round {ev.round}")
            return
        self._begin_round(ev.round)

    _HANDLERS: dict[type, Any] = {
        FleetFound: _on_fleet, VehicleLost: _on_lost, VehicleBack: _on_back,
        UploadDone: _on_answer, CommandDone: _on_answer, Progress: _on_answer,
        Armed: _on_armed, ReadingIn: _on_reading, ReadingRefused: _on_refused,
        VehicleSays: _on_says, WorldStepped: _on_world, TruthIs: _on_truth,
        VerdictIs: _on_verdict, Operator: _on_operator, TimerFired: _on_timer,
        Resumed: _on_resumed, FenceDone: Checks._on_fence, FenceBreach: Checks._on_breach,
        BatteryIs: Checks._on_battery, PreflightDone: Checks._on_preflight,
    }


#: the part of the phase's flights that takes each kind of answer
_ANSWERS: dict[type, Any] = {UploadDone: PhaseFlights.upload_done,
                             CommandDone: PhaseFlights.command_done,
                             Progress: PhaseFlights.progress}

#: what an ended mission still listens to: a restarted shell, a vehicle's "going home",
#: and an operator's command (refused, and said so on the events topic)
_AFTER_THE_END = (Resumed, FleetFound, CommandDone, Operator)
