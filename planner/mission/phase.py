"""One phase's flights, from their uploads to their outcomes: :class:`PhaseFlights`.

A part of :class:`planner.mission.machine.MissionRun` with its own state: the current
phase's flights (:class:`planner.mission.flights.Flight`, moved only through their
table), how the ended ones ended, and their named timers (a flight's ``deadline`` and its
``abort_grace`` after a disarm). The machine hands it each vehicle's answer with the time
it came; a method that returns True has changed a flight, and the machine then moves the
phase on (:meth:`PhaseFlights.advance`: all uploaded -> arm all; all armed -> start all;
all ended -> the machine closes the phase). The vehicles' states and the counters are the
machine's, shared with this part; the actions go to the machine's
:class:`planner.mission.outbox.Outbox`.
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Mapping
from types import MappingProxyType

from hazmodel.scenario import Scenario
from planner.bus.messages import VehicleStatus
from planner.mission.control import Reconcile
from planner.mission.data import MissionConfig, MissionCounters, VehicleState, plausible_reading
from planner.mission.events import (
    Arm,
    Command,
    CommandDone,
    HomeReason,
    Phase,
    Progress,
    ProgressKind,
    ReadingAccepted,
    ReadingIn,
    ReadingKind,
    SendHome,
    Start,
    Upload,
    UploadDone,
    VehicleReport,
    Watch,
)
from planner.mission.flights import (
    OPEN,
    Flight,
    FlightOutcome,
    FlightState,
    FlightStatus,
    FlightTrigger,
    flight_deadline_s,
)
from planner.mission.outbox import Outbox
from planner.mission.publish import EventKind
from planner.routing.problems import Plan

__all__ = ["FlightTimer", "PhaseFlights"]

S, T, E = FlightState, FlightTrigger, EventKind


class FlightTimer(enum.StrEnum):
    DEADLINE = "deadline"  # the flight's time is up
    ABORT_GRACE = "abort_grace"  # its vehicle said disarmed while running


class PhaseFlights:
    """The current phase's flights and their timers (see the module docstring)."""

    def __init__(self, scenario: Scenario, config: MissionConfig,
                 vehicles: Mapping[str, VehicleState], counters: MissionCounters, out: Outbox,
                 reading_range: tuple[float, float]) -> None:
        self.scenario = scenario
        self.config = config
        self.vehicles = vehicles
        self.counters = counters
        self.out = out
        self.reading_range = reading_range
        self._flights: dict[str, Flight] = {}  # by vehicle
        self._outcomes: dict[str, FlightOutcome] = {}
        self._timers: dict[tuple[FlightTimer, int], float] = {}  # (name, flight id) -> due
        self._next_flight = 0

    # ================================================================ what it shows

    @property
    def current(self) -> Mapping[str, Flight]:
        """The current phase's flights by vehicle (a read-only view)."""
        return MappingProxyType(self._flights)

    def next_timer(self) -> float | None:
        return min(self._timers.values()) if self._timers else None

    def states(self) -> dict[str, str]:
        return {v: f.state.value for v, f in self._flights.items()}

    def open_flights(self) -> dict[str, tuple[int, tuple[int, ...]]]:
        return {v: (f.mission_id, f.sites) for v, f in self._flights.items() if f.state in OPEN}

    def progress_of(self, vehicle: str) -> tuple[int, int]:
        """(items reached, items on the vehicle) of the vehicle's flight, (0, 0) for none."""
        f = self._flights.get(vehicle)
        return (len(f.reached), f.items) if f else (0, 0)

    def summary(self) -> tuple[dict[str, tuple], list[tuple[str, int, float]]]:
        """The flights and the timers, as :meth:`MissionRun.state_summary` lists them."""
        flights = {v: (f.id, f.state.value, sorted(f.values.items()), list(f.order),
                       f.max_reached_seq, sorted(f.reached), f.attempts, f.retries, f.ran,
                       f.saw_finish, f.mission_id, f.started_at)
                   for v, f in self._flights.items()}
        return flights, sorted((k[0], k[1], t) for k, t in self._timers.items())

    # ================================================================ small helpers

    def _status(self, f: Flight, status: VehicleStatus, task: str, *,
                reached: int | None = None) -> None:
        self.out.status(f.round, f.vehicle, status, task,
                        reached=len(f.reached) if reached is None else reached, total=f.items)

    def _set_timer(self, name: FlightTimer, f: Flight, due: float) -> None:
        self._timers[(name, f.id)] = due

    def _cancel_timers(self, f: Flight) -> None:
        for key in [k for k in self._timers if k[1] == f.id]:
            del self._timers[key]

    def send_home(self, vehicle: str, reason: HomeReason) -> None:
        self.vehicles[vehicle].homing = reason
        self.out.emit(SendHome(vehicle, reason))

    def _flight(self, vehicle: str, flight_id: int) -> Flight | None:
        f = self._flights.get(vehicle)
        return f if f is not None and f.id == flight_id else None

    @staticmethod
    def upload_action(f: Flight) -> Upload:
        return Upload(f.vehicle, f.id, f.phase, f.round, f.sites,
                      f.loads if f.phase is Phase.CLEANING else ())

    # ================================================================ the phase

    def start(self, plan: Plan, phase: Phase, round_index: int) -> None:
        """A flight for every route that has a site (each uploaded); the others skipped."""
        self._flights.clear()
        self._outcomes = {}
        kind = "uav" if phase is Phase.SENSING else "ugv"
        for route in plan.routes:
            if not route.sites:
                self._outcomes[route.vehicle] = FlightOutcome(
                    route.vehicle, FlightStatus.SKIPPED, (), (), {}, {}, 0, 0.0, 0.0)
                self.out.status(round_index, route.vehicle, "idle",
                                f"{phase} round {round_index}: nothing to do", reached=0,
                                total=0)
                continue
            self._next_flight += 1
            c = self.config
            deadline = (flight_deadline_s(self.scenario, kind, route.distance_km,
                                          len(route.sites), factor=c.deadline_factor,
                                          slack_s=c.deadline_slack_s) / c.time_scale
                        + c.protocol_slack_s)
            f = Flight(self._next_flight, route.vehicle, phase, round_index,
                       tuple(route.sites), tuple(route.loads), deadline)
            self._flights[route.vehicle] = f
            self.out.status(f.round, f.vehicle, "uploading", f"{f.phase} round {f.round}: "
                            "uploading", reached=0, total=0)
            self.out.emit(self.upload_action(f))

    def advance(self) -> bool:
        """Arm all once all are uploaded, start all once all are armed; True once every
        flight has ended (the phase is over)."""
        states = [f.state for f in self._flights.values()]
        if S.UPLOADING in states:
            return False
        if S.UPLOADED in states:
            for f in self._flights.values():
                if f.state is S.UPLOADED:
                    f.move(T.ARM)
                    f.attempts = 1
                    self._status(f, "arming", f"{f.phase} round {f.round}: arming")
                    self.out.emit(Arm(f.vehicle, f.id))
            return False
        if S.ARMING in states:
            return False
        if S.ARMED in states:
            for f in self._flights.values():
                if f.state is S.ARMED:
                    f.move(T.START)
                    f.attempts = 1
                    self.out.emit(Start(f.vehicle, f.id))
            return False
        return not any(s in OPEN for s in states)

    def clear(self) -> None:
        self._flights.clear()

    def stop_timers(self) -> None:
        self._timers.clear()

    # ================================================================ the vehicles' answers

    def upload_done(self, ev: UploadDone, now: float) -> bool:
        f = self._flight(ev.vehicle, ev.flight)
        if f is None or f.state is not S.UPLOADING:
            return False
        f.retries += ev.retries
        if ev.ok:
            f.mission_id = ev.mission_id
            f.seq_of = {int(site): int(seq) for site, seq in ev.site_seqs}
            f.items = ev.items
            f.move(T.UPLOADED)
        elif self.vehicles[f.vehicle].alive and f.attempts < self.config.upload_attempts:
            f.attempts += 1
            f.retries += 1
            self.out.emit(self.upload_action(f))
            return False
        else:
            self.counters.upload_failures += 1
            self.out.event(f.round, E.UPLOAD_FAILED, f"mission upload failed after "
                           f"{f.attempts} attempt(s): {ev.error}"[:300], level="warning",
                           vehicle=f.vehicle)
            f.move(T.UPLOAD_FAILED)
            self._close(f, now)
        return True

    def command_done(self, ev: CommandDone, now: float) -> bool:
        if ev.command is Command.HOME:
            v = self.vehicles.get(ev.vehicle)
            if v is not None and ev.ok:
                v.homing = None
            return False  # best effort: nothing else waits for it
        f = self._flight(ev.vehicle, ev.flight)
        arm = ev.command is Command.ARM
        if f is None or f.state is not (S.ARMING if arm else S.STARTING):
            return False
        f.retries += ev.retries
        if ev.ok or (not arm and (f.ran or bool(f.values))):
            if arm:
                f.move(T.ARMED)
            else:
                self._running(f, now)
        elif self.vehicles[f.vehicle].alive and f.attempts < self.config.command_attempts:
            f.attempts += 1
            f.retries += 1
            self.out.emit(Arm(f.vehicle, f.id) if arm else Start(f.vehicle, f.id))
            return False
        else:
            self.counters.start_failures += 1
            f.move(T.ARM_FAILED if arm else T.START_FAILED)
            self._close(f, now)
        return True

    def _running(self, f: Flight, now: float) -> None:
        f.move(T.STARTED)
        f.started_at = now
        self._set_timer(FlightTimer.DEADLINE, f, now + f.deadline_s)
        self._status(f, "active", f"{f.phase} round {f.round}: {len(f.sites)} site(s)")
        self._check_finished(f, now)

    def _check_finished(self, f: Flight, now: float) -> None:
        if f.state is S.RUNNING and f.saw_finish and (f.ran or f.values):
            f.move(T.FINISHED)
            self._close(f, now)

    def progress(self, ev: Progress, now: float) -> bool:
        f = self._flights.get(ev.vehicle)
        if f is None or f.state not in (S.ARMING, S.ARMED, S.STARTING, S.RUNNING):
            return False
        if ev.kind is ProgressKind.REACHED:
            f.reached.add(ev.seq)
            f.max_reached_seq = max(f.max_reached_seq, ev.seq)
            f.ran = True
            self._status(f, "active", f"{f.phase} round {f.round}: {len(f.sites)} site(s)")
        else:
            f.saw_finish = True
        self._check_finished(f, now)
        return True

    def armed(self, vehicle: str, armed: bool, now: float) -> None:
        """Disarmed while running starts the abort grace: a state, not a transition, since
        at a high speedup a whole short flight can fit between two heartbeats (the shell
        feeds the first heartbeat after every start)."""
        f = self._flights.get(vehicle)
        if f is None or f.state is not S.RUNNING:
            return
        if armed:
            self._timers.pop((FlightTimer.ABORT_GRACE, f.id), None)
        elif (FlightTimer.ABORT_GRACE, f.id) not in self._timers:
            self._set_timer(FlightTimer.ABORT_GRACE, f, now + self.config.abort_grace_s)

    def reading(self, ev: ReadingIn, now: float) -> bool:
        """A reading or report: taken if it belongs to the vehicle's flight of its phase and
        is plausible (:func:`plausible_reading`); refused and counted otherwise."""
        f = self._flights.get(ev.vehicle)
        if (f is None or f.phase is not ev.kind.phase or not f.mission_id
                or ev.mission_id != f.mission_id or ev.site not in f.sites
                or ev.site in f.values):
            self.counters.readings_dropped += 1
            return False
        if not plausible_reading(ev.kind, ev.value, self.reading_range):
            # NaN, infinite, negative or absurd: refused and counted, never fed to a belief
            # (the site's reading then counts as lost when the flight closes)
            self.counters.readings_dropped += 1
            self.counters.readings_out_of_range += 1
            low, high = self.reading_range
            what = (f"a hazard reading outside [{low:g}, {high:g}]"
                    if ev.kind is ReadingKind.HAZARD else "a cleaning report other than 0 or 1")
            self.out.event(f.round, E.READING_REFUSED, f"{ev.vehicle}: {what} for site "
                           f"{ev.site} ({ev.value!r}): refused", level="warning",
                           vehicle=ev.vehicle)
            return False
        f.values[ev.site] = float(ev.value)
        f.arrivals[ev.site] = now
        f.order.append(ev.site)
        self.out.emit(ReadingAccepted(f.round, f.phase, f.vehicle, ev.site, float(ev.value)))
        self._check_finished(f, now)
        return True

    def timers_due(self, now: float) -> None:
        """Fire every timer due by ``now``, the earliest first."""
        due = sorted((t, k) for k, t in self._timers.items() if t <= now)
        for _, key in due:
            if self._timers.pop(key, None) is None:
                continue
            name, flight_id = key
            f = next((x for x in self._flights.values() if x.id == flight_id), None)
            if f is None or f.state is not S.RUNNING:
                continue
            if name is FlightTimer.DEADLINE:
                f.move(T.DEADLINE)
                self._close(f, now)
            elif self.vehicles[f.vehicle].armed is False:  # the abort grace is over
                # every reading is in: only the finish was missed
                f.move(T.FINISHED if all(s in f.values for s in f.sites) else T.DISARMED)
                self._close(f, now)

    def lose(self, vehicle: str, now: float) -> bool:
        """The vehicle is lost: its open flight ends ``lost`` at once."""
        f = self._flights.get(vehicle)
        if f is None or f.state not in OPEN:
            return False
        f.move(T.LOST)
        self._close(f, now)
        return True

    def breach(self, vehicle: str, text: str, now: float, trigger: FlightTrigger = T.BREACHED
               ) -> tuple[int | None, int | None] | None:
        """The vehicle breached its geofence (or, ``FAILSAFE``, its battery failsafe
        tripped): its flight (starting or running) ends ``breached`` (``aborted``), its
        readings kept; returns the leg it was on (None: no such flight)."""
        f = self._flights.get(vehicle)
        if f is None or f.state not in (S.STARTING, S.RUNNING):
            return None
        leg = f.breach_leg()
        f.move(trigger)
        f.breach_text, f.failsafe = text, trigger is T.FAILSAFE
        self._close(f, now)
        return leg

    def recall(self, vehicle: str, reason: HomeReason, now: float) -> None:
        """End the vehicle's flight; one that may be under way (starting, running) goes home."""
        f = self._flights.get(vehicle)
        if f is None or f.state not in OPEN:
            return
        if f.state in (S.STARTING, S.RUNNING) and self.vehicles[vehicle].alive:
            self.send_home(vehicle, reason)
        f.move(T.RECALLED)
        self._close(f, now)

    # ================================================================ after a restart

    def reconcile(self, reports: Mapping[str, VehicleReport],
                  decide: Callable[[FlightState, int, VehicleReport], Reconcile],
                  now: float) -> None:
        """Each open flight whose vehicle answers (``reports``) against what it says now:
        ``decide`` chooses (docs/journal.md), this carries it out. Nothing that may have run
        is run again."""
        for f in list(self._flights.values()):
            rep = reports.get(f.vehicle)
            if rep is None or f.state not in OPEN:
                continue
            what = decide(f.state, f.mission_id, rep)
            if what is Reconcile.UPLOAD_AGAIN:
                if f.state is not S.UPLOADING:
                    f.move(T.REUPLOAD)
                f.attempts = 1
                self.out.emit(self.upload_action(f))  # replaces what it holds: nothing ran
                continue
            # the new shell's collector must know the mission to attribute its readings
            self.out.emit(Watch(f.vehicle, f.id, f.mission_id, tuple(sorted(f.seq_of.items()))))
            if what is Reconcile.RUN_ON:
                self._run_on(f, rep, now)
            elif what is Reconcile.GIVE_UP_START:  # it may fly something else: never start
                self.counters.start_failures += 1
                f.move(T.START_FAILED)
                self._close(f, now)
            elif what in (Reconcile.STARTED, Reconcile.RAN):
                f.ran = f.ran or what is Reconcile.RAN
                self._running(f, now)
                self._run_on(f, rep, now)
            elif what is Reconcile.REARM:
                f.move(T.REARM)
                f.attempts = 1
                self.out.emit(Arm(f.vehicle, f.id))
            elif what is Reconcile.ARM_AGAIN:
                self.out.emit(Arm(f.vehicle, f.id))

    def _run_on(self, f: Flight, rep: VehicleReport, now: float) -> None:
        """A running flight: what the vehicle passed while the planner was down is lost."""
        if f.state is not S.RUNNING:
            return
        ours = rep.mission_id == f.mission_id
        f.resumed = True
        if ours and rep.current_seq is not None:
            f.max_reached_seq = max(f.max_reached_seq, rep.current_seq - 1)
        if ours and rep.finished:
            f.max_reached_seq = max(f.max_reached_seq, max(f.seq_of.values(), default=0))
            f.saw_finish = True
            f.ran = True
            self._check_finished(f, now)
        elif not rep.armed:  # it stopped before the end (a failsafe, or another mission)
            f.move(T.DISARMED)
            self._close(f, now)

    # ================================================================ closing

    def _close(self, f: Flight, now: float) -> None:
        """The flight has ended: its timers stop, its status is said, its outcome kept."""
        self._cancel_timers(f)
        f.ended_at = now
        status = FlightStatus(f.state.value)
        v = self.vehicles[f.vehicle]
        if status in (FlightStatus.UPLOAD_FAILED, FlightStatus.START_FAILED) and not v.alive:
            status = FlightStatus.LOST
        self.counters.retries += f.retries
        what = "reading" if f.phase is Phase.SENSING else "cleaning report"
        if f.retries:
            self.out.event(f.round, E.RETRY, f"{f.phase}: {f.retries} resend(s) or "
                           "re-attempt(s)", level="debug", vehicle=f.vehicle)
        if status is FlightStatus.TIMEOUT:
            self.counters.vehicles_timed_out += 1
            v.rest_until_round = f.round + 1 + self.config.timed_out_rest_rounds
            self.out.event(f.round, E.VEHICLE_TIMEOUT, f"{f.phase} mission not finished "
                           f"within {f.deadline_s:.1f} s; dropped from the round",
                           level="warning", vehicle=f.vehicle)
            self._status(f, "returning", "timed out: sent home")
            self.send_home(f.vehicle, HomeReason.TIMEOUT)
        elif status is FlightStatus.ABORTED and f.failsafe:
            self.counters.battery_failsafes += 1
            self.out.event(f.round, E.BATTERY, f"{f.phase} mission ended by the battery "
                           f"failsafe after {len(f.values)}/{len(f.sites)} {what}s; it returns "
                           "on its own", level="warning", vehicle=f.vehicle)
            self._status(f, "returning", f"{f.phase} round {f.round}: battery failsafe")
        elif status is FlightStatus.ABORTED:
            self.counters.vehicles_aborted += 1
            if not v.recalled:
                self.out.event(f.round, E.VEHICLE_ABORTED, f"{f.phase} mission abandoned: "
                               f"the vehicle disarmed after {len(f.values)}/{len(f.sites)} "
                               f"{what}s", level="warning", vehicle=f.vehicle)
                self._status(f, "idle", f"{f.phase} round {f.round}: aborted by the vehicle")
        elif status is FlightStatus.BREACHED:
            self.counters.fence_breaches += 1
            self.out.event(f.round, E.FENCE_BREACH, f"{f.phase} mission ended by a geofence "
                           f"breach ({f.breach_text or 'breach'}) after {len(f.values)}/"
                           f"{len(f.sites)} {what}s; its fence action takes it back",
                           level="warning", vehicle=f.vehicle)
            self._status(f, "returning", f"{f.phase} round {f.round}: breached the geofence")
        elif status is FlightStatus.FINISHED:
            self._status(f, "done", f"{f.phase} round {f.round}: finished, "
                         f"{len(f.values)}/{len(f.sites)} {what}s", reached=f.items)
        elif status in (FlightStatus.UPLOAD_FAILED, FlightStatus.START_FAILED):
            self._status(f, "idle", f"{f.phase} round {f.round}: {status}")
        elapsed = now - f.started_at if f.started_at is not None else 0.0
        self._outcomes[f.vehicle] = FlightOutcome(
            f.vehicle, status, f.sites, (), {}, {}, f.retries, f.deadline_s, elapsed)

    def _final_outcome(self, f: Flight) -> FlightOutcome:
        """The outcome with every reading that arrived while the phase was open."""
        base = self._outcomes[f.vehicle]
        lost, unobserved = f.missing(base.status)
        if f.phase is Phase.SENSING:
            self.counters.readings_received += len(f.values)
            self.counters.readings_lost += len(lost)
            self.counters.readings_unobserved += len(unobserved)
        else:
            self.counters.reports_received += len(f.values)
            self.counters.reports_lost += len(lost)
        if lost:
            what = "reading" if f.phase is Phase.SENSING else "cleaning report"
            where = "while the planner was down or on the link" if f.resumed else "on the link"
            self.out.event(f.round, E.READING_DROPPED, f"{len(lost)} {what}(s) lost {where} "
                           f"(sites {', '.join(map(str, lost))})", level="warning",
                           vehicle=f.vehicle)
        return FlightOutcome(f.vehicle, base.status, f.sites, tuple(f.order), dict(f.values),
                             dict(f.arrivals), f.retries, f.deadline_s, base.elapsed_s)

    def outcomes(self, plan: Plan) -> tuple[FlightOutcome, ...]:
        """Every route's outcome, in plan order (the lost readings counted and said)."""
        return tuple(self._final_outcome(self._flights[r.vehicle])
                     if r.vehicle in self._flights else self._outcomes[r.vehicle]
                     for r in plan.routes)
