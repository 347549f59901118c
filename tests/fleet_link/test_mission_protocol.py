"""Unit tests of fleet_link.mission_protocol: items, and the ground machines fed by hand."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.errors import FleetLinkError, InvalidMissionError, ProtocolStateError
from fleet_link.mission_protocol import (
    MissionClear,
    MissionDownload,
    MissionItem,
    MissionUpload,
    Timeouts,
    missions_equal,
    normalize_frame,
)
from tests.fleet_link.lossy import roundtrip

M = mavlink2
VEH = (7, 1)


def veh(msg, src=VEH):
    """A message as the vehicle would send it (packed and parsed, real header)."""
    return roundtrip(msg, *src)


def req(seq, legacy=False, mission_type=0, src=VEH):
    """A MISSION_REQUEST_INT (or legacy MISSION_REQUEST) from the vehicle."""
    cls = M.MAVLink_mission_request_message if legacy else M.MAVLink_mission_request_int_message
    return veh(cls(255, 190, seq, mission_type), src)


def ack(result, mission_type=0, src=VEH):
    """A MISSION_ACK from the vehicle."""
    return veh(M.MAVLink_mission_ack_message(255, 190, result, mission_type), src)


def wps(n, lat=47.3977419, lon=8.5455938):
    """``n`` waypoints a few metres apart."""
    return tuple(MissionItem.waypoint(i, lat + i * 1e-4, lon - i * 1e-4, 10 + i) for i in range(n))


def types(msgs):
    """The MAVLink type names of ``msgs``."""
    return [m.get_type() for m in msgs]


# ------------------------------------------------------------------- items
def test_item_int_message_roundtrip_is_exact():
    """A MissionItem survives MISSION_ITEM_INT packing exactly (x/y integers, params float32)."""
    item = MissionItem.waypoint(3, -33.8688197, 151.2092955, 25.5, hold=2.0)
    back = MissionItem.from_message(veh(item.to_int_message(7, 1)))
    assert back.x == item.x and back.y == item.y
    assert back.same_as(item)
    assert back.lat == pytest.approx(-33.8688197, abs=1e-7)


def test_legacy_item_converts_degrees_to_degE7():
    """A float MISSION_ITEM in frame 3 becomes integer degE7, equal within float32 precision."""
    item = MissionItem.waypoint(
        0, 47.3977419, 8.5455938, 30.0, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT
    )
    back = MissionItem.from_message(veh(item.to_float_message(7, 1)))
    assert back.frame == 3
    # float32 keeps ~7 significant digits: a few 1e-7 degrees at most
    assert abs(back.x - item.x) < 50 and abs(back.y - item.y) < 50
    assert back.same_as(item, position_tolerance=50)


def test_legacy_mission_frame_keeps_raw_params():
    """A legacy item in MAV_FRAME_MISSION keeps x/y as raw param5/6 (no degree scaling)."""
    item = MissionItem(
        0, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, param1=1, param2=3.5, x=4, y=0
    )
    back = MissionItem.from_message(veh(item.to_float_message(7, 1)))
    assert (back.x, back.y, back.param2) == (4, 0, 3.5)


def test_same_as_treats_legacy_and_int_frames_as_one():
    """Frames 0/5, 3/6 and 10/11 compare equal; 3 and 5 do not."""
    a = MissionItem.waypoint(0, 1.0, 2.0, 3.0, frame=6)
    assert a.same_as(a.replace(frame=3))
    assert not a.same_as(a.replace(frame=5))
    assert normalize_frame(0) == 5 and normalize_frame(10) == 11 and normalize_frame(2) == 2


def test_same_as_tolerates_float32_and_nan_but_not_moves():
    """Params compare as float32 with NaN == NaN; a 2e-7 degree move is a difference."""
    a = MissionItem.waypoint(0, 1.0, 2.0, 3.1, hold=0.1).replace(param4=math.nan)
    b = MissionItem.from_message(veh(a.to_int_message(1, 1)))
    assert a.same_as(b)
    assert a.same_as(a.replace(x=a.x + 1))
    assert not a.same_as(a.replace(x=a.x + 2))
    assert not a.same_as(a.replace(command=M.MAV_CMD_NAV_LOITER_UNLIM))


def test_missions_equal_checks_length_and_order():
    """missions_equal is false for a different length or swapped items."""
    a = wps(3)
    assert missions_equal(a, a)
    assert not missions_equal(a, a[:2])
    swapped = (a[1].replace(seq=0), a[0].replace(seq=1), a[2])
    assert not missions_equal(a, swapped)


def test_errors_share_one_base():
    """Every package error derives from FleetLinkError."""
    assert issubclass(InvalidMissionError, FleetLinkError)
    assert issubclass(ProtocolStateError, FleetLinkError)


# ------------------------------------------------------------------ upload
def test_upload_happy_path_message_sequence():
    """COUNT, then one item per request, then ACCEPTED ends it with the items as result."""
    items = wps(2)
    up = MissionUpload(7, 1, items)
    up.start(0.0)
    out = up.drain()
    assert types(out) == ["MISSION_COUNT"]
    assert (out[0].target_system, out[0].target_component, out[0].count) == (7, 1, 2)
    assert up.next_timer() == pytest.approx(1.5)
    up.receive(req(0), 0.1)
    (item0,) = up.drain()
    assert item0.get_type() == "MISSION_ITEM_INT" and item0.seq == 0 and item0.x == items[0].x
    up.receive(req(1, legacy=True), 0.2)  # legacy MISSION_REQUEST answered too
    assert types(up.drain()) == ["MISSION_ITEM_INT"]
    up.receive(ack(M.MAV_MISSION_ACCEPTED), 0.3)
    assert up.done and up.result.ok and up.result.ack == 0
    assert up.result.items == items and up.result.retries == 0
    assert up.next_timer() is None


def test_upload_resends_only_count_then_fails_with_stage():
    """On silence MISSION_COUNT alone is resent max_retries times; then a clean failure."""
    up = MissionUpload(7, 1, wps(3), timeouts=Timeouts(max_retries=5))
    up.start(0.0)
    sent = up.drain()
    while not up.done:
        up.handle_timer(up.next_timer())
        sent += up.drain()
    assert types(sent) == ["MISSION_COUNT"] * 6
    assert not up.result.ok and up.result.stage == "count" and "count" in up.result.error
    assert up.result.ack is None and up.result.retries == 6


def test_upload_timer_not_due_is_a_noop():
    """handle_timer before next_timer changes nothing."""
    up = MissionUpload(7, 1, wps(1))
    up.start(0.0)
    up.drain()
    up.handle_timer(1.0)
    assert up.drain() == [] and not up.done


def test_upload_answers_repeated_request_and_never_resends_items_unasked():
    """A repeated request gets the item again; silence after a request sends nothing."""
    up = MissionUpload(7, 1, wps(2))
    up.start(0.0)
    up.drain()
    up.receive(req(0), 0.1)
    up.receive(req(0), 0.2)
    assert [m.seq for m in up.drain()] == [0, 0]
    up.handle_timer(up.next_timer())
    assert up.drain() == []  # waiting silently, no unsolicited item


def test_upload_gives_up_when_vehicle_goes_quiet():
    """After the first request, max_retries+1 silent windows end it at stage items."""
    t = Timeouts()
    up = MissionUpload(7, 1, wps(3), timeouts=t)
    up.start(0.0)
    up.receive(req(0), 0.1)
    up.drain()
    while not up.done:
        up.handle_timer(up.next_timer())
    assert up.result.stage == "items" and not up.result.ok
    assert up.next_timer() is None
    # it tells the vehicle it gave up
    assert types(up.drain()) == ["MISSION_ACK"]


def test_upload_no_ack_after_last_item_is_stage_ack():
    """All items sent but no ACK: failure at stage 'ack' (the vehicle may hold the mission)."""
    up = MissionUpload(7, 1, wps(1))
    up.start(0.0)
    up.receive(req(0), 0.1)
    while not up.done:
        up.handle_timer(up.next_timer())
    assert up.result.stage == "ack" and "verify" in up.result.error


def test_upload_invalid_sequence_is_not_fatal():
    """ArduPilot's INVALID_SEQUENCE ACK does not end the upload."""
    up = MissionUpload(7, 1, wps(2))
    up.start(0.0)
    up.receive(req(0), 0.1)
    up.receive(ack(M.MAV_MISSION_INVALID_SEQUENCE), 0.2)
    assert not up.done
    up.receive(req(1), 0.3)
    up.receive(ack(M.MAV_MISSION_ACCEPTED), 0.4)
    assert up.result.ok


