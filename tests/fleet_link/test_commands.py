"""fleet_link.commands: COMMAND_LONG/COMMAND_ACK transactions, builders, and mission progress."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.commands import (
    CommandTransaction,
    MissionProgress,
    arm,
    disarm,
    mission_start,
    return_to_launch,
    set_auto_mode,
    start_mission_commands,
    takeoff,
)
from fleet_link.errors import ProtocolStateError
from fleet_link.firmware import ArduPilotFlavor, PX4Flavor, VehicleKind
from tests.fleet_link.lossy import roundtrip

M = mavlink2


def cack(command, result, src=(7, 1), progress=0, target=(255, 190)):
    """A COMMAND_ACK from the vehicle."""
    return roundtrip(M.MAVLink_command_ack_message(command, result, progress, 0, *target), *src)


def test_ack_ends_transaction():
    """The first COMMAND_LONG has confirmation 0; the matching ACCEPTED ends it ok."""
    tx = arm(7, 1)
    tx.start(0.0)
    (msg,) = tx.drain()
    assert msg.get_type() == "COMMAND_LONG" and msg.command == M.MAV_CMD_COMPONENT_ARM_DISARM
    assert (msg.confirmation, msg.param1, msg.target_system, msg.target_component) == (0, 1.0, 7, 1)
    tx.receive(cack(M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_ACCEPTED), 0.1)
    assert tx.done and tx.result.ok and tx.result.result == M.MAV_RESULT_ACCEPTED
    assert tx.next_timer() is None


def test_retries_bump_confirmation_then_fail_cleanly():
    """Each timeout resends with confirmation+1; after the budget the result is a clean timeout."""
    tx = return_to_launch(7, 1, timeout=1.0, retries=3)
    tx.start(0.0)
    sent = tx.drain()
    while not tx.done:
        tx.handle_timer(tx.next_timer())
        sent += tx.drain()
    assert [m.confirmation for m in sent] == [0, 1, 2, 3]
    assert not tx.result.ok and tx.result.result is None and "no COMMAND_ACK" in tx.result.error
    assert tx.result.retries == 3


def test_retry_then_ack():
    """An ACK after a resend still ends it, and reports the retry count."""
    tx = mission_start(7, 1)
    tx.start(0.0)
    tx.handle_timer(1.0)
    tx.receive(cack(M.MAV_CMD_MISSION_START, M.MAV_RESULT_ACCEPTED), 1.2)
    assert tx.result.ok and tx.result.retries == 1


def test_in_progress_waits_without_resending():
    """IN_PROGRESS stops resending and waits for the final ACK; progress is kept."""
    tx = takeoff(7, 1, 10.0)
    tx.start(0.0)
    tx.drain()
    tx.receive(cack(M.MAV_CMD_NAV_TAKEOFF, M.MAV_RESULT_IN_PROGRESS, progress=40), 0.5)
    assert not tx.done and tx.next_timer() == pytest.approx(5.5)
    tx.handle_timer(1.0)  # the old resend time: nothing happens
    assert tx.drain() == []
    tx.receive(cack(M.MAV_CMD_NAV_TAKEOFF, M.MAV_RESULT_ACCEPTED), 3.0)
    assert tx.result.ok and tx.result.progress == 40


def test_in_progress_then_silence_times_out():
    """IN_PROGRESS followed by silence fails after in_progress_timeout, without resends."""
    tx = CommandTransaction(7, 1, M.MAV_CMD_NAV_TAKEOFF, in_progress_timeout=2.0)
    tx.start(0.0)
    tx.drain()
    tx.receive(cack(M.MAV_CMD_NAV_TAKEOFF, M.MAV_RESULT_IN_PROGRESS), 0.5)
    tx.handle_timer(tx.next_timer())
    assert tx.done and not tx.result.ok and "IN_PROGRESS" in tx.result.error
    assert tx.drain() == []


@pytest.mark.parametrize(
    "result", [M.MAV_RESULT_DENIED, M.MAV_RESULT_FAILED, M.MAV_RESULT_UNSUPPORTED]
)
def test_refusal_is_a_result(result):
    """A refusal ends the transaction with ok False and the MAV_RESULT."""
    tx = disarm(7, 1)
    tx.start(0.0)
    tx.receive(cack(M.MAV_CMD_COMPONENT_ARM_DISARM, result), 0.1)
    assert tx.done and not tx.result.ok and tx.result.result == result
    assert tx.result.result_name in tx.result.error


def test_acks_for_other_commands_or_sources_are_ignored():
    """ACKs of another command, from another sysid/compid, or for another GCS are ignored."""
    tx = CommandTransaction(7, 1, M.MAV_CMD_MISSION_START, gcs_system=255)
    tx.start(0.0)
    tx.receive(cack(M.MAV_CMD_COMPONENT_ARM_DISARM, 0), 0.1)
    tx.receive(cack(M.MAV_CMD_MISSION_START, 0, src=(8, 1)), 0.1)
    tx.receive(cack(M.MAV_CMD_MISSION_START, 0, src=(7, 2)), 0.1)
    tx.receive(cack(M.MAV_CMD_MISSION_START, 0, target=(254, 190)), 0.1)
    assert not tx.done
    tx.receive(cack(M.MAV_CMD_MISSION_START, 0, target=(0, 0)), 0.1)  # untargeted ACK is ours
    assert tx.result.ok
    tx.receive(cack(M.MAV_CMD_MISSION_START, M.MAV_RESULT_FAILED), 0.2)  # duplicate after done
    assert tx.result.ok


def test_start_twice_and_bad_params():
    """start() twice raises ProtocolStateError; more than 7 params is a ValueError."""
    tx = arm(7)
    tx.start(0.0)
    with pytest.raises(ProtocolStateError):
        tx.start(0.0)
    with pytest.raises(ValueError):
        CommandTransaction(7, 1, 400, (0,) * 8)


def test_builders_params():
    """Builders fill the documented params: force-arm magic, takeoff altitude in param7."""
    tx = arm(7, 1, force=True)
    tx.start(0)
    (m,) = tx.drain()
    assert m.param2 == 21196.0
    tx = takeoff(7, 1, 25.0)
    tx.start(0)
    (m,) = tx.drain()
    assert m.param7 == 25.0 and math.isnan(m.param5)


@pytest.mark.parametrize(
    ("flavor", "kind", "params"),
    [
        (PX4Flavor(), VehicleKind.COPTER, (1.0, 4.0, 4.0)),
        (PX4Flavor(), VehicleKind.ROVER, (1.0, 4.0, 4.0)),
        (ArduPilotFlavor(), VehicleKind.COPTER, (1.0, 3.0, 0.0)),
        (ArduPilotFlavor(), VehicleKind.ROVER, (1.0, 10.0, 0.0)),
    ],
)
def test_set_auto_mode_per_firmware(flavor, kind, params):
    """DO_SET_MODE carries the flavour's AUTO/Mission mode for the vehicle kind."""
    tx = set_auto_mode(7, 1, flavor, kind)
    tx.start(0)
    (m,) = tx.drain()
    assert m.command == M.MAV_CMD_DO_SET_MODE and (m.param1, m.param2, m.param3) == params


