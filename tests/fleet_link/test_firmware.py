"""fleet_link.firmware: flavour selection, modes, and mission shaping per firmware."""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.errors import FleetLinkError, UnknownFirmwareError
from fleet_link.firmware import ArduPilotFlavor, PX4Flavor, VehicleKind, flavor_for_autopilot
from fleet_link.mission.items import MissionItem, missions_equal

M = mavlink2
HOME = (47.397742, 8.545594, 488.0)


def test_flavor_for_autopilot():
    """12 is PX4, 3 is ArduPilot; others raise unless a default is given."""
    assert isinstance(flavor_for_autopilot(12), PX4Flavor)
    assert isinstance(flavor_for_autopilot(3), ArduPilotFlavor)
    with pytest.raises(UnknownFirmwareError):
        flavor_for_autopilot(0)
    assert issubclass(UnknownFirmwareError, FleetLinkError)
    assert isinstance(flavor_for_autopilot(0, default=PX4Flavor()), PX4Flavor)


def test_vehicle_kind_from_heartbeat_type():
    """Quad/hexa/octo are copters, 10 is a rover, a fixed wing is neither."""
    assert VehicleKind.from_mav_type(2) is VehicleKind.COPTER
    assert VehicleKind.from_mav_type(13) is VehicleKind.COPTER
    assert VehicleKind.from_mav_type(14) is VehicleKind.COPTER
    assert VehicleKind.from_mav_type(10) is VehicleKind.ROVER
    assert VehicleKind.from_mav_type(1) is None


def test_auto_modes_as_heartbeat_reports_them():
    """PX4 AUTO.MISSION packs main 4 / sub 4 into custom_mode; ArduPilot Copter 3, Rover 10."""
    px4 = PX4Flavor().auto_mode(VehicleKind.COPTER)
    assert (
        px4.custom_mode == (4 << 16) | (4 << 24)
        and px4.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    )
    ap = ArduPilotFlavor()
    assert ap.auto_mode(VehicleKind.COPTER).custom_mode == 3
    assert ap.auto_mode(VehicleKind.ROVER).custom_mode == 10
    assert ap.is_auto(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | 128, 10, VehicleKind.ROVER)
    assert not ap.is_auto(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3, VehicleKind.ROVER)
    assert PX4Flavor.autopilot == 12 and ArduPilotFlavor.autopilot == 3


def test_firmware_constants_match_notes():
    """Re-request/give-up and wrong-seq/atomic behaviour per MAVLINK.md."""
    assert (PX4Flavor.rerequest_period, PX4Flavor.upload_idle_timeout) == (0.25, 5.0)
    assert (ArduPilotFlavor.rerequest_period, ArduPilotFlavor.upload_idle_timeout) == (1.0, 8.0)
    assert ArduPilotFlavor.timeout_ack == M.MAV_MISSION_OPERATION_CANCELLED
    assert PX4Flavor.wrong_seq_ack is None
    assert ArduPilotFlavor.wrong_seq_ack == M.MAV_MISSION_INVALID_SEQUENCE
    assert PX4Flavor.atomic_upload and not ArduPilotFlavor.atomic_upload
    assert ArduPilotFlavor.busy_ack == M.MAV_MISSION_DENIED


def _user():
    return (
        MissionItem.waypoint(0, 47.4, 8.5, 20.0, command=M.MAV_CMD_NAV_TAKEOFF),
        MissionItem.waypoint(1, 47.41, 8.51, 20.0),
        MissionItem(2, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_DO_CHANGE_SPEED, param2=3.0),
        MissionItem(3, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_RETURN_TO_LAUNCH),
    )


def test_px4_prepare_forces_mission_frame_on_do_and_rtl():
    """PX4 shaping: DO_CHANGE_SPEED and RTL get frame 2; positional items keep theirs."""
    shaped = PX4Flavor().prepare_upload(_user())
    assert [i.frame for i in shaped] == [6, 6, 2, 2]
    assert [i.seq for i in shaped] == [0, 1, 2, 3]
    assert all(PX4Flavor().check_item(i) == M.MAV_MISSION_ACCEPTED for i in shaped)
    assert PX4Flavor().strip_download(shaped) == shaped


def test_ardupilot_prepare_inserts_home_and_strip_removes_it():
    """ArduPilot shaping: a home placeholder at seq 0, items renumbered; strip undoes it."""
    flavor = ArduPilotFlavor()
    shaped = flavor.prepare_upload(_user(), HOME)
    assert len(shaped) == 5 and [i.seq for i in shaped] == list(range(5))
    home = shaped[0]
    assert home.command == M.MAV_CMD_NAV_WAYPOINT and home.frame == M.MAV_FRAME_GLOBAL
    assert home.lat == pytest.approx(HOME[0], abs=1e-7)
    assert missions_equal(flavor.strip_download(shaped), _user())
    assert flavor.prepare_upload(())[0].x == 0  # placeholder without a home


def test_ardupilot_fence_has_no_home_item():
    """Fence items (mission_type 1) are not given a home placeholder."""
    fence = (MissionItem.waypoint(0, 1.0, 2.0, 0.0, mission_type=1),)
    assert ArduPilotFlavor().prepare_upload(fence) == fence


def test_px4_frame_rules():
    """PX4 rejects a waypoint in MAV_FRAME_MISSION (UNSUPPORTED) and a local frame (UNSUPPORTED_FRAME)."""
    px4 = PX4Flavor()
    wp = MissionItem.waypoint(0, 1.0, 2.0, 3.0)
    assert px4.check_item(wp) == M.MAV_MISSION_ACCEPTED
    assert px4.check_item(wp.replace(frame=M.MAV_FRAME_MISSION)) == M.MAV_MISSION_UNSUPPORTED
    assert (
        px4.check_item(wp.replace(frame=M.MAV_FRAME_LOCAL_NED)) == M.MAV_MISSION_UNSUPPORTED_FRAME
    )
    assert px4.check_item(wp.replace(frame=M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)) == (
        M.MAV_MISSION_UNSUPPORTED_FRAME
    )
    assert ArduPilotFlavor().check_item(wp.replace(frame=M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)) == (
        M.MAV_MISSION_ACCEPTED
    )