@pytest.mark.parametrize(
    "result",
    [
        M.MAV_MISSION_DENIED,
        M.MAV_MISSION_UNSUPPORTED_FRAME,
        M.MAV_MISSION_ERROR,
        M.MAV_MISSION_NO_SPACE,
    ],
)
def test_upload_error_ack_ends_transfer(result):
    """Any other error ACK ends the upload with that ACK and the stage in the error."""
    up = MissionUpload(7, 1, wps(3))
    up.start(0.0)
    up.receive(req(0), 0.1)
    up.receive(ack(result), 0.2)
    assert up.done and not up.result.ok and up.result.ack == result
    assert up.result.error.startswith("items:") and up.result.items is None


def test_upload_stale_accept_before_last_item_is_ignored():
    """An ACCEPTED before the last item went out is a stale duplicate: ignored."""
    up = MissionUpload(7, 1, wps(2))
    up.start(0.0)
    up.receive(ack(M.MAV_MISSION_ACCEPTED), 0.05)
    up.receive(req(0), 0.1)
    up.receive(ack(M.MAV_MISSION_ACCEPTED), 0.15)
    assert not up.done


def test_upload_ignores_other_vehicles_components_and_mission_types():
    """Requests from another sysid/compid, or of another mission_type, are ignored."""
    up = MissionUpload(7, 1, wps(1))
    up.start(0.0)
    up.drain()
    up.receive(req(0, src=(8, 1)), 0.1)
    up.receive(req(0, src=(7, 2)), 0.1)
    up.receive(req(0, mission_type=1), 0.1)
    up.receive(veh(M.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3)), 0.1)
    assert up.drain() == []