def test_start_mission_sequences():
    """PX4: mode switch; ArduPilot Copter: AUTO then MISSION_START; Rover: AUTO."""

    def cmds(flavor, kind):
        return [t.command for t in start_mission_commands(7, 1, flavor, kind)]

    assert cmds(PX4Flavor(), VehicleKind.COPTER) == [M.MAV_CMD_DO_SET_MODE]
    assert cmds(ArduPilotFlavor(), VehicleKind.COPTER) == [
        M.MAV_CMD_DO_SET_MODE,
        M.MAV_CMD_MISSION_START,
    ]
    assert cmds(ArduPilotFlavor(), VehicleKind.ROVER) == [M.MAV_CMD_DO_SET_MODE]


# ---------------------------------------------------------------- progress
def cur(seq, total=0, state=0, src=(7, 1)):
    """A MISSION_CURRENT from the vehicle."""
    return roundtrip(M.MAVLink_mission_current_message(seq, total, state), *src)


def reached(seq, src=(7, 1)):
    """A MISSION_ITEM_REACHED from the vehicle."""
    return roundtrip(M.MAVLink_mission_item_reached_message(seq), *src)


def test_progress_deduplicates_reached_and_current():
    """Repeated ITEM_REACHED (PX4) and 1 Hz MISSION_CURRENT produce one event each."""
    p = MissionProgress(7, 1, count=3)
    evs = []
    for t, msg in enumerate(
        [cur(0), cur(0), reached(0), reached(0), reached(0), cur(1), cur(1), reached(1)]
    ):
        evs += p.receive(msg, float(t))
    assert [(e.kind, e.seq) for e in evs] == [
        ("current", 0),
        ("reached", 0),
        ("current", 1),
        ("reached", 1),
    ]


