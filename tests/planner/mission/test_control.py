"""The operator-and-resume component (planner/mission/control.py) alone: it keeps the
operator's pause, decides each command and each open flight after a restart, and acts on
nothing (the machine carries its decisions out: tests/planner/mission/test_machine.py)."""

from __future__ import annotations

import pytest

from planner.mission.control import Control, Effect, Reconcile
from planner.mission.events import NeedTruth, NeedVerdict, Operator, SignalRound, VehicleReport
from planner.mission.flights import FlightState
from planner.mission.publish import EventKind
from planner.mission.stages import Stage

FLEET = ("uav1", "ugv1")
S = FlightState


def _order(control: Control, ev: Operator, ended: bool = False):
    return control.command(ev, round_index=3, ended=ended, vehicles=FLEET)


def test_the_pause_is_the_components_own_state():
    c = Control()
    assert not c.paused
    order = _order(c, Operator("pause", None, "ops"))
    assert (order.effect, order.kind, order.message) == (
        Effect.PAUSE, EventKind.OPERATOR, "pause (ops): the mission holds after round 3")
    assert c.paused
    assert _order(c, Operator("resume", "uav1")).effect is Effect.REPLAN and c.paused
    assert _order(c, Operator("resume")).effect is Effect.RESUME and not c.paused


@pytest.mark.parametrize(("ev", "ended", "effect", "message", "vehicle"), [
    (Operator("recall", "uav1", "al"), False, Effect.RECALL,
     "recall (al): not planned until resumed", "uav1"),
    (Operator("abort"), False, Effect.ABORT, "abort: every vehicle recalled", None),
    (Operator("abort"), True, Effect.REFUSED, "refused 'abort': the mission has ended", None),
    (Operator("recall", "uav9"), False, Effect.REFUSED,
     "refused 'recall uav9': no such vehicle in this mission", None),
    (Operator("pause", "uav1", refused="pause takes no vehicle"), False, Effect.REFUSED,
     "refused 'pause uav1': pause takes no vehicle", "uav1"),
    (Operator("recall"), False, Effect.REFUSED,
     "refused 'recall': not a command (pause, resume, abort, recall VEHICLE)", None),
    (Operator("dance"), False, Effect.REFUSED,
     "refused 'dance': not a command (pause, resume, abort, recall VEHICLE)", None),
])
def test_each_command_comes_to_one_order(ev, ended, effect, message, vehicle):
    """A command is carried out (an ``operator`` line) or refused (an ``operator_refused``
    warning naming the vehicle if the mission has it); a refusal changes nothing."""
    c = Control()
    order = _order(c, ev, ended)
    assert (order.effect, order.message, order.vehicle) == (effect, message, vehicle)
    refused = effect is Effect.REFUSED
    assert order.kind is (EventKind.OPERATOR_REFUSED if refused else EventKind.OPERATOR)
    assert order.level == ("warning" if refused or effect in (Effect.RECALL, Effect.ABORT)
                           else "info")
    assert not c.paused


def test_a_restart_asks_again_for_what_the_mission_waited_on():
    assert Control.ask_again(Stage.TRUTH, 4, "cleaning") == NeedTruth(4, "cleaning")
    assert Control.ask_again(Stage.VERDICT, 4, "cleaning") == NeedVerdict(4)
    assert Control.ask_again(Stage.WORLD, 4, "cleaning") == SignalRound(5)
    for stage in (Stage.DISCOVERING, Stage.FLYING, Stage.PAUSED, Stage.ENDED):
        assert Control.ask_again(stage, 4, "sensing") is None


OURS = 77


@pytest.mark.parametrize(("state", "report", "decision"), [
    (S.UPLOADING, VehicleReport("v", True, False, OURS), Reconcile.UPLOAD_AGAIN),
    (S.UPLOADED, VehicleReport("v", True, False, None), Reconcile.UPLOAD_AGAIN),
    (S.ARMED, VehicleReport("v", True, True, 12), Reconcile.UPLOAD_AGAIN),
    (S.UPLOADED, VehicleReport("v", True, False, OURS), Reconcile.WATCH),
    (S.ARMED, VehicleReport("v", True, True, OURS), Reconcile.WATCH),
    (S.ARMED, VehicleReport("v", True, False, OURS), Reconcile.REARM),
    (S.ARMING, VehicleReport("v", True, False, OURS), Reconcile.ARM_AGAIN),
    (S.STARTING, VehicleReport("v", True, True, 12), Reconcile.GIVE_UP_START),
    (S.STARTING, VehicleReport("v", True, True, OURS, 1), Reconcile.STARTED),
    (S.STARTING, VehicleReport("v", True, False, OURS, 3), Reconcile.RAN),
    (S.STARTING, VehicleReport("v", True, False, OURS, 1, True), Reconcile.RAN),
    (S.STARTING, VehicleReport("v", True, False, OURS, 1), Reconcile.REARM),
    (S.RUNNING, VehicleReport("v", True, False, 12), Reconcile.RUN_ON),
])
def test_each_open_flight_gets_one_decision_after_a_restart(state, report, decision):
    """Nothing that may have run is run again: see Control.reconcile."""
    assert Control.reconcile(state, OURS, report) is decision