def test_upload_gcs_ids_filter_replies_to_other_ground_stations():
    """With gcs_system set, a request addressed to another GCS is ignored."""
    up = MissionUpload(7, 1, wps(1), gcs_system=255, gcs_component=190)
    up.start(0.0)
    up.drain()
    up.receive(veh(M.MAVLink_mission_request_int_message(254, 190, 0, 0)), 0.1)
    assert up.drain() == []
    up.receive(req(0), 0.1)
    assert len(up.drain()) == 1


def test_upload_out_of_range_request_is_ignored():
    """A request for a seq beyond the mission is ignored, not answered nor fatal."""
    up = MissionUpload(7, 1, wps(1))
    up.start(0.0)
    up.drain()
    up.receive(req(5), 0.1)
    assert up.drain() == [] and not up.done


def test_empty_upload_is_a_clear_by_count_zero():
    """Uploading no items sends COUNT 0 and succeeds on ACCEPTED."""
    up = MissionUpload(7, 1, ())
    up.start(0.0)
    (count,) = up.drain()
    assert count.count == 0
    up.receive(ack(M.MAV_MISSION_ACCEPTED), 0.1)
    assert up.result.ok and up.result.items == ()


def test_upload_rejects_badly_numbered_items_and_double_start():
    """Construction checks seq numbering; start() twice is a ProtocolStateError."""
    with pytest.raises(InvalidMissionError):
        MissionUpload(7, 1, (wps(2)[1],))
    up = MissionUpload(7, 1, wps(1))
    up.start(0.0)
    with pytest.raises(ProtocolStateError):
        up.start(1.0)


def test_upload_malformed_message_does_not_raise():
    """A message missing fields is absorbed: receive never raises."""

    class Weird:
        def get_type(self):
            return "MISSION_REQUEST_INT"

        def get_srcSystem(self):
            return 7

        def get_srcComponent(self):
            return 1

    up = MissionUpload(7, 1, wps(1))
    up.start(0.0)
    up.receive(Weird(), 0.1)
    assert up.done and not up.result.ok


