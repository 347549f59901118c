"""Tests for fleet_link.routes: routes to mission items, and validation."""

import pytest

from fleet_link.errors import (
    AltitudeOutOfRangeError,
    LatitudeOutOfRangeError,
    LongitudeOutOfRangeError,
    MissionValidationError,
    RouteError,
    TooManyItemsError,
)
from fleet_link.firmware import ArduPilotFlavor, PX4Flavor, VehicleKind
from fleet_link.geo import GeoPoint, sites_from_local_km
from fleet_link.mission.items import MissionItem
from fleet_link.routes import (
    MAV_CMD_DO_SET_SERVO,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
    MissionLimits,
    RouteConfig,
    route_to_mission,
    validate_items,
)

HOME = GeoPoint(47.397742, 8.545594, 488.0)
SITES = sites_from_local_km({1: (0.0, 1.0), 2: (1.0, 1.0), 3: (1.0, 0.0)}, HOME)


def test_uav_mission_shape():
    """UAV: takeoff to survey altitude, one waypoint with dwell per site in route order, RTL."""
    cfg = RouteConfig(survey_alt_m=40.0, sensing_dwell_s=3.0)
    m = route_to_mission([3, 1, 2], SITES, HOME, VehicleKind.COPTER, config=cfg)
    cmds = [it.command for it in m.items]
    assert cmds == [MAV_CMD_NAV_TAKEOFF] + [MAV_CMD_NAV_WAYPOINT] * 3 + [MAV_CMD_NAV_RETURN_TO_LAUNCH]
    assert m.items[0].z == 40.0
    for seq, sid in zip((1, 2, 3), (3, 1, 2), strict=True):
        item = m.items[seq]
        assert item.param1 == 3.0 and item.z == 40.0 and item.frame == 6
        assert item.x == round(SITES[sid].lat * 1e7) and item.y == round(SITES[sid].lon * 1e7)
    assert m.seq_to_site == {1: 3, 2: 1, 3: 2}
    assert m.items[-1].frame == 2  # PX4 needs MAV_FRAME_MISSION for RTL
    assert [it.seq for it in m.items] == list(range(5))


def test_rover_mission_has_dwell_and_servo_action():
    """Rover: waypoint with cleaning dwell then DO_SET_SERVO per site, RTL; no takeoff."""
    cfg = RouteConfig(cleaning_dwell_s=20.0, cleaning_servo=10, cleaning_pwm=1800)
    m = route_to_mission([2, 3], SITES, HOME, VehicleKind.ROVER, config=cfg)
    cmds = [it.command for it in m.items]
    assert cmds == [16, MAV_CMD_DO_SET_SERVO, 16, MAV_CMD_DO_SET_SERVO, 20]
    assert m.items[0].param1 == 20.0 and m.items[0].z == 0.0
    assert (m.items[1].param1, m.items[1].param2, m.items[1].frame) == (10.0, 1800.0, 2)
    assert m.seq_to_site == {0: 2, 2: 3}


def test_seq_map_follows_ardupilot_home_item():
    """With ArduPilot's home item at seq 0 the site map shifts by one; PX4 keeps it."""
    m = route_to_mission([1, 2], SITES, HOME, VehicleKind.COPTER, flavor=ArduPilotFlavor())
    assert len(m.upload_items) == len(m.items) + 1
    assert m.upload_items[0].x == round(HOME.lat * 1e7) and m.upload_items[0].frame == 0
    assert m.seq_to_site == {2: 1, 3: 2}
    assert m.upload_items[2].x == m.items[1].x
    px4 = route_to_mission([1, 2], SITES, HOME, VehicleKind.COPTER, flavor=PX4Flavor())
    assert px4.seq_to_site == {1: 1, 2: 2} and px4.upload_items == px4.items


def test_mission_id_is_deterministic_and_content_based():
    """The same route gives the same mission id; a different route a different one."""
    a = route_to_mission([1, 2], SITES, HOME, VehicleKind.COPTER)
    b = route_to_mission([1, 2], SITES, HOME, VehicleKind.COPTER)
    c = route_to_mission([2, 1], SITES, HOME, VehicleKind.COPTER)
    assert a.mission_id == b.mission_id != c.mission_id
    assert 1 <= a.mission_id < 2**24


def test_unknown_site_and_kind_rejected():
    """An unknown site id or a non-flyable vehicle kind raises RouteError."""
    with pytest.raises(RouteError, match="unknown site 42"):
        route_to_mission([1, 42], SITES, HOME, VehicleKind.COPTER)
    with pytest.raises(RouteError):
        route_to_mission([1], SITES, HOME, "plane")


def test_survey_altitude_above_limit_rejected():
    """A survey altitude above the limit fails validation naming the item."""
    cfg = RouteConfig(survey_alt_m=150.0)
    with pytest.raises(AltitudeOutOfRangeError) as info:
        route_to_mission([1], SITES, HOME, VehicleKind.COPTER, config=cfg)
    assert info.value.seq == 0


def test_validate_items_precise_errors():
    """validate_items raises the specific error class for lat, lon, count and seq problems."""
    good = MissionItem.waypoint(0, 47.0, 8.0, 10.0)
    validate_items([good])
    with pytest.raises(LatitudeOutOfRangeError):
        validate_items([good.replace(x=900_000_001)])
    with pytest.raises(LongitudeOutOfRangeError):
        validate_items([good.replace(y=-1_800_000_001)])
    with pytest.raises(TooManyItemsError):
        validate_items([good.replace(seq=i) for i in range(4)], MissionLimits(max_items=3))
    with pytest.raises(MissionValidationError, match="seq 5"):
        validate_items([good.replace(seq=5)])
    with pytest.raises(AltitudeOutOfRangeError):
        validate_items([good.replace(z=-1.0)])


def test_rover_site_at_home_still_maps_past_ardupilot_home_item():
    """A rover site exactly at home is not confused with ArduPilot's home item at seq 0."""
    sites = {7: HOME, 8: SITES[1]}
    m = route_to_mission([7, 8], sites, HOME, VehicleKind.ROVER, flavor=ArduPilotFlavor(),
                         config=RouteConfig(cleaning_dwell_s=0.0, acceptance_radius_m=0.0))
    assert m.seq_to_site == {1: 7, 3: 8}
    assert m.upload_items[1].x == m.upload_items[0].x  # same position as the home item


def test_flavor_that_reorders_is_refused():
    """A flavour that reorders items makes route_to_mission refuse to guess the seq map."""

    class Reversing:
        def prepare_upload(self, items, home):
            return [it.replace(seq=i) for i, it in enumerate(reversed(items))]

    with pytest.raises(RouteError, match="cannot map"):
        route_to_mission([1, 2], SITES, HOME, VehicleKind.COPTER, flavor=Reversing())
