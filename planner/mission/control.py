"""What reaches the mission from outside its round loop: the operator's commands, a
restart of the planner (:class:`~planner.mission.events.Resumed`) and which of the
vehicles' texts are new, as :class:`Control`.

A part of :class:`planner.mission.machine.MissionRun` with its own state (the operator's
pause) that decides and does not act: the machine hands it what it needs (the command,
whether the mission has ended, the fleet's names; a flight's state and its vehicle's
report) and carries out the :class:`Order` or :class:`Reconcile` it returns.
"""

from __future__ import annotations

import enum
from collections.abc import Collection, Iterable
from dataclasses import dataclass

from planner.bus.messages import EventLevel
from planner.mission.events import (
    NeedTruth,
    NeedVerdict,
    Operator,
    Phase,
    SignalRound,
    VehicleReport,
    VehicleSays,
)
from planner.mission.flights import FlightState
from planner.mission.publish import EventKind
from planner.mission.stages import Stage

__all__ = ["OperatorAction", "Effect", "Order", "Reconcile", "Control"]

S = FlightState


class OperatorAction(enum.StrEnum):
    """The operator's commands (:class:`~planner.mission.events.Operator` ``action``)."""

    PAUSE = "pause"
    RESUME = "resume"
    ABORT = "abort"
    RECALL = "recall"


class Effect(enum.StrEnum):
    """What an operator's command comes to."""

    REFUSED = "refused"  # nothing: it is only said
    PAUSE = "pause"  # hold after this round (the pause is this component's)
    RESUME = "resume"  # go on: the next round, if the mission holds
    REPLAN = "replan"  # a recalled vehicle is planned again
    RECALL = "recall"  # the vehicle's flight ends; it is not planned until resumed
    ABORT = "abort"  # every vehicle recalled, the mission ends


@dataclass(frozen=True)
class Order:
    """An operator command decided: its effect, and the line it leaves on the events topic."""

    effect: Effect
    kind: EventKind  # operator, or operator_refused
    message: str
    level: EventLevel = "info"
    vehicle: str | None = None


class Reconcile(enum.StrEnum):
    """What a restarted planner does with an open flight (:meth:`Control.reconcile`)."""

    UPLOAD_AGAIN = "upload_again"  # not started, and the vehicle no longer holds it
    RUN_ON = "run_on"  # running: what it passed while the planner was down is lost
    GIVE_UP_START = "give_up_start"  # caught starting on a vehicle holding another mission
    STARTED = "started"  # caught starting on a vehicle now armed: it runs
    RAN = "ran"  # caught starting on a vehicle that has moved on: it runs, it has flown
    REARM = "rearm"  # its vehicle disarmed unflown: armed again, started with the phase
    ARM_AGAIN = "arm_again"  # caught arming: asked again
    WATCH = "watch"  # as it was: only its readings are attributed again


class Control:
    """The operator's commands and the reconciliation after a restart (see docs/service.md
    and docs/journal.md)."""

    def __init__(self) -> None:
        self.paused = False  # the operator's pause: the mission holds after its round
        self._said: set[tuple[int, str, str]] = set()  # (round, vehicle, text) said

    def first_said(self, round_index: int, ev: VehicleSays) -> bool:
        """Whether a vehicle's text is new this round (each is said once a round)."""
        key = (round_index, ev.vehicle, ev.text)
        if key in self._said:
            return False
        self._said = {k for k in self._said if k[0] == round_index} | {key}
        return True

    def command(self, ev: Operator, *, round_index: int, ended: bool,
                vehicles: Collection[str]) -> Order:
        """Every command, carried out or refused, leaves an event on the events topic:
        ``operator`` for one carried out, ``operator_refused`` (a warning) for one refused
        by the service (``ev.refused``), naming a vehicle the mission does not have, or
        arriving after the mission's end. Either way the command is journaled (an event)."""
        who = f" ({ev.who})" if ev.who else ""
        known = ev.vehicle if ev.vehicle in vehicles else None
        what = ev.action + (f" {ev.vehicle}" if ev.vehicle else "")

        def refused(why: str, vehicle: str | None = known) -> Order:
            return Order(Effect.REFUSED, EventKind.OPERATOR_REFUSED,
                         f"refused {what!r}{who}: {why}", "warning", vehicle)

        if ended:
            return refused("the mission has ended")
        if ev.refused:
            return refused(ev.refused)
        if ev.vehicle is not None and known is None:
            return refused("no such vehicle in this mission", None)
        if ev.action == OperatorAction.PAUSE:
            self.paused = True
            return Order(Effect.PAUSE, EventKind.OPERATOR, f"pause{who}: the mission holds "
                         f"after round {round_index}")
        if ev.action == OperatorAction.RESUME:
            if known is not None:
                return Order(Effect.REPLAN, EventKind.OPERATOR, f"resume{who}: planned again",
                             vehicle=known)
            self.paused = False
            return Order(Effect.RESUME, EventKind.OPERATOR, f"resume{who}")
        if ev.action == OperatorAction.RECALL and known is not None:
            return Order(Effect.RECALL, EventKind.OPERATOR, f"recall{who}: not planned until "
                         "resumed", "warning", known)
        if ev.action == OperatorAction.ABORT:
            return Order(Effect.ABORT, EventKind.OPERATOR, f"abort{who}: every vehicle "
                         "recalled", "warning")
        return refused("not a command (pause, resume, abort, recall VEHICLE)")

    @staticmethod
    def answering(reports: Iterable[VehicleReport], fleet: Iterable[str]
                  ) -> tuple[dict[str, VehicleReport], list[str]]:
        """After a restart: the fleet's vehicles that answer (with their reports) and those
        that do not (they are lost), each in the fleet's order."""
        said = {r.vehicle: r for r in reports}
        present = {v: said[v] for v in fleet if v in said and said[v].present}
        return present, [v for v in fleet if v not in present]

    @staticmethod
    def ask_again(stage: Stage, round_index: int,
                  phase: Phase) -> NeedTruth | NeedVerdict | SignalRound | None:
        """After a restart: the request the mission was waiting on, which may not have been
        carried out (None: it waits on none)."""
        if stage is Stage.TRUTH:
            return NeedTruth(round_index, phase)
        if stage is Stage.VERDICT:
            return NeedVerdict(round_index)
        if stage is Stage.WORLD:
            return SignalRound(round_index + 1)
        return None

    @staticmethod
    def reconcile(state: FlightState, mission_id: int, rep: VehicleReport) -> Reconcile:
        """One open flight against what its vehicle says now. Nothing that may have run is
        run again: a flight that has not started and whose mission is gone is uploaded
        again; one caught starting on a vehicle that is armed or has moved on runs on (a
        start is never repeated on a vehicle that may be flying); one whose vehicle
        disarmed unflown is armed again and started with the phase."""
        ours = bool(mission_id) and rep.mission_id == mission_id
        progressed = ours and (rep.finished or (rep.current_seq or 0) > 1)
        if state is S.UPLOADING or (not ours and state in (S.UPLOADED, S.ARMING, S.ARMED)):
            return Reconcile.UPLOAD_AGAIN
        if state is S.RUNNING:
            return Reconcile.RUN_ON
        if state is S.STARTING and not ours:
            return Reconcile.GIVE_UP_START
        if state is S.STARTING and progressed:
            return Reconcile.RAN
        if state is S.STARTING and rep.armed:
            return Reconcile.STARTED
        if state in (S.ARMED, S.STARTING) and not rep.armed:
            return Reconcile.REARM
        if state is S.ARMING:
            return Reconcile.ARM_AGAIN
        return Reconcile.WATCH