def test_upload_cancel_tells_vehicle():
    """cancel() mid-transfer sends ACK OPERATION_CANCELLED and fails the result."""
    up = MissionUpload(7, 1, wps(2))
    up.start(0.0)
    up.receive(req(0), 0.1)
    up.drain()
    up.cancel(0.2)
    (msg,) = up.drain()
    assert msg.type == M.MAV_MISSION_OPERATION_CANCELLED
    assert up.result.stage == "cancelled"


def test_upload_sets_mission_type_on_items():
    """A fence upload sends its items with mission_type 1."""
    up = MissionUpload(7, 1, wps(1), mission_type=1)
    up.start(0.0)
    assert up.drain()[0].mission_type == 1
    up.receive(req(0, mission_type=1), 0.1)
    assert up.drain()[0].mission_type == 1


# ---------------------------------------------------------------- download
def item_msg(item, src=VEH, legacy=False):
    """A mission item as the vehicle sends it."""
    m = item.to_float_message(255, 190) if legacy else item.to_int_message(255, 190)
    return veh(m, src)


def test_download_happy_path_sends_final_ack():
    """REQUEST_LIST, COUNT, REQUEST_INT per item, final ACK; result holds the items."""
    items = wps(2)
    dn = MissionDownload(7, 1)
    dn.start(0.0)
    assert types(dn.drain()) == ["MISSION_REQUEST_LIST"]
    dn.receive(veh(M.MAVLink_mission_count_message(255, 190, 2, 0)), 0.1)
    (r0,) = dn.drain()
    assert r0.get_type() == "MISSION_REQUEST_INT" and r0.seq == 0
    assert dn.next_timer() == pytest.approx(0.35)
    dn.receive(item_msg(items[0]), 0.2)
    assert [m.seq for m in dn.drain()] == [1]
    dn.receive(item_msg(items[1], legacy=True), 0.3)  # legacy item accepted
    (final,) = dn.drain()
    assert final.get_type() == "MISSION_ACK" and final.type == 0
    assert dn.result.ok and missions_equal(dn.result.items, items, position_tolerance=50)


def test_download_retries_current_request_and_ignores_stale_items():
    """A timeout re-requests the awaited seq; items for other seqs change nothing."""
    items = wps(2)
    dn = MissionDownload(7, 1)
    dn.start(0.0)
    dn.receive(veh(M.MAVLink_mission_count_message(255, 190, 2, 0)), 0.1)
    dn.drain()
    dn.handle_timer(dn.next_timer())
    assert [(m.get_type(), m.seq) for m in dn.drain()] == [("MISSION_REQUEST_INT", 0)]
    dn.receive(item_msg(items[1]), 0.5)  # wrong seq
    dn.receive(veh(M.MAVLink_mission_count_message(255, 190, 2, 0)), 0.5)  # duplicate COUNT
    assert dn.drain() == []
    dn.receive(item_msg(items[0]), 0.6)
    dn.receive(item_msg(items[0]), 0.6)  # duplicate
    dn.receive(item_msg(items[1]), 0.7)
    assert dn.result.ok and missions_equal(dn.result.items, items)


def test_download_list_timeout_and_item_timeout_fail_cleanly():
    """Silence after REQUEST_LIST fails at 'list'; silence on an item fails at 'items'."""
    dn = MissionDownload(7, 1)
    dn.start(0.0)
    while not dn.done:
        dn.handle_timer(dn.next_timer())
    assert dn.result.stage == "list" and types(dn.drain()).count("MISSION_REQUEST_LIST") == 6

    dn = MissionDownload(7, 1)
    dn.start(0.0)
    dn.receive(veh(M.MAVLink_mission_count_message(255, 190, 3, 0)), 0.1)
    while not dn.done:
        dn.handle_timer(dn.next_timer())
    assert dn.result.stage == "items" and "seq 0" in dn.result.error
    assert dn.next_timer() is None


def test_download_empty_mission_and_refusal():
    """COUNT 0 is an empty success (ACK sent); a DENIED ACK fails the download."""
    dn = MissionDownload(7, 1)
    dn.start(0.0)
    dn.receive(veh(M.MAVLink_mission_count_message(255, 190, 0, 0)), 0.1)
    assert dn.result.ok and dn.result.items == () and types(dn.drain())[-1] == "MISSION_ACK"
    dn = MissionDownload(7, 1)
    dn.start(0.0)
    dn.receive(ack(M.MAV_MISSION_DENIED), 0.1)
    assert not dn.result.ok and dn.result.ack == M.MAV_MISSION_DENIED


