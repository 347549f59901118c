"""A geofence and rally points as mission items (fleet_link/fleet/fence.py) and routes
with their detour corners (fleet_link/routes.py)."""

from __future__ import annotations

import pytest

from fleet_link.errors import RouteError
from fleet_link.firmware import ArduPilotFlavor, VehicleKind
from fleet_link.fleet.fence import (
    FenceCircle,
    FencePolygon,
    Geofence,
    fence_items,
    geofence_of_items,
    rally_items,
)
from fleet_link.geo import GeoPoint, enu_km_to_geodetic, sites_from_local_km
from fleet_link.routes import RouteConfig, route_to_mission

HOME = GeoPoint(47.397742, 8.545594, 488.0)
SITES = sites_from_local_km({0: (0.2, 0.0), 1: (0.2, 0.3)}, HOME)
FENCE = Geofence(
    (FencePolygon(True, ((47.39, 8.54), (47.39, 8.56), (47.41, 8.56), (47.41, 8.54))),
     FencePolygon(False, ((47.398, 8.545), (47.398, 8.546), (47.399, 8.5455)))),
    (FenceCircle(False, 47.396, 8.55, 35.5),),
    ((47.4, 8.55, 15.0), (47.395, 8.543, 0.0)))


def test_the_fence_and_rally_items_read_back_to_the_same_geofence():
    items = fence_items(FENCE)
    assert [i.command for i in items] == [5001] * 4 + [5002] * 3 + [5004]
    assert [i.param1 for i in items] == [4.0] * 4 + [3.0] * 3 + [35.5]
    assert [i.seq for i in items] == list(range(8))
    assert {i.mission_type for i in items} == {1} and items[0].frame == 5
    rally = rally_items(FENCE)
    assert [(i.command, i.z, i.mission_type) for i in rally] == [(5100, 15.0, 2),
                                                                (5100, 0.0, 2)]
    assert geofence_of_items(items, rally) == FENCE
    # ArduPilot puts no home item in a fence or rally upload
    assert ArduPilotFlavor().prepare_upload(items) == items


def test_items_that_are_no_fence_are_refused():
    items = fence_items(FENCE)
    with pytest.raises(ValueError, match="a polygon of 4 vertices is not 4 items"):
        geofence_of_items(items[:3])
    with pytest.raises(ValueError, match="command 16 is not a fence vertex"):
        geofence_of_items([items[0].replace(command=16)])


def _corner(e, n):
    return enu_km_to_geodetic(e, n, HOME)


def test_a_route_carries_each_legs_corners_and_ends_at_home_before_the_rtl():
    via = ((_corner(0.1, -0.05),), (), (_corner(0.0, 0.2), _corner(-0.05, 0.1)))
    cfg = RouteConfig(survey_alt_m=30.0, sensing_dwell_s=5.0)
    m = route_to_mission([0, 1], SITES, HOME, VehicleKind.COPTER, config=cfg, via=via,
                         home_waypoint=True)
    cmds = [(i.command, i.param1) for i in m.items]
    #      takeoff, corner, site 0, site 1, corner, corner, home, RTL
    assert cmds == [(22, 0.0), (16, 0.0), (16, 5.0), (16, 5.0), (16, 0.0), (16, 0.0),
                    (16, 0.0), (20, 0.0)]
    assert m.seq_to_site == {2: 0, 3: 1}
    assert all(i.z == 30.0 for i in m.items[1:7])
    assert (m.items[6].x, m.items[6].y) == (round(HOME.lat * 1e7), round(HOME.lon * 1e7))
    rover = route_to_mission([0, 1], SITES, HOME, VehicleKind.ROVER, via=via,
                             flavor=ArduPilotFlavor())
    assert [i.command for i in rover.upload_items] == [16, 16, 16, 183, 16, 183, 16, 16, 20]
    assert rover.seq_to_site == {2: 0, 4: 1}  # after ArduPilot's home at seq 0
    assert all(i.z == 0.0 for i in rover.items if i.command == 16)
    plain = route_to_mission([0, 1], SITES, HOME, VehicleKind.COPTER, config=cfg)
    assert plain.mission_id != m.mission_id  # the corners are part of the mission


def test_corners_for_the_wrong_number_of_legs_are_refused():
    with pytest.raises(RouteError, match="via gives 2 legs' corners for a route of 2 sites"):
        route_to_mission([0, 1], SITES, HOME, VehicleKind.COPTER, via=((), ()))
