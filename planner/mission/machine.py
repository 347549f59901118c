"""The whole mission as one pure, synchronous, I/O-free state machine: :class:`MissionRun`.

In the style of aioquic's ``QuicConnection``: the caller feeds events with the
time they happened (:meth:`MissionRun.handle`), asks when the next timer is due
(:meth:`MissionRun.next_timer`) and fires it (a :class:`TimerFired` event), and
carries out the actions each call returns (:mod:`planner.mission.events`). The
machine reads no clock, does no I/O and owns no randomness: the same events at
the same times give the same actions, which is what makes the journal, resume
and ``hazfleet replay`` work. Solves (PyVRP) run inside :meth:`handle`; the
asyncio shell calls it in an executor.

The round loop of Algorithm 2 lives here, over :class:`planner.core.RoundPlanner`:
sense (upload every UAV route, then arm all, then start all, then wait), update,
clean (the same for the rovers: all uploaded and armed before any starts, so that
rovers sharing a site arrive in the order the ground truth assumes), update,
the stop rule, the world's round signal. Each flight's life is an explicit state
(:mod:`planner.mission.flights`: :class:`FlightState`, moved only through
:data:`TRANSITIONS`); its deadline and its grace period after a disarm are named
timers. Operator commands (pause, resume, recall, abort) and a resume after a
crash (:class:`Resumed`: reconcile the recorded state with what the vehicles say)
are events like the others.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict
from typing import Any, Literal

import numpy as np

from hazmodel.scenario import Scenario, reading_bounds
from planner.beliefs import CleanReport, Reading
from planner.core import RoundPlanner
from planner.errors import MissionError
from planner.mission.control import OperatorAndResume
from planner.mission.data import (
    MissionConfig,
    MissionCounters,
    Phase,
    RoundRecord,
    Stage,
    VehicleState,
)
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
    VehicleSays,
    VerdictIs,
    WorldStepped,
)
from planner.mission.flights import (
    OPEN,
    Flight,
    FlightOutcome,
    FlightState,
    flight_deadline_s,
)
from planner.routing.problems import Plan
from planner.strategies.base import Strategy
from planner.strategies.registry import make_strategy

S = FlightState

__all__ = ["MissionRun"]

# ----------------------------------------------------------------------------- the machine


class MissionRun(OperatorAndResume):
    """One mission (see the module docstring). ``positions_km``: the site layout (n, 2).
    ``strategy``: the strategy to plan with, named ``config.strategy`` (default: a new
    :func:`~planner.strategies.registry.make_strategy` of that name)."""

    def __init__(self, scenario: Scenario, positions_km: np.ndarray,
                 config: MissionConfig | None = None, strategy: Strategy | None = None) -> None:
        self.scenario = scenario
        self.config = config or MissionConfig()
        self.positions_km = np.asarray(positions_km, dtype=float)
        if self.positions_km.shape != (scenario.sites.count, 2):
            raise MissionError(f"{scenario.name}: {scenario.sites.count} sites expected, the "
                               f"layout has shape {self.positions_km.shape}")
        # an unknown name fails now, not at round 1
        self._strategy = make_strategy(self.config.strategy) if strategy is None else strategy
        if self._strategy.name != self.config.strategy:
            raise MissionError(f"the strategy is {self._strategy.name!r}, the mission's config "
                               f"names {self.config.strategy!r}")
        low, high = reading_bounds(scenario)
        if self.config.max_reading is not None:
            high = self.config.max_reading
        self.reading_range = (low, high)  # a hazard reading outside it is refused, counted
        self.total_rounds = self.config.max_rounds or scenario.run.max_rounds
        self.stage = Stage.DISCOVERING
        self.round = 0
        self.phase: Phase = "sensing"
        self.planner: RoundPlanner | None = None
        self.vehicles: dict[str, VehicleState] = {}
        self.counters = MissionCounters()
        self.records: list[RoundRecord] = []
        self.paused = False
        self.ended: MissionEnded | None = None
        self._flights: dict[str, Flight] = {}  # this phase's, by vehicle
        self._outcomes: dict[str, FlightOutcome] = {}
        self._plans: dict[str, Plan] = {}
        self._sensing: tuple[FlightOutcome, ...] = ()
        self._readings: tuple[Reading, ...] = ()
        self._next_flight = 0
        self._timers: dict[tuple[str, int], float] = {}  # (name, flight id) -> due
        self._said: set[tuple[int, str, str]] = set()
        self._now = 0.0
        self._out: list[Any] = []

    # ================================================================ the interface

    def next_timer(self) -> float | None:
        """When the earliest timer is due (the events' clock), or None."""
        return min(self._timers.values()) if self._timers else None

    def handle(self, event: Any, now: float) -> list[Any]:
        """Feed one event that happened at ``now``; return the actions to carry out."""
        self._now = float(now)
        handler = self._HANDLERS.get(type(event))
        if handler is None:
            raise MissionError(f"not a mission event: {event!r}")
        if self.stage is Stage.ENDED and not isinstance(event, _AFTER_THE_END):
            if isinstance(event, ReadingIn | ReadingRefused):
                self.counters.readings_dropped += getattr(event, "count", 1)
            return self._flush()
        try:
            handler(self, event)
        except Exception:
            self._out.clear()  # nothing of a refused event is carried out
            raise
        return self._flush()

    def flight_states(self) -> dict[str, str]:
        """The current phase's flights: vehicle -> state (for tests and the monitor)."""
        return {v: f.state.value for v, f in self._flights.items()}

    def open_flights(self) -> dict[str, tuple[int, tuple[int, ...]]]:
        """The current phase's flights not yet ended: vehicle -> (mission id, sites)."""
        return {v: (f.mission_id, f.sites) for v, f in self._flights.items() if f.state in OPEN}

    def available(self, kind: Literal["uav", "ugv"]) -> list[str]:
        """The vehicles of ``kind`` this round plans for (alive, not resting, not recalled)."""
        return [v.name for v in self.vehicles.values()
                if v.kind == kind and v.alive and not v.recalled
                and v.rest_until_round <= self.round]

    def state_summary(self) -> dict[str, Any]:
        """A plain summary of where the mission stands (equal states give equal summaries)."""
        b = self.planner.belief if self.planner is not None else None
        return {
            "stage": self.stage.value, "round": self.round, "phase": self.phase,
            "paused": self.paused, "counters": self.counters.as_dict(),
            "flights": {v: (f.id, f.state.value, sorted(f.values.items()), list(f.order),
                            f.max_reached_seq, sorted(f.reached), f.attempts, f.retries, f.ran,
                            f.saw_finish, f.mission_id, f.started_at)
                        for v, f in self._flights.items()},
            "vehicles": {v.name: (v.alive, v.armed, v.rest_until_round, v.recalled, v.homing)
                         for v in self.vehicles.values()},
            "timers": sorted((k[0], k[1], t) for k, t in self._timers.items()),
            "rounds": [(r.round, r.readings, r.reports, r.remaining_belief)
                       for r in self.records],
            "sensing_counts": None if self.planner is None
            else self.planner.sensing_counts.tolist(),
            "mu": None if b is None else b.mu.tolist(),
            "var": None if b is None else b.var.tolist(),
            "ended": None if self.ended is None else asdict(self.ended),
        }

    # ================================================================ small helpers

    def _flush(self) -> list[Any]:
        out, self._out = self._out, []
        return out

    def _emit(self, action: Any) -> None:
        self._out.append(action)

    def _publish(self, topic: str, **fields: Any) -> None:
        self._emit(Publish(topic, fields))

    def _event(self, kind: str, message: str, *, level: str = "info",
               vehicle: str | None = None) -> None:
        self._publish("event", kind=kind, message=message[:500], level=level, vehicle=vehicle,
                      round=self.round or None)

    def _status(self, vehicle: str, status: str, task: str, *, reached: int | None = None,
                total: int | None = None) -> None:
        f = self._flights.get(vehicle)
        self._publish("vehicle", vehicle=vehicle, status=status, task=task,
                      round=self.round or None,
                      reached=reached if reached is not None else (len(f.reached) if f else 0),
                      total=total if total is not None else (f.items if f else 0))

    def _publish_belief(self) -> None:
        assert self.planner is not None
        b = self.planner.belief
        self._publish("belief", round=self.round, mu=b.mu.tolist(),
                      sigma=np.sqrt(np.maximum(b.var, 0.0)).tolist(),
                      resolved=[bool(x) for x in b.resolved])

    def _remaining_belief(self) -> float:
        assert self.planner is not None
        b = self.planner.belief
        return math.fsum(float(m) for m, r in zip(b.mu, b.resolved) if not r)

    def _send_home(self, vehicle: str, reason: str) -> None:
        self.vehicles[vehicle].homing = reason
        self._emit(SendHome(vehicle, reason))

    def _set_timer(self, name: str, flight: Flight, due: float) -> None:
        self._timers[(name, flight.id)] = due

    def _cancel_timers(self, flight: Flight) -> None:
        for key in [k for k in self._timers if k[1] == flight.id]:
            del self._timers[key]

    def _end(self, finished: bool, reason: str, error: str = "") -> None:
        self.stage = Stage.ENDED
        self._timers.clear()
        t_end = self.round if finished else (self.round if error or reason.startswith("abort")
                                             else self.total_rounds)
        self.ended = MissionEnded(t_end, finished, reason, error)
        self._publish("round", round=t_end, phase="finished")
        self._event("mission_finished", f"mission ended after round {t_end}: {reason}",
                    level="error" if error else "info")
        for v in self.vehicles.values():
            if v.alive:
                self._status(v.name, "idle", "mission finished", reached=0, total=0)
        self._emit(self.ended)

    # ================================================================ discovery

    def _on_fleet(self, ev: FleetFound) -> None:
        if self.stage is not Stage.DISCOVERING:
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
        self.planner = RoundPlanner(self.positions_km, self.scenario,
                                    self._strategy, self.config.seed,
                                    uavs=uavs, ugvs=ugvs)
        for v in self.vehicles.values():
            self._publish("link_alive", vehicle=v.name)
            self._status(v.name, "idle", "waiting for round 1", reached=0, total=0)
        self._begin_round(1)

    # ================================================================ the round loop

    def _begin_round(self, t: int) -> None:
        self.round = t
        self._plans.clear()
        self._emit(RoundBegins(t))
        self._publish("round", round=t, phase="sensing", total_rounds=self.total_rounds)
        uavs = self.available("uav")
        self._event("round_started", f"round {t}: sensing with {', '.join(uavs) or 'no UAV'}")
        self._plan_phase("sensing")

    def _plan_phase(self, phase: Phase) -> None:
        """Plan ``phase`` now, or first ask for the truth if the strategy needs it."""
        self.phase = phase
        assert self.planner is not None
        if self.planner.strategy.uses_truth:
            self.stage = Stage.TRUTH
            self._emit(NeedTruth(self.round, phase))
            return
        self._solve_and_fly(None)

    def _on_truth(self, ev: TruthIs) -> None:
        if self.stage is not Stage.TRUTH or ev.round != self.round or ev.phase != self.phase:
            return  # a stale answer
        self._solve_and_fly(np.asarray(ev.hazard, dtype=float))

    def _solve_and_fly(self, truth: np.ndarray | None) -> None:
        assert self.planner is not None
        t, phase = self.round, self.phase
        if phase == "sensing":
            plan = self.planner.sensing_plan(t, truth, self.available("uav"))
        else:
            plan = self.planner.cleaning_plan(t, truth, self.available("ugv"))
        self._plans[phase] = plan
        summary = {"objective": float(plan.objective), "feasible": bool(plan.feasible),
                   "vehicles": [r.vehicle for r in plan.routes]}
        self._publish("round", round=t, phase=phase, **{phase: summary})
        for route in plan.routes:
            self._publish("route", vehicle=route.vehicle, round=t, phase=phase,
                          sites=list(route.sites), distance_km=float(route.distance_km),
                          loads=list(route.loads) if phase == "cleaning" else None)
        text = "; ".join(f"{r.vehicle}: {'-'.join(map(str, r.sites)) or 'stays'}"
                         for r in plan.routes)
        self._event("plan", f"{phase} plan (objective {plan.objective:.1f}): "
                    f"{text or 'no vehicle'}")
        self._start_phase(plan)

    def _start_phase(self, plan: Plan) -> None:
        self.stage = Stage.FLYING
        self._flights.clear()
        self._outcomes = {}
        kind: Literal["uav", "ugv"] = "uav" if plan.phase == "sensing" else "ugv"
        for route in plan.routes:
            if not route.sites:
                self._outcomes[route.vehicle] = FlightOutcome(
                    route.vehicle, "skipped", (), (), {}, {}, 0, 0.0, 0.0)
                self._status(route.vehicle, "idle", f"{plan.phase} round {self.round}: "
                             "nothing to do", reached=0, total=0)
                continue
            self._next_flight += 1
            c = self.config
            deadline = (flight_deadline_s(self.scenario, kind, route.distance_km,
                                          len(route.sites), factor=c.deadline_factor,
                                          slack_s=c.deadline_slack_s) / c.time_scale
                        + c.protocol_slack_s)
            f = Flight(self._next_flight, route.vehicle, plan.phase, self.round,
                        tuple(route.sites), tuple(route.loads), deadline)
            self._flights[route.vehicle] = f
            self._status(f.vehicle, "uploading", f"{f.phase} round {f.round}: uploading",
                         reached=0, total=0)
            self._emit(self._upload_action(f))
        self._advance()

    def _upload_action(self, f: Flight) -> Upload:
        return Upload(f.vehicle, f.id, f.phase, f.round, f.sites,
                      f.loads if f.phase == "cleaning" else ())

    def _advance(self) -> None:
        """Move the phase on: all uploads done -> arm all; all armed -> start all; all
        flights ended -> close the phase."""
        if self.stage is not Stage.FLYING:
            return
        states = [f.state for f in self._flights.values()]
        if S.UPLOADING in states:
            return
        if S.UPLOADED in states:
            for f in self._flights.values():
                if f.state is S.UPLOADED:
                    f.move("arm")
                    f.attempts = 1
                    self._status(f.vehicle, "arming", f"{f.phase} round {f.round}: arming")
                    self._emit(Arm(f.vehicle, f.id))
            return
        if S.ARMING in states:
            return
        if S.ARMED in states:
            for f in self._flights.values():
                if f.state is S.ARMED:
                    f.move("start")
                    f.attempts = 1
                    self._emit(Start(f.vehicle, f.id))
            return
        if any(s in OPEN for s in states):
            return
        self._close_phase()

    # ---------------------------------------------------------------- flight results

    def _flight(self, vehicle: str, flight_id: int | None = None) -> Flight | None:
        f = self._flights.get(vehicle)
        if f is None or (flight_id is not None and f.id != flight_id):
            return None
        return f

    def _on_upload(self, ev: UploadDone) -> None:
        f = self._flight(ev.vehicle, ev.flight)
        if f is None or f.state is not S.UPLOADING:
            return
        f.retries += ev.retries
        if ev.ok:
            f.mission_id = ev.mission_id
            f.seq_of = {int(site): int(seq) for site, seq in ev.site_seqs}
            f.items = ev.items
            f.move("uploaded")
        elif self.vehicles[f.vehicle].alive and f.attempts < self.config.upload_attempts:
            f.attempts += 1
            f.retries += 1
            self._emit(self._upload_action(f))
            return
        else:
            self.counters.upload_failures += 1
            self._event("upload_failed", f"mission upload failed after {f.attempts} "
                        f"attempt(s): {ev.error}"[:300], level="warning", vehicle=f.vehicle)
            f.move("upload_failed")
            self._close_flight(f)
        self._advance()

    def _on_command(self, ev: CommandDone) -> None:
        if ev.command == "home":
            v = self.vehicles.get(ev.vehicle)
            if v is not None and ev.ok:
                v.homing = ""
            return  # best effort: nothing else waits for it
        f = self._flight(ev.vehicle, ev.flight)
        want = S.ARMING if ev.command == "arm" else S.STARTING
        if f is None or f.state is not want:
            return
        f.retries += ev.retries
        ok = ev.ok or (ev.command == "start" and (f.ran or bool(f.values)))
        if ok:
            if ev.command == "arm":
                f.move("armed")
            else:
                self._running(f)
        elif self.vehicles[f.vehicle].alive and f.attempts < self.config.command_attempts:
            f.attempts += 1
            f.retries += 1
            self._emit(Arm(f.vehicle, f.id) if ev.command == "arm" else Start(f.vehicle, f.id))
            return
        else:
            self.counters.start_failures += 1
            f.move("arm_failed" if ev.command == "arm" else "start_failed")
            self._close_flight(f)
        self._advance()

    def _running(self, f: Flight) -> None:
        f.move("started")
        f.started_at = self._now
        self._set_timer("deadline", f, self._now + f.deadline_s)
        self._status(f.vehicle, "active", f"{f.phase} round {f.round}: {len(f.sites)} site(s)")
        self._check_finished(f)

    def _check_finished(self, f: Flight) -> None:
        if f.state is S.RUNNING and f.saw_finish and (f.ran or f.values):
            f.move("finished")
            self._close_flight(f)

    def _on_progress(self, ev: Progress) -> None:
        f = self._flights.get(ev.vehicle)
        if f is None or f.state not in (S.ARMING, S.ARMED, S.STARTING, S.RUNNING):
            return
        if ev.kind == "reached":
            f.reached.add(ev.seq)
            f.max_reached_seq = max(f.max_reached_seq, ev.seq)
            f.ran = True
            self._status(ev.vehicle, "active", f"{f.phase} round {f.round}: "
                         f"{len(f.sites)} site(s)")
        elif ev.kind == "finished":
            f.saw_finish = True
        self._check_finished(f)
        self._advance()

    def _on_armed(self, ev: Armed) -> None:
        """A heartbeat's armed state. Disarmed while running starts the abort grace: a
        state, not a transition, since at a high speedup a whole short flight can fit
        between two heartbeats (the shell feeds the first heartbeat after every start)."""
        v = self.vehicles.get(ev.vehicle)
        if v is None:
            return
        v.armed = ev.armed
        f = self._flights.get(ev.vehicle)
        if f is None or f.state is not S.RUNNING:
            return
        if ev.armed:
            self._timers.pop(("abort_grace", f.id), None)
        elif ("abort_grace", f.id) not in self._timers:
            self._set_timer("abort_grace", f, self._now + self.config.abort_grace_s)

    def _plausible(self, kind: str, value: Any) -> bool:
        """A hazard reading is a finite number in :attr:`reading_range`; a cleaning report
        is 1.0 (hazard remains) or 0.0 (safe). Anything else never reaches a belief."""
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            return False
        value = float(value)
        if kind == "hazard":
            low, high = self.reading_range
            return math.isfinite(value) and low <= value <= high
        return value in (0.0, 1.0)

    def _on_reading(self, ev: ReadingIn) -> None:
        f = self._flights.get(ev.vehicle)
        want = "sensing" if ev.kind == "hazard" else "cleaning"
        if (self.stage is not Stage.FLYING or f is None or f.phase != want or not f.mission_id
                or ev.mission_id != f.mission_id or ev.site not in f.sites
                or ev.site in f.values):
            self.counters.readings_dropped += 1
            return
        if not self._plausible(ev.kind, ev.value):
            # NaN, infinite, negative or absurd: refused and counted, never fed to a belief
            # (the site's reading then counts as lost when the flight closes)
            self.counters.readings_dropped += 1
            self.counters.readings_out_of_range += 1
            low, high = self.reading_range
            what = (f"a hazard reading outside [{low:g}, {high:g}]" if ev.kind == "hazard"
                    else "a cleaning report other than 0 or 1")
            self._event("reading_refused", f"{ev.vehicle}: {what} for site {ev.site} "
                        f"({ev.value!r}): refused", level="warning", vehicle=ev.vehicle)
            return
        f.values[ev.site] = float(ev.value)
        f.arrivals[ev.site] = self._now
        f.order.append(ev.site)
        self._emit(ReadingAccepted(f.round, f.phase, f.vehicle, ev.site, float(ev.value)))
        self._check_finished(f)
        self._advance()

    def _on_refused(self, ev: ReadingRefused) -> None:
        self.counters.readings_dropped += ev.count

    def _on_timer(self, _ev: TimerFired) -> None:
        due = sorted((t, k) for k, t in self._timers.items() if t <= self._now)
        for _, key in due:
            if self._timers.pop(key, None) is None:
                continue
            name, flight_id = key
            f = next((x for x in self._flights.values() if x.id == flight_id), None)
            if f is None or f.state is not S.RUNNING:
                continue
            if name == "deadline":
                f.move("deadline")
                self._close_flight(f)
            elif name == "abort_grace" and self.vehicles[f.vehicle].armed is False:
                if all(s in f.values for s in f.sites):
                    f.move("finished")  # every reading is in: only the finish was missed
                else:
                    f.move("disarmed")
                self._close_flight(f)
        self._advance()

    # ---------------------------------------------------------------- vehicles

    def _on_lost(self, ev: VehicleLost) -> None:
        self._lost(ev.vehicle, f"no heartbeat for {ev.silent_for:.1f} s")

    def _lost(self, name: str, why: str) -> None:
        v = self.vehicles.get(name)
        if v is None or not v.alive:
            return
        v.alive = False
        self.counters.vehicles_lost += 1
        self._publish("link_lost", vehicle=v.name)
        self._status(v.name, "lost", why)
        self._event("vehicle_lost", f"{why}; dropped from the round", level="warning",
                    vehicle=v.name)
        f = self._flights.get(v.name)
        if f is not None and f.state in OPEN:
            f.move("lost")
            self._close_flight(f)
            self._advance()

    def _on_back(self, ev: VehicleBack) -> None:
        v = self.vehicles.get(ev.vehicle)
        if v is None or v.alive:
            return
        v.alive = True
        self.counters.vehicles_returned += 1
        self._publish("link_alive", vehicle=v.name)
        self._status(v.name, "idle", "back; planned from the next round", reached=0, total=0)
        self._event("vehicle_returned", "heartbeats again; planned from the next round",
                    vehicle=v.name)

    def _on_says(self, ev: VehicleSays) -> None:
        if ev.vehicle not in self.vehicles:
            return
        self._said = {k for k in self._said if k[0] == self.round}
        key = (self.round, ev.vehicle, ev.text)
        if key in self._said:
            return
        self._said.add(key)
        self._event("vehicle_says", ev.text, level="error" if ev.level == "error" else "warning",
                    vehicle=ev.vehicle)

    # ---------------------------------------------------------------- closing

    def _close_flight(self, f: Flight) -> None:
        self._cancel_timers(f)
        f.ended_at = self._now
        status = f.state.value
        v = self.vehicles[f.vehicle]
        if status in ("upload_failed", "start_failed") and not v.alive:
            status = "lost"
        self.counters.retries += f.retries
        what = "reading" if f.phase == "sensing" else "cleaning report"
        if f.retries:
            self._event("retry", f"{f.phase}: {f.retries} resend(s) or re-attempt(s)",
                        level="debug", vehicle=f.vehicle)
        if status == "timeout":
            self.counters.vehicles_timed_out += 1
            v.rest_until_round = self.round + 1 + self.config.timed_out_rest_rounds
            self._event("vehicle_timeout", f"{f.phase} mission not finished within "
                        f"{f.deadline_s:.1f} s; dropped from the round", level="warning",
                        vehicle=f.vehicle)
            self._status(f.vehicle, "returning", "timed out: sent home")
            self._send_home(f.vehicle, "timeout")
        elif status == "aborted":
            self.counters.vehicles_aborted += 1
            if not v.recalled and self.stage is not Stage.ENDED:
                self._event("vehicle_aborted", f"{f.phase} mission abandoned: the vehicle "
                            f"disarmed after {len(f.values)}/{len(f.sites)} {what}s",
                            level="warning", vehicle=f.vehicle)
                self._status(f.vehicle, "idle", f"{f.phase} round {f.round}: aborted by the "
                             "vehicle")
        elif status == "finished":
            self._status(f.vehicle, "done", f"{f.phase} round {f.round}: finished, "
                         f"{len(f.values)}/{len(f.sites)} {what}s", reached=f.items)
        elif status in ("upload_failed", "start_failed"):
            self._status(f.vehicle, "idle", f"{f.phase} round {f.round}: {status}")
        elapsed = self._now - f.started_at if f.started_at is not None else 0.0
        self._outcomes[f.vehicle] = FlightOutcome(
            f.vehicle, status, f.sites, (), {}, {}, f.retries, f.deadline_s, elapsed)

    def _final_outcome(self, f: Flight) -> FlightOutcome:
        """The outcome with every reading that arrived while the phase was open."""
        base = self._outcomes[f.vehicle]
        lost, unobserved = f.missing(base.status)
        if f.phase == "sensing":
            self.counters.readings_received += len(f.values)
            self.counters.readings_lost += len(lost)
            self.counters.readings_unobserved += len(unobserved)
        else:
            self.counters.reports_received += len(f.values)
            self.counters.reports_lost += len(lost)
        if lost:
            what = "reading" if f.phase == "sensing" else "cleaning report"
            where = "while the planner was down or on the link" if f.resumed else "on the link"
            self._event("reading_dropped", f"{len(lost)} {what}(s) lost {where} (sites "
                        f"{', '.join(map(str, lost))})", level="warning", vehicle=f.vehicle)
        return FlightOutcome(f.vehicle, base.status, f.sites, tuple(f.order), dict(f.values),
                             dict(f.arrivals), f.retries, f.deadline_s, base.elapsed_s)

    def _phase_outcomes(self, plan: Plan) -> tuple[FlightOutcome, ...]:
        out = []
        for route in plan.routes:
            f = self._flights.get(route.vehicle)
            out.append(self._final_outcome(f) if f is not None
                       else self._outcomes[route.vehicle])
        return tuple(out)

    def _close_phase(self) -> None:
        assert self.planner is not None
        t = self.round
        plan = self._plans[self.phase]
        outcomes = self._phase_outcomes(plan)
        by_vehicle = {o.vehicle: o for o in outcomes}
        if self.phase == "sensing":
            # readings in plan order (route by route), as the belief update lists them
            self._readings = tuple(
                Reading(site, float(by_vehicle[r.vehicle].values[site]), t)
                for r in plan.routes for site in r.sites if site in by_vehicle[r.vehicle].values)
            self._sensing = outcomes
            self.planner.ingest_readings(t, self._readings)
            self._publish_belief()
            self._flights.clear()
            self._publish("round", round=t, phase="cleaning")
            self._plan_phase("cleaning")
            return
        reports = tuple(
            CleanReport(v.site, v.planned, bool(by_vehicle[v.vehicle].values[v.site] >= 0.5), t)
            for v in self.planner.cleaning_visits(plan)
            if v.site in by_vehicle[v.vehicle].values)
        mu_before = self.planner.belief.mu.copy()
        self.planner.ingest_reports(t, reports)
        self._publish_belief()
        self._flights.clear()
        b = self.planner.belief
        record = RoundRecord(
            round=t, sensing_plan=self._plans["sensing"], cleaning_plan=plan,
            readings=self._readings, reports=reports, sensing=self._sensing, cleaning=outcomes,
            mu_before_reports=mu_before, mu_after=b.mu.copy(), mean_variance=float(b.var.mean()),
            sites_resolved_belief=int(b.resolved.sum()),
            remaining_belief=self._remaining_belief())
        self.records.append(record)
        self._publish("round", round=t, phase="closed")
        self._event("round_closed", f"round {t}: {len(record.readings)} reading(s), "
                    f"{len(reports)} cleaning report(s), {record.sites_resolved_belief} site(s) "
                    "resolved in the belief")
        self._emit(RoundEnds(t, len(record.readings), len(reports), record.sites_resolved_belief,
                             record.remaining_belief))
        if self.config.stop_rule == "external":
            self.stage = Stage.VERDICT
            self._emit(NeedVerdict(t))
            return
        self._after_verdict(bool(b.resolved.all()))

    def _on_verdict(self, ev: VerdictIs) -> None:
        if self.stage is not Stage.VERDICT or ev.round != self.round:
            return
        self._after_verdict(ev.done)

    def _after_verdict(self, done: bool) -> None:
        if done:
            self._end(True, "every site is safe")
        elif self.round >= self.total_rounds:
            self._end(False, f"the horizon T = {self.total_rounds} was reached")
        elif self.paused:
            self.stage = Stage.PAUSED
            self._event("paused", f"paused after round {self.round} by the operator")
        else:
            self._next_round()

    def _next_round(self) -> None:
        if self.config.world:
            self.stage = Stage.WORLD
            self._emit(SignalRound(self.round + 1))
        else:
            self._begin_round(self.round + 1)

    def _on_world(self, ev: WorldStepped) -> None:
        if self.stage is not Stage.WORLD or ev.round != self.round + 1:
            return
        self.counters.retries += ev.retries
        if not ev.ok:
            self._end(False, "the world did not step",
                      error=f"the simulator's world did not step to round {ev.round}")
            return
        self._begin_round(ev.round)

    _HANDLERS: dict[type, Any] = {
        FleetFound: _on_fleet, VehicleLost: _on_lost, VehicleBack: _on_back,
        UploadDone: _on_upload, CommandDone: _on_command, Progress: _on_progress,
        Armed: _on_armed, ReadingIn: _on_reading, ReadingRefused: _on_refused,
        VehicleSays: _on_says, WorldStepped: _on_world, TruthIs: _on_truth,
        VerdictIs: _on_verdict, Operator: OperatorAndResume._on_operator,
        TimerFired: _on_timer, Resumed: OperatorAndResume._on_resumed,
    }


#: what an ended mission still listens to: a restarted shell, a vehicle's "going home",
#: and an operator's command (refused, and said so on the events topic)
_AFTER_THE_END = (Resumed, FleetFound, CommandDone, Operator)