# ------------------------------------------------------------------- clear
def test_clear_retries_until_ack():
    """CLEAR_ALL is resent on silence and ends on ACCEPTED."""
    cl = MissionClear(7, 1)
    cl.start(0.0)
    cl.handle_timer(cl.next_timer())
    assert types(cl.drain()) == ["MISSION_CLEAR_ALL"] * 2
    cl.receive(ack(M.MAV_MISSION_ACCEPTED), 2.0)
    assert cl.result.ok and cl.result.retries == 1
    cl.receive(ack(M.MAV_MISSION_ERROR), 2.1)  # duplicate after done: ignored
    assert cl.result.ok


def test_clear_refused_and_timeout():
    """An error ACK or max_retries of silence fails the clear cleanly."""
    cl = MissionClear(7, 1)
    cl.start(0.0)
    cl.receive(ack(M.MAV_MISSION_ERROR), 0.1)
    assert not cl.result.ok and cl.result.ack == M.MAV_MISSION_ERROR
    cl = MissionClear(7, 1, timeouts=Timeouts(max_retries=2))
    cl.start(0.0)
    while not cl.done:
        cl.handle_timer(cl.next_timer())
    assert cl.result.stage == "clear" and cl.result.retries == 3


def test_upload_error_after_last_item_is_held_briefly_for_a_racing_accept():
    """An error ACK after the last item is held one item timeout: an ACCEPTED right behind it
    wins (ArduPilot's ERROR for a duplicated last item can overtake its ACCEPTED); otherwise the
    error ends the upload."""
    up = MissionUpload(7, 1, wps(1))
    up.start(0.0)
    up.receive(req(0), 0.1)
    up.receive(ack(M.MAV_MISSION_ERROR), 0.2)
    assert not up.done and up.next_timer() == pytest.approx(0.45)
    up.receive(ack(M.MAV_MISSION_ACCEPTED), 0.3)
    assert up.result.ok

    up = MissionUpload(7, 1, wps(1))
    up.start(0.0)
    up.receive(req(0), 0.1)
    up.receive(ack(M.MAV_MISSION_ERROR), 0.2)
    up.handle_timer(up.next_timer())
    assert not up.result.ok and up.result.ack == M.MAV_MISSION_ERROR and up.result.stage == "ack"


# ---------------------------------------------------------- state tables
def test_upload_reports_ok_only_once_every_item_went_out():
    """A request for the last item alone, then ACCEPTED (a stale ACK of an earlier upload of
    the same length, or a vehicle skipping items) is not success: the other items never went
    out. The upload goes on and succeeds once every item has been sent."""
    up = MissionUpload(7, 1, wps(3))
    up.start(0.0)
    up.receive(req(2), 0.1)
    assert up.stage == "items"  # not "ack": items 0 and 1 are still unsent
    up.receive(ack(M.MAV_MISSION_ACCEPTED), 0.2)
    assert not up.done and up.ignored["stale_accepted"] == 1
    up.receive(req(0), 0.3)
    up.receive(req(1), 0.4)
    assert up.stage == "ack"
    up.receive(ack(M.MAV_MISSION_ACCEPTED), 0.5)
    assert up.result.ok


def test_ground_tables_are_data_and_every_move_is_checked():
    """Each ground machine's stages are an enum and its moves a table; an illegal move raises
    ProtocolStateError."""
    from fleet_link.mission.ground import (
        CLEAR_TRANSITIONS,
        DOWNLOAD_TRANSITIONS,
        ClearStage,
        DownloadStage,
    )
    from fleet_link.mission.upload import UPLOAD_TRANSITIONS, UploadStage

    for cls, stages, table in (
        (MissionUpload, UploadStage, UPLOAD_TRANSITIONS),
        (MissionDownload, DownloadStage, DOWNLOAD_TRANSITIONS),
        (MissionClear, ClearStage, CLEAR_TRANSITIONS),
    ):
        assert cls.TRANSITIONS is table and set(table) == set(stages)
        for end in (stages.DONE, stages.FAILED, stages.CANCELLED):
            assert table[end] == frozenset() and end in cls.TERMINAL
    assert UPLOAD_TRANSITIONS[UploadStage.ACK] == {
        UploadStage.ACK, UploadStage.DONE, UploadStage.FAILED, UploadStage.CANCELLED
    }
    up = MissionUpload(7, 1, wps(2))
    assert up.stage is UploadStage.IDLE and up.timers() == {"resend_at": None, "hold_until": None}
    up.start(0.0)
    assert up.stage is UploadStage.COUNT and up.stage == "count"
    with pytest.raises(ProtocolStateError, match="illegal move count -> idle"):
        up._move(UploadStage.IDLE)
    up.receive(req(0), 0.1)
    with pytest.raises(ProtocolStateError):
        up._move(UploadStage.COUNT)  # no way back