def test_progress_finished_when_current_equals_count():
    """MISSION_CURRENT seq == count means finished, reported once."""
    p = MissionProgress(7, 1, count=2)
    p.receive(cur(1), 0.0)
    evs = p.receive(cur(2), 1.0) + p.receive(cur(2), 2.0)
    assert [(e.kind, e.seq) for e in evs] == [("finished", 2)]
    assert p.finished


def test_progress_finished_from_total_or_state_or_last_reached():
    """Without a count, MISSION_CURRENT.total, mission_state COMPLETE or reaching the last item finish it."""
    p = MissionProgress(7)
    assert ("finished", 3) in [(e.kind, e.seq) for e in p.receive(cur(3, total=3), 0.0)]
    p = MissionProgress(7)
    assert [e.kind for e in p.receive(cur(1, state=M.MISSION_STATE_COMPLETE), 0.0)] == [
        "current",
        "finished",
    ]
    p = MissionProgress(7, count=2)
    assert [e.kind for e in p.receive(reached(1), 0.0)] == ["reached", "finished"]


def test_progress_jump_back_allows_reaching_again_and_ignores_others():
    """After the current item moves back (DO_JUMP/restart) items can be reached again;
    other vehicles' messages are ignored."""
    p = MissionProgress(7, count=5)
    p.receive(cur(2), 0.0)
    p.receive(reached(2), 0.1)
    p.receive(cur(1), 0.2)
    assert [e.kind for e in p.receive(reached(2), 0.3)] == ["reached"]
    assert p.receive(reached(4, src=(9, 1)), 0.4) == []
    p.set_count(2)
    assert p.current is None and not p.reached


def test_command_state_table_and_named_timers():
    """IDLE -> SENDING -> IN_PROGRESS -> DONE through the table; ``resend_at`` while sending,
    ``progress_deadline`` after IN_PROGRESS; an illegal move raises ProtocolStateError."""
    from fleet_link.commands import COMMAND_TRANSITIONS, CommandStage

    assert set(COMMAND_TRANSITIONS) == set(CommandStage)
    tx = takeoff(7, 1, 10.0)
    assert tx.stage is CommandStage.IDLE
    tx.start(0.0)
    assert tx.stage == "sending"
    assert tx.timers() == {"resend_at": 1.0, "progress_deadline": None}
    tx.receive(cack(M.MAV_CMD_NAV_TAKEOFF, M.MAV_RESULT_IN_PROGRESS, progress=10), 0.5)
    assert tx.stage is CommandStage.IN_PROGRESS
    assert tx.timers() == {"resend_at": None, "progress_deadline": 5.5}
    with pytest.raises(ProtocolStateError):
        tx._move(CommandStage.SENDING)
    tx.receive(cack(M.MAV_CMD_NAV_TAKEOFF, M.MAV_RESULT_ACCEPTED), 1.0)
    assert tx.stage is CommandStage.DONE and tx.result.ok and tx.next_timer() is None


def test_command_cancel_and_counted_ignores():
    """cancel() ends the command failed (nothing sent); foreign ACKs are counted by reason."""
    tx = CommandTransaction(7, 1, M.MAV_CMD_MISSION_START, gcs_system=255)
    tx.start(0.0)
    tx.drain()
    tx.receive(cack(M.MAV_CMD_COMPONENT_ARM_DISARM, 0), 0.1)
    tx.receive(cack(M.MAV_CMD_MISSION_START, 0, src=(8, 1)), 0.1)
    assert dict(tx.ignored) == {"other_command": 1, "other_system": 1}
    tx.cancel(0.2)
    assert tx.done and tx.stage == "cancelled" and not tx.result.ok and tx.drain() == []
    assert "cancelled" in tx.result.error


def test_command_illegal_move_in_a_handler_is_a_failed_result(monkeypatch):
    """An exception (here an illegal move) inside receive never escapes."""
    from fleet_link.commands import CommandStage

    tx = arm(7, 1)
    tx.start(0.0)
    monkeypatch.setattr(tx, "_receive", lambda msg, now: tx._move(CommandStage.IDLE))
    tx.receive(cack(M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_ACCEPTED), 0.1)
    assert tx.done and not tx.result.ok and "illegal move" in tx.result.error
