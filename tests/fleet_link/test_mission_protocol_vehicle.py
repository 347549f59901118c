"""The vehicle-side mission server, behaving as PX4 and as ArduPilot, against the ground machines.

Lossless virtual network unless stated; packets are really packed and parsed.
"""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.firmware import ArduPilotFlavor, PX4Flavor
from fleet_link.mission.items import MissionItem, missions_equal
from fleet_link.mission.upload import MissionUpload
from fleet_link.mission.vehicle import VehicleMissionServer
from tests.fleet_link.lossy import GCS, Idle, Link, MissionRig, VirtualNet, roundtrip, start_and_run

M = mavlink2
HOME = (47.397742, 8.545594, 488.0)


def user_mission(n=5, lat=47.3980, lon=8.5460, alt=20.0):
    """A user's mission: takeoff, n-2 waypoints, RTL (RTL in frame 6, as a naive user writes it)."""
    items = [MissionItem.waypoint(0, lat, lon, alt, command=M.MAV_CMD_NAV_TAKEOFF)]
    for i in range(1, n - 1):
        items.append(MissionItem.waypoint(i, lat + 1e-4 * i, lon + 2e-4 * i, alt, hold=3.0))
    items.append(
        MissionItem(n - 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    )
    return tuple(items)


FLAVORS = [pytest.param(PX4Flavor, id="px4"), pytest.param(ArduPilotFlavor, id="ardupilot")]


def g(msg, src=GCS):
    """A message as the ground station sends it."""
    return roundtrip(msg, *src)


def out_types(server):
    """Drain ``server`` and return (type, seq/type field) pairs."""
    res = []
    for m in server.drain():
        t = m.get_type()
        res.append(
            (t, m.type if t == "MISSION_ACK" else getattr(m, "seq", getattr(m, "count", None)))
        )
    return res


# ----------------------------------------------------------- round trips
@pytest.mark.parametrize("flavor_cls", FLAVORS)
def test_upload_then_download_compares_equal(flavor_cls):
    """Shaped upload succeeds; the vehicle stores it; the download, stripped, equals the user's mission."""
    flavor = flavor_cls()
    rig = MissionRig(flavor)
    mission = user_mission()
    shaped = flavor.prepare_upload(mission, HOME)
    res, _ = rig.upload(shaped)
    assert res.ok, res.error
    assert missions_equal(rig.vehicle.items(), shaped) or flavor.seq0_is_home
    down, _ = rig.download()
    assert down.ok
    # in the user's terms (PX4: the RTL's frame was forced to 2 by prepare_upload)
    expected = flavor.strip_download(shaped)
    assert missions_equal(flavor.strip_download(down.items), expected)
    assert len(expected) == len(mission)


def test_ardupilot_reports_its_own_home_at_seq0_in_legacy_frames():
    """ArduPilot keeps its home whatever placeholder was uploaded, and reports 6 as 3."""
    flavor = ArduPilotFlavor()
    rig = MissionRig(flavor, home=HOME)
    shaped = flavor.prepare_upload(user_mission(3), home=(1.0, 2.0, 3.0))  # wrong placeholder
    assert rig.upload(shaped)[0].ok
    down, _ = rig.download()
    home = down.items[0]
    assert (home.seq, home.command, home.frame) == (0, M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL)
    assert home.lat == pytest.approx(HOME[0], abs=1e-7) and home.z == pytest.approx(HOME[2])
    assert down.items[1].frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT  # uploaded as 6
    assert missions_equal(flavor.strip_download(down.items), flavor.strip_download(shaped))
    assert len(rig.vehicle.items()) == 4


def test_px4_reports_int_frames():
    """PX4 reports items uploaded in frame 3 as 6 on a MISSION_REQUEST_INT download."""
    rig = MissionRig(PX4Flavor())
    item = MissionItem.waypoint(0, 1.0, 2.0, 3.0, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT)
    assert rig.upload((item,))[0].ok
    down, _ = rig.download()
    assert down.items[0].frame == 6 and down.items[0].same_as(item)


@pytest.mark.parametrize("flavor_cls", FLAVORS)
def test_vehicle_requesting_with_legacy_mission_request(flavor_cls):
    """A vehicle that requests with legacy MISSION_REQUEST still gets the mission."""
    flavor = flavor_cls(legacy_requests=True)
    rig = MissionRig(flavor)
    shaped = flavor.prepare_upload(user_mission(), HOME)
    res, _ = rig.upload(shaped)
    assert res.ok
    assert any(m.get_type() == "MISSION_REQUEST" for _, who, m in rig.net.sent if who == "vehicle")
    assert missions_equal(flavor.strip_download(rig.vehicle.items()), flavor.strip_download(shaped))


@pytest.mark.parametrize("flavor_cls", FLAVORS)
@pytest.mark.parametrize("frame", [M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT])
def test_legacy_mission_item_frames_0_and_3_accepted(flavor_cls, frame):
    """A MAVProxy-style uploader sending float MISSION_ITEMs in frames 0/3 is accepted."""
    v = VehicleMissionServer(7, 1, flavor_cls(), home=HOME)
    items = [MissionItem.waypoint(i, 47.1 + i * 1e-3, 8.2, 15.0, frame=frame) for i in range(2)]
    v.receive(g(M.MAVLink_mission_count_message(7, 1, 2, 0)), 0.0)
    for item in items:
        (req,) = v.drain()
        assert req.seq == item.seq
        v.receive(g(item.to_float_message(7, 1)), 0.1)
    assert out_types(v) == [("MISSION_ACK", M.MAV_MISSION_ACCEPTED)]
    stored, items = v.items(), items
    if v.flavor.seq0_is_home:  # ArduPilot keeps its own home at seq 0
        stored, items = stored[1:], items[1:]
        assert v.items()[0].lat == pytest.approx(HOME[0], abs=1e-7)
    assert all(s.frame == frame for s in stored)
    assert all(s.same_as(i, position_tolerance=50) for s, i in zip(stored, items, strict=True))


@pytest.mark.parametrize("flavor_cls", FLAVORS)
def test_download_answers_legacy_request_with_legacy_item(flavor_cls):
    """A legacy MISSION_REQUEST is answered with a float MISSION_ITEM."""
    v = VehicleMissionServer(7, 1, flavor_cls(), home=HOME)
    v.load([MissionItem.waypoint(0, 0.0, 0.0, 0.0), MissionItem.waypoint(1, 10.0, 20.0, 30.0)])
    v.receive(g(M.MAVLink_mission_request_message(7, 1, 1, 0)), 0.0)
    (item,) = v.drain()
    assert item.get_type() == "MISSION_ITEM" and item.x == pytest.approx(10.0)


# -------------------------------------------------- refusals and atomicity
def test_px4_unsupported_frame_leaves_previous_mission():
    """PX4 refuses a local-frame item with UNSUPPORTED_FRAME; the old mission stays, also on download."""
    flavor = PX4Flavor()
    rig = MissionRig(flavor)
    old = flavor.prepare_upload(user_mission())
    assert rig.upload(old)[0].ok
    changes = rig.vehicle.changes
    bad = list(flavor.prepare_upload(user_mission(6, lat=47.5)))
    bad[3] = bad[3].replace(frame=M.MAV_FRAME_LOCAL_NED)
    res, _ = rig.upload(tuple(bad))
    assert not res.ok and res.ack == M.MAV_MISSION_UNSUPPORTED_FRAME and res.stage == "items"
    assert "UNSUPPORTED_FRAME" in res.error
    assert missions_equal(rig.vehicle.items(), old) and rig.vehicle.changes == changes
    down, _ = rig.download()
    assert missions_equal(down.items, old)


def test_px4_do_and_rtl_need_mission_frame():
    """PX4 answers UNSUPPORTED for RTL in frame 6; prepare_upload forces frame 2 and it passes."""
    flavor = PX4Flavor()
    rig = MissionRig(flavor)
    raw = user_mission()  # RTL in frame 6
    res, _ = rig.upload(raw)
    assert not res.ok and res.ack == M.MAV_MISSION_UNSUPPORTED
    assert rig.vehicle.items() == ()
    speed = MissionItem(
        1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_DO_CHANGE_SPEED, param2=5.0
    )
    shaped = flavor.prepare_upload((raw[0], speed, *raw[1:]))
    assert shaped[1].frame == M.MAV_FRAME_MISSION and shaped[-1].frame == M.MAV_FRAME_MISSION
    assert rig.upload(shaped)[0].ok


def test_sprayer_support_differs():
    """DO_SPRAYER: PX4 unsupported; ArduPilot only with a sprayer fitted."""
    spray = MissionItem(0, M.MAV_FRAME_MISSION, 216, param1=1)
    assert PX4Flavor().check_item(spray) == M.MAV_MISSION_UNSUPPORTED
    assert ArduPilotFlavor().check_item(spray) == M.MAV_MISSION_UNSUPPORTED
    assert ArduPilotFlavor(has_sprayer=True).check_item(spray) == M.MAV_MISSION_ACCEPTED
    assert ArduPilotFlavor().check_item(spray.replace(frame=M.MAV_FRAME_LOCAL_NED)) == (
        M.MAV_MISSION_UNSUPPORTED_FRAME
    )


def _cut_items_from(seq):
    """A drop filter losing every MISSION_ITEM_INT with seq >= ``seq`` (the link dies mid-upload)."""
    return lambda msg, now: msg.get_type() == "MISSION_ITEM_INT" and msg.seq >= seq


def test_px4_interrupted_upload_keeps_old_mission():
    """PX4 gives up silently after 5 s idle; the ground fails at 'items'; the old mission stays."""
    flavor = PX4Flavor()
    rig = MissionRig(flavor, up=Link(drop=None))
    old = flavor.prepare_upload(user_mission())
    assert rig.upload(old)[0].ok
    rig.net.links["gcs"].drop = _cut_items_from(3)
    res, elapsed = rig.upload(flavor.prepare_upload(user_mission(6, lat=47.6)))
    assert not res.ok and res.stage == "items" and res.ack is None
    assert missions_equal(rig.vehicle.items(), old)
    assert [e[1] for e in rig.vehicle.events].count("upload_timeout") == 1
    assert elapsed <= rig.timeouts.stage_budget + flavor.upload_idle_timeout + 1


def test_ardupilot_interrupted_upload_is_half_replaced():
    """ArduPilot truncates, writes in place, cancels after 8 s: items 1-2 new, 3-5 old."""
    flavor = ArduPilotFlavor()
    rig = MissionRig(flavor)
    old = flavor.prepare_upload(user_mission(5), HOME)  # home + 5
    assert rig.upload(old)[0].ok
    new = flavor.prepare_upload(user_mission(5, lat=47.6), HOME)
    rig.net.links["gcs"].drop = _cut_items_from(3)
    res, _ = rig.upload(new)
    assert not res.ok and res.ack == M.MAV_MISSION_OPERATION_CANCELLED
    stored = rig.vehicle.items()
    assert len(stored) == 6
    assert missions_equal(stored[1:3], new[1:3]) and missions_equal(stored[3:], old[3:])


def test_ardupilot_interrupted_shorter_upload_truncates():
    """A failed shorter ArduPilot upload also leaves the mission cut to the new count."""
    flavor = ArduPilotFlavor()
    rig = MissionRig(flavor)
    old = flavor.prepare_upload(user_mission(6), HOME)  # 7 items
    assert rig.upload(old)[0].ok
    new = flavor.prepare_upload(user_mission(3, lat=47.6), HOME)  # 4 items
    rig.net.links["gcs"].drop = _cut_items_from(2)
    res, _ = rig.upload(new)
    assert not res.ok
    stored = rig.vehicle.items()
    assert len(stored) == 4
    assert stored[1].same_as(new[1]) and missions_equal(stored[2:], old[2:4])


@pytest.mark.parametrize(
    ("flavor_cls", "busy"),
    [(PX4Flavor, M.MAV_MISSION_ERROR), (ArduPilotFlavor, M.MAV_MISSION_DENIED)],
)
def test_second_uploader_while_busy_is_refused(flavor_cls, busy):
    """A second GCS's upload during an upload is refused (PX4 ERROR, ArduPilot DENIED);
    the first completes and the vehicle holds the first one's mission."""
    flavor = flavor_cls()
    net = VirtualNet(seed=1)
    vehicle = VehicleMissionServer(7, 1, flavor, home=HOME)
    net.add(Idle(), *GCS, "gcs1")
    net.add(Idle(), 254, 190, "gcs2")
    net.add(vehicle, 7, 1, "vehicle")
    first = flavor.prepare_upload(user_mission(6), HOME)
    second = flavor.prepare_upload(user_mission(4, lat=10.0), HOME)
    # each ground machine knows its own ids, so it ignores ACKs meant for the other
    up1 = MissionUpload(7, 1, first, gcs_system=255, gcs_component=190)
    up2 = MissionUpload(7, 1, second, gcs_system=254, gcs_component=190)
    net.replace("gcs1", up1)
    net.replace("gcs2", up2)
    up1.start(net.now)
    net.run(lambda: vehicle.busy and vehicle._rx.next_seq >= 2)
    up2.start(net.now)
    net.run(lambda: up1.done and up2.done)
    assert up1.result.ok, up1.result.error
    assert not up2.result.ok and up2.result.ack == busy and up2.result.stage == "count"
    assert missions_equal(flavor.strip_download(vehicle.items()), flavor.strip_download(first))


@pytest.mark.parametrize("flavor_cls", FLAVORS)
def test_download_while_busy_is_refused(flavor_cls):
    """REQUEST_LIST during an upload gets the flavour's busy ACK."""
    flavor = flavor_cls()
    v = VehicleMissionServer(7, 1, flavor)
    v.receive(g(M.MAVLink_mission_count_message(7, 1, 3, 0)), 0.0)
    v.drain()
    v.receive(g(M.MAVLink_mission_request_list_message(7, 1, 0), (254, 190)), 0.1)
    assert out_types(v) == [("MISSION_ACK", flavor.busy_ack)]


# ----------------------------------------------------- per-message quirks
def _start_upload(v, count=3):
    v.receive(g(M.MAVLink_mission_count_message(7, 1, count, 0)), 0.0)
    v.drain()


def _item(seq):
    return MissionItem.waypoint(seq, 1.0 + seq * 1e-3, 2.0, 3.0)


def test_px4_ignores_wrong_seq_item():
    """PX4 drops an item for an unexpected seq without answering."""
    v = VehicleMissionServer(7, 1, PX4Flavor())
    _start_upload(v)
    v.receive(g(_item(2).to_int_message(7, 1)), 0.1)
    assert v.drain() == [] and v.busy


def test_ardupilot_wrong_seq_item_is_invalid_sequence_and_continues():
    """ArduPilot answers a wrong-seq item with INVALID_SEQUENCE and keeps the transfer going."""
    v = VehicleMissionServer(7, 1, ArduPilotFlavor())
    _start_upload(v)
    v.receive(g(_item(2).to_int_message(7, 1)), 0.1)
    assert out_types(v) == [("MISSION_ACK", M.MAV_MISSION_INVALID_SEQUENCE)]
    v.receive(g(_item(0).to_int_message(7, 1)), 0.2)
    assert out_types(v) == [("MISSION_REQUEST_INT", 1)]


@pytest.mark.parametrize(
    ("flavor_cls", "answer"),
    [(PX4Flavor, M.MAV_MISSION_ACCEPTED), (ArduPilotFlavor, M.MAV_MISSION_ERROR)],
)
def test_repeated_last_item_after_completion(flavor_cls, answer):
    """After completion, the last item again: PX4 re-ACKs ACCEPTED, ArduPilot says ERROR."""
    v = VehicleMissionServer(7, 1, flavor_cls())
    _start_upload(v, count=1)
    v.receive(g(_item(0).to_int_message(7, 1)), 0.1)
    assert out_types(v) == [("MISSION_ACK", M.MAV_MISSION_ACCEPTED)]
    v.receive(g(_item(0).to_int_message(7, 1)), 0.2)
    assert out_types(v) == [("MISSION_ACK", answer)]


@pytest.mark.parametrize(
    ("flavor_cls", "period", "give_up", "final"),
    [
        (PX4Flavor, 0.25, 5.0, []),
        (ArduPilotFlavor, 1.0, 8.0, [("MISSION_ACK", M.MAV_MISSION_OPERATION_CANCELLED)]),
    ],
)
def test_rerequest_period_and_give_up(flavor_cls, period, give_up, final):
    """The vehicle re-requests at its period and gives up after its idle timeout."""
    v = VehicleMissionServer(7, 1, flavor_cls())
    _start_upload(v)
    times, msgs = [], []
    while v.next_timer() is not None:
        t = v.next_timer()
        v.handle_timer(t)
        times.append(t)
        msgs += out_types(v)
    assert times[0] == pytest.approx(period)
    assert times[-1] == pytest.approx(give_up)
    assert msgs[: -len(final) or None] == [("MISSION_REQUEST_INT", 0)] * (len(msgs) - len(final))
    assert msgs[len(msgs) - len(final) :] == final
    assert not v.busy


def test_ardupilot_same_uploader_count_restarts():
    """ArduPilot restarts the upload when its uploader sends MISSION_COUNT again."""
    v = VehicleMissionServer(7, 1, ArduPilotFlavor())
    _start_upload(v, count=3)
    v.receive(g(_item(0).to_int_message(7, 1)), 0.1)
    v.drain()
    v.receive(g(M.MAVLink_mission_count_message(7, 1, 2, 0)), 0.2)
    assert out_types(v) == [("MISSION_REQUEST_INT", 0)]


def test_px4_repeated_count_before_first_item_rerequests():
    """PX4 answers a repeated MISSION_COUNT (our request was lost) by requesting seq 0 again."""
    v = VehicleMissionServer(7, 1, PX4Flavor())
    _start_upload(v, count=3)
    v.receive(g(M.MAVLink_mission_count_message(7, 1, 3, 0)), 0.1)
    assert out_types(v) == [("MISSION_REQUEST_INT", 0)]


@pytest.mark.parametrize("flavor_cls", FLAVORS)
def test_count_zero_and_clear(flavor_cls):
    """COUNT 0 and CLEAR_ALL both clear (ArduPilot keeps its home item); the ground's clear succeeds."""
    flavor = flavor_cls()
    rig = MissionRig(flavor)
    assert rig.upload(flavor.prepare_upload(user_mission(), HOME))[0].ok
    res, _ = rig.clear()
    assert res.ok
    assert len(rig.vehicle.items()) == (1 if flavor.seq0_is_home else 0)
    assert rig.upload(flavor.prepare_upload(user_mission(), HOME))[0].ok
    res, _ = rig.upload(())
    assert res.ok and len(rig.vehicle.items()) == (1 if flavor.seq0_is_home else 0)
    down, _ = rig.download()
    assert down.ok and flavor.strip_download(down.items) == ()


@pytest.mark.parametrize("flavor_cls", FLAVORS)
def test_clear_while_busy(flavor_cls):
    """CLEAR_ALL during an upload: ArduPilot answers ERROR, PX4 ignores it."""
    flavor = flavor_cls()
    v = VehicleMissionServer(7, 1, flavor)
    _start_upload(v)
    v.receive(g(M.MAVLink_mission_clear_all_message(7, 1, 0)), 0.1)
    assert out_types(v) == ([] if flavor.atomic_upload else [("MISSION_ACK", M.MAV_MISSION_ERROR)])


def test_ground_cancel_aborts_vehicle_upload():
    """ACK OPERATION_CANCELLED from the uploader ends the vehicle's transfer."""
    v = VehicleMissionServer(7, 1, PX4Flavor())
    _start_upload(v)
    v.receive(g(M.MAVLink_mission_ack_message(7, 1, M.MAV_MISSION_OPERATION_CANCELLED, 0)), 0.1)
    assert not v.busy and v.next_timer() is None


def test_no_space():
    """A MISSION_COUNT beyond the vehicle's capacity is answered NO_SPACE."""
    v = VehicleMissionServer(7, 1, PX4Flavor())
    v.receive(g(M.MAVLink_mission_count_message(7, 1, 10_000, 0)), 0.0)
    assert out_types(v) == [("MISSION_ACK", M.MAV_MISSION_NO_SPACE)]


def test_messages_for_other_vehicles_never_touch_this_one():
    """Two vehicles on one link: an upload to sysid 7 leaves sysid 9 untouched."""
    net = VirtualNet(seed=3)
    v7 = VehicleMissionServer(7, 1, PX4Flavor())
    v9 = VehicleMissionServer(9, 1, PX4Flavor())
    net.add(Idle(), *GCS, "gcs")
    net.add(v7, 7, 1, "v7")
    net.add(v9, 9, 1, "v9")
    mission = PX4Flavor().prepare_upload(user_mission())
    up = MissionUpload(7, 1, mission)
    start_and_run(net, "gcs", up)
    assert up.result.ok
    assert missions_equal(v7.items(), mission)
    assert v9.items() == () and v9.changes == 0 and v9.events == []


def test_target_component_filter():
    """A vehicle answers target component 0, its own and 190, nothing else."""
    v = VehicleMissionServer(7, 1, PX4Flavor())
    for comp, answered in [(1, True), (0, True), (190, True), (2, False)]:
        v.receive(g(M.MAVLink_mission_request_list_message(7, comp, 0)), 0.0)
        assert bool(v.drain()) is answered


@pytest.mark.parametrize("flavor_cls, answered", [
    pytest.param(PX4Flavor, False, id="px4"), pytest.param(ArduPilotFlavor, True, id="ardupilot")])
def test_target_system_zero_is_for_ardupilot_but_not_for_px4(flavor_cls, answered):
    """A mission message to system 0 (broadcast, as MAVProxy sends before it has seen the
    vehicle): ArduPilot handles it (its routing treats 0 as for us), PX4 ignores it
    (CHECK_SYSID_COMPID_MISSION wants its own sysid); another sysid is ignored by both."""
    v = VehicleMissionServer(7, 1, flavor_cls())
    v.receive(g(M.MAVLink_mission_count_message(0, 0, 3, 0)), 0.0)
    assert out_types(v) == ([("MISSION_REQUEST_INT", 0)] if answered else [])
    v = VehicleMissionServer(7, 1, flavor_cls())
    v.receive(g(M.MAVLink_mission_count_message(8, 0, 3, 0)), 0.0)
    assert out_types(v) == []


def test_change_notification_and_set_current():
    """on_mission_changed fires on a completed PX4 upload; MISSION_SET_CURRENT answers MISSION_CURRENT."""
    seen = []
    rig = MissionRig(PX4Flavor())
    rig.vehicle.on_mission_changed = seen.append
    mission = PX4Flavor().prepare_upload(user_mission())
    assert rig.upload(mission)[0].ok
    assert seen == [0]
    rig.vehicle.receive(g(M.MAVLink_mission_set_current_message(7, 1, 2)), 0.0)
    (cur,) = rig.vehicle.drain()
    assert cur.get_type() == "MISSION_CURRENT" and cur.seq == 2 and cur.total == len(mission)
    assert not rig.vehicle.set_current(99)


def test_fence_mission_type_is_separate():
    """A fence upload (mission_type 1) does not touch the mission (type 0)."""
    rig = MissionRig(PX4Flavor())
    mission = PX4Flavor().prepare_upload(user_mission())
    assert rig.upload(mission)[0].ok
    fence = tuple(
        MissionItem.waypoint(
            i,
            47.39 + i * 1e-3,
            8.54,
            0.0,
            frame=M.MAV_FRAME_GLOBAL_INT,
            command=M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
            mission_type=1,
        ).replace(param1=3)
        for i in range(3)
    )
    res, _ = rig.upload(fence, mission_type=1)
    assert res.ok, res.error
    assert missions_equal(rig.vehicle.items(1), fence) and missions_equal(
        rig.vehicle.items(0), mission
    )
    down, _ = rig.download(mission_type=1)
    assert down.ok and missions_equal(down.items, fence)


# ------------------------------------------------------- hostile input
@pytest.mark.parametrize("flavor_cls", FLAVORS)
def test_count_65535_is_refused_no_space_with_nothing_allocated(flavor_cls):
    """MISSION_COUNT 65535 (the uint16 maximum) is a clear NO_SPACE refusal: no upload starts,
    no timer, the stored mission is untouched (ArduPilot does not truncate), and it is counted."""
    flavor = flavor_cls()
    v = VehicleMissionServer(7, 1, flavor, home=HOME)
    old = flavor.prepare_upload(user_mission(), HOME)
    v.load(old)
    changes = v.changes
    v.receive(g(M.MAVLink_mission_count_message(7, 1, 65535, 0)), 0.0)
    assert out_types(v) == [("MISSION_ACK", M.MAV_MISSION_NO_SPACE)]
    assert not v.busy and v.stage == "idle" and v.next_timer() is None and v._rx is None
    assert v.items() == old and v.changes == changes and v.ignored["no_space"] == 1


def test_configured_capacity_bounds_the_count():
    """``capacity`` overrides the flavour's limit: one more than it is NO_SPACE, it itself is fine."""
    v = VehicleMissionServer(7, 1, PX4Flavor(), capacity=10)
    assert v.capacity == 10
    v.receive(g(M.MAVLink_mission_count_message(7, 1, 11, 0)), 0.0)
    assert out_types(v) == [("MISSION_ACK", M.MAV_MISSION_NO_SPACE)] and not v.busy
    v.receive(g(M.MAVLink_mission_count_message(7, 1, 10, 0)), 0.1)
    assert out_types(v) == [("MISSION_REQUEST_INT", 0)] and v.busy
    with pytest.raises(ValueError):
        VehicleMissionServer(7, 1, PX4Flavor(), capacity=70_000)


@pytest.mark.parametrize("flavor_cls", FLAVORS)
@pytest.mark.parametrize("legacy", [False, True])
def test_item_for_a_mission_never_announced_is_refused_counted_and_changes_nothing(
    flavor_cls, legacy
):
    """A MISSION_ITEM(_INT) with no MISSION_COUNT before it: ACK ERROR, counted, no state change."""
    flavor = flavor_cls()
    v = VehicleMissionServer(7, 1, flavor, home=HOME)
    old = flavor.prepare_upload(user_mission(), HOME)
    v.load(old)
    changes, events = v.changes, list(v.events)
    for seq in (0, 1, 3, 65535):
        it = _item(seq)
        msg = it.to_float_message(7, 1) if legacy else it.to_int_message(7, 1)
        v.receive(g(msg), 0.1)
        assert out_types(v) == [("MISSION_ACK", M.MAV_MISSION_ERROR)]
    assert v.ignored["item_without_upload"] == 4
    assert v.items() == old and v.changes == changes and v.events == events
    assert not v.busy and v.next_timer() is None


@pytest.mark.parametrize("flavor_cls", FLAVORS)
def test_out_of_range_seq_during_an_upload_changes_nothing(flavor_cls):
    """Items with seq beyond the count (or 65535) mid-upload: PX4 ignores, ArduPilot answers
    INVALID_SEQUENCE; either way the transfer still waits for seq 0, and it is counted."""
    flavor = flavor_cls()
    v = VehicleMissionServer(7, 1, flavor)
    _start_upload(v, count=3)
    for seq in (3, 4, 65535):
        v.receive(g(_item(seq).to_int_message(7, 1)), 0.1)
    expected = [] if flavor.wrong_seq_ack is None else [("MISSION_ACK", flavor.wrong_seq_ack)] * 3
    assert out_types(v) == expected
    assert v.busy and v._rx.next_seq == 0 and v.ignored["wrong_seq"] == 3


@pytest.mark.parametrize("flavor_cls", FLAVORS)
def test_wrong_mission_type_item_is_refused_and_the_upload_goes_on(flavor_cls):
    """An item of another mission_type during a mission upload: ACK ERROR, nothing stored,
    the upload continues and completes with the right items only."""
    v = VehicleMissionServer(7, 1, flavor_cls(), home=HOME)
    _start_upload(v, count=2)
    v.receive(g(_item(0).replace(mission_type=1).to_int_message(7, 1)), 0.1)
    assert out_types(v) == [("MISSION_ACK", M.MAV_MISSION_ERROR)]
    assert v.busy and v._rx.next_seq == 0 and v.ignored["wrong_mission_type"] == 1
    assert v.items(1) == ()
    v.receive(g(_item(0).to_int_message(7, 1)), 0.2)
    v.receive(g(_item(1).to_int_message(7, 1)), 0.3)
    assert out_types(v)[-1] == ("MISSION_ACK", M.MAV_MISSION_ACCEPTED)
    assert v.items()[1].same_as(_item(1))


@pytest.mark.parametrize("flavor_cls", FLAVORS)
def test_messages_with_a_wrong_target_are_ignored_and_counted(flavor_cls):
    """COUNT, items and CLEAR_ALL for another vehicle or component: no answer, no change."""
    flavor = flavor_cls()
    v = VehicleMissionServer(7, 1, flavor, home=HOME)
    old = flavor.prepare_upload(user_mission(), HOME)
    v.load(old)
    for ts, tc in ((8, 1), (7, 2), (9, 0)):
        v.receive(g(M.MAVLink_mission_count_message(ts, tc, 2, 0)), 0.0)
        v.receive(g(_item(0).to_int_message(ts, tc)), 0.0)
        v.receive(g(M.MAVLink_mission_clear_all_message(ts, tc, 0)), 0.0)
    assert v.drain() == [] and v.items() == old and not v.busy
    assert v.ignored["not_for_us"] == 9


@pytest.mark.parametrize("flavor_cls", FLAVORS)
def test_duplicated_and_reordered_items_store_the_mission_exactly_once(flavor_cls):
    """Items duplicated and out of order: only the awaited seq is taken; one ACCEPTED at the end."""
    flavor = flavor_cls()
    v = VehicleMissionServer(7, 1, flavor, home=HOME)
    _start_upload(v, count=3)
    for t, seq in enumerate((0, 0, 2, 1, 1, 0, 2, 2)):
        v.receive(g(_item(seq).to_int_message(7, 1)), 0.1 * (t + 1))
    acks = [r for kind, r in out_types(v) if kind == "MISSION_ACK"]
    assert acks.count(M.MAV_MISSION_ACCEPTED) == 1 + (1 if flavor.reack_last_item else 0)
    stored = v.items()
    assert len(stored) == 3 and all(stored[i].same_as(_item(i)) for i in (1, 2))
    assert not v.busy


def test_px4_reack_of_the_last_item_stops_once_the_mission_changed():
    """PX4 re-ACKs a repeated last item (its ACK was lost) only while that mission is still
    stored: after a clear the same item is an item with no upload, refused with ERROR."""
    v = VehicleMissionServer(7, 1, PX4Flavor())
    _start_upload(v, count=1)
    v.receive(g(_item(0).to_int_message(7, 1)), 0.1)
    assert out_types(v) == [("MISSION_ACK", M.MAV_MISSION_ACCEPTED)]
    v.receive(g(_item(0).to_int_message(7, 1)), 0.2)
    assert out_types(v) == [("MISSION_ACK", M.MAV_MISSION_ACCEPTED)]
    v.receive(g(M.MAVLink_mission_clear_all_message(7, 1, 0), (254, 190)), 0.3)
    v.drain()
    v.receive(g(_item(0).to_int_message(7, 1)), 0.4)
    assert out_types(v) == [("MISSION_ACK", M.MAV_MISSION_ERROR)] and v.items() == ()


def test_ardupilot_in_place_upload_after_an_empty_load_keeps_home_at_seq0():
    """ArduPilot loaded with nothing (not even home) still writes item 1 at seq 1."""
    v = VehicleMissionServer(7, 1, ArduPilotFlavor(), home=HOME)
    v.load([])
    _start_upload(v, count=3)
    for seq in range(3):
        v.receive(g(_item(seq).to_int_message(7, 1)), 0.1 * (seq + 1))
    stored = v.items()
    assert len(stored) == 3 and stored[1].same_as(_item(1)) and stored[2].same_as(_item(2))


def test_vehicle_stage_table_and_named_timers():
    """The vehicle's stages move IDLE <-> RECEIVING only through the table; its timers are
    ``request_at`` and ``abandon_at`` and next_timer() is their minimum."""
    from fleet_link.errors import ProtocolStateError
    from fleet_link.mission.vehicle import VEHICLE_TRANSITIONS, VehicleStage

    assert VEHICLE_TRANSITIONS == {
        VehicleStage.IDLE: frozenset({VehicleStage.RECEIVING}),
        VehicleStage.RECEIVING: frozenset({VehicleStage.IDLE}),
    }
    v = VehicleMissionServer(7, 1, PX4Flavor())
    assert v.timers() == {"request_at": None, "abandon_at": None}
    _start_upload(v)
    assert v.stage is VehicleStage.RECEIVING
    assert v.timers() == {"request_at": 0.25, "abandon_at": 5.0} and v.next_timer() == 0.25
    with pytest.raises(ProtocolStateError):
        v._move(VehicleStage.RECEIVING)


def test_vehicle_internal_error_abandons_the_upload_and_is_counted(monkeypatch):
    """An exception inside a handler never escapes: it is counted and the upload abandoned
    (PX4 keeps its old mission)."""
    flavor = PX4Flavor()
    v = VehicleMissionServer(7, 1, flavor)
    old = flavor.prepare_upload(user_mission())
    v.load(old)
    _start_upload(v, count=2)

    def boom(item):
        raise RuntimeError("boom")

    monkeypatch.setattr(flavor, "check_item", boom)
    v.receive(g(_item(0).to_int_message(7, 1)), 0.1)  # must not raise
    assert v.ignored["internal_error"] == 1 and not v.busy and v.items() == old
    assert v.next_timer() is None