def test_an_illegal_move_inside_a_handler_becomes_a_failed_result(monkeypatch):
    """receive/handle_timer never raise: an illegal move (a bug) ends the transfer failed."""
    from fleet_link.mission.upload import UploadStage

    up = MissionUpload(7, 1, wps(2))
    up.start(0.0)
    monkeypatch.setattr(up, "_on_ack", lambda result, now: up._move(UploadStage.IDLE))
    up.receive(ack(M.MAV_MISSION_ACCEPTED), 0.1)
    assert up.done and not up.result.ok and up.stage == "failed"
    assert up.result.stage == "count" and "illegal move count -> idle" in up.result.error
    assert up.next_timer() is None

    dn = MissionDownload(7, 1)
    dn.start(0.0)
    monkeypatch.setattr(dn, "_on_timeout", lambda now: dn._move(dn.stage))  # LIST -> LIST
    dn.handle_timer(dn.next_timer())
    assert dn.done and not dn.result.ok and "internal error on timer" in dn.result.error


def test_named_timers_and_next_timer_is_their_minimum():
    """The upload's timers are named fields; next_timer() is the earliest armed one, and a
    held error ACK suspends the silent window until its verdict."""
    up = MissionUpload(7, 1, wps(1))
    up.start(0.0)
    assert up.timers() == {"resend_at": 1.5, "hold_until": None} and up.next_timer() == 1.5
    up.receive(req(0), 0.1)
    assert up.timers()["resend_at"] == pytest.approx(1.6)
    up.receive(ack(M.MAV_MISSION_ERROR), 0.2)
    assert up.timers() == {"resend_at": None, "hold_until": pytest.approx(0.45)}
    dn = MissionDownload(7, 1)
    dn.start(0.0)
    assert dn.timers() == {"resend_at": 1.5}


def test_download_ignores_an_undecodable_item_and_asks_again():
    """A legacy item with a NaN latitude is counted and asked again, not a crash."""
    dn = MissionDownload(7, 1)
    dn.start(0.0)
    dn.receive(veh(M.MAVLink_mission_count_message(255, 190, 1, 0)), 0.1)
    bad = wps(1)[0].to_float_message(255, 190, frame=3)
    bad.x = math.nan
    dn.receive(veh(bad), 0.2)
    assert not dn.done and dn.ignored["bad_item"] == 1
    dn.handle_timer(dn.next_timer())
    assert types(dn.drain())[-1] == "MISSION_REQUEST_INT"
    dn.receive(veh(wps(1)[0].to_int_message(255, 190)), 0.5)
    assert dn.result.ok and dn.result.items[0].same_as(wps(1)[0])


def test_ignored_messages_are_counted_by_reason():
    """Messages that are not for the transfer are counted, not silently lost."""
    up = MissionUpload(7, 1, wps(1), gcs_system=255, gcs_component=190)
    up.start(0.0)
    up.receive(req(0, src=(8, 1)), 0.1)
    up.receive(req(0, src=(7, 2)), 0.1)
    up.receive(req(0, mission_type=1), 0.1)
    up.receive(veh(M.MAVLink_mission_request_int_message(254, 190, 0, 0)), 0.1)
    up.receive(req(9), 0.1)
    assert dict(up.ignored) == {
        "other_system": 1,
        "other_component": 1,
        "other_mission_type": 1,
        "other_ground_station": 1,
        "request_out_of_range": 1,
    }
