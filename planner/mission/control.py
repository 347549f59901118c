"""What reaches the mission from outside its round loop: the operator's commands and a
restart of the planner (:class:`~planner.mission.events.Resumed`).

A part of :class:`planner.mission.machine.MissionRun` (a mixin: the same machine, the same
state), in a file of its own so that each reads in one sitting.
"""

from __future__ import annotations

from planner.mission.data import Stage
from planner.mission.events import (
    Arm,
    NeedTruth,
    NeedVerdict,
    Operator,
    Resumed,
    SendHome,
    SignalRound,
    VehicleBack,
    VehicleReport,
    Watch,
)
from planner.mission.flights import OPEN, Flight, FlightState

__all__ = ["OperatorAndResume"]

S = FlightState


class OperatorAndResume:
    """Operator commands and the reconciliation after a restart (see docs/service.md and
    docs/journal.md); mixed into :class:`planner.mission.machine.MissionRun`, whose state and
    helpers (``_flights``, ``vehicles``, ``_emit``, ``_event``, ``_close_flight``,
    ``_advance``...) these methods use."""


    def _on_operator(self, ev: Operator) -> None:
        """Every command, carried out or refused, leaves an event on the events topic:
        ``operator`` for one carried out, ``operator_refused`` (a warning) for one refused
        by the service (``ev.refused``), naming a vehicle the mission does not have, or
        arriving after the mission's end. Either way the command is journaled (an event)."""
        who = f" ({ev.who})" if ev.who else ""
        known = ev.vehicle if ev.vehicle in self.vehicles else None
        what = ev.action + (f" {ev.vehicle}" if ev.vehicle else "")
        if self.stage is Stage.ENDED:
            self._refused(f"refused {what!r}{who}: the mission has ended", known)
        elif ev.refused:
            self._refused(f"refused {what!r}{who}: {ev.refused}", known)
        elif ev.vehicle is not None and known is None:
            self._refused(f"refused {what!r}{who}: no such vehicle in this mission", None)
        elif ev.action == "pause":
            self.paused = True
            self._event("operator", f"pause{who}: the mission holds after round {self.round}")
        elif ev.action == "resume":
            if known is not None:
                v = self.vehicles[known]
                v.recalled = False
                self._event("operator", f"resume{who}: planned again", vehicle=v.name)
                return
            self.paused = False
            self._event("operator", f"resume{who}")
            if self.stage is Stage.PAUSED:
                self._next_round()
        elif ev.action == "recall" and known is not None:
            v = self.vehicles[known]
            v.recalled = True
            self._event("operator", f"recall{who}: not planned until resumed",
                        level="warning", vehicle=v.name)
            self._recall(v.name)
            self._advance()
        elif ev.action == "abort":
            self._event("operator", f"abort{who}: every vehicle recalled", level="warning")
            for v in self.vehicles.values():
                v.recalled = True
                self._recall(v.name, "abort")
            self._end(False, "aborted by the operator")
        else:
            self._refused(f"refused {what!r}{who}: not a command (pause, resume, abort, "
                          "recall VEHICLE)", known)

    def _refused(self, message: str, vehicle: str | None) -> None:
        self._event("operator_refused", message, level="warning", vehicle=vehicle)

    def _recall(self, vehicle: str, reason: str = "recall") -> None:
        """End the vehicle's flight; one that may be under way (starting, running) goes home."""
        f = self._flights.get(vehicle)
        if f is None or f.state not in OPEN:
            return
        if f.state in (S.STARTING, S.RUNNING) and self.vehicles[vehicle].alive:
            self._send_home(vehicle, reason)
        f.move("recalled")
        self._close_flight(f)

    # ---------------------------------------------------------------- resume

    def _on_resumed(self, ev: Resumed) -> None:
        """Reconcile the recorded state with what the vehicles say now (docs/journal.md):
        requests that may not have been carried out are made again, each open flight is
        matched against its vehicle, and vehicles that do not answer are lost."""
        self.counters.resumes += 1
        reports = {r.vehicle: r for r in ev.reports}
        self._event("resumed", f"planner restarted in round {self.round} ({self.stage.value}, "
                    f"{self.phase})", level="warning")
        absent = []
        for v in self.vehicles.values():
            rep = reports.get(v.name)
            if rep is None or not rep.present:
                absent.append(v.name)
                continue
            if not v.alive:
                self._on_back(VehicleBack(v.name))
            v.armed = rep.armed
            if v.homing:
                self._emit(SendHome(v.name, v.homing))
        if self.stage is Stage.TRUTH:
            self._emit(NeedTruth(self.round, self.phase))
        elif self.stage is Stage.VERDICT:
            self._emit(NeedVerdict(self.round))
        elif self.stage is Stage.WORLD:
            self._emit(SignalRound(self.round + 1))
        elif self.stage is Stage.FLYING:
            for f in list(self._flights.values()):
                if f.vehicle not in absent:
                    self._reconcile(f, reports[f.vehicle])
        for name in absent:  # last: losing one may close the phase and plan the next
            self._lost(name, "does not answer after the planner's restart")
        self._advance()

    def _reconcile(self, f: Flight, rep: VehicleReport) -> None:
        """One open flight against what its vehicle says now. Nothing that may have run is
        run again: a flight that has not started and whose mission is gone is uploaded
        again; one caught starting on a vehicle that is armed or has moved on runs on (a
        start is never repeated on a vehicle that may be flying); one whose vehicle
        disarmed unflown is armed again and started with the phase."""
        if f.state not in OPEN:
            return
        ours = bool(f.mission_id) and rep.mission_id == f.mission_id
        progressed = ours and (rep.finished or (rep.current_seq or 0) > 1)
        if f.state is S.UPLOADING or (not ours and f.state in (S.UPLOADED, S.ARMING,
                                                               S.ARMED)):
            if f.state is not S.UPLOADING:
                f.move("reupload")
            f.attempts = 1
            self._emit(self._upload_action(f))  # replaces whatever it holds: nothing started
            return
        # the new shell's collector must know the mission to attribute its readings
        self._emit(Watch(f.vehicle, f.id, f.mission_id, tuple(sorted(f.seq_of.items()))))
        if f.state is S.RUNNING:
            self._reconcile_running(f, rep)
        elif f.state is S.STARTING and not ours:  # it may fly something else: never start
            self.counters.start_failures += 1
            f.move("start_failed")
            self._close_flight(f)
        elif f.state is S.STARTING and (rep.armed or progressed):
            f.ran = f.ran or progressed
            self._running(f)
            self._reconcile_running(f, rep)
        elif f.state in (S.ARMED, S.STARTING) and not rep.armed:
            f.move("rearm")  # it disarmed (autopilots do, unflown) while we were down
            f.attempts = 1
            self._emit(Arm(f.vehicle, f.id))
        elif f.state is S.ARMING:
            self._emit(Arm(f.vehicle, f.id))

    def _reconcile_running(self, f: Flight, rep: VehicleReport) -> None:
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
            self._check_finished(f)
        elif not rep.armed:  # it stopped before the end (a failsafe, or another mission)
            f.move("disarmed")
            self._close_flight(f)
