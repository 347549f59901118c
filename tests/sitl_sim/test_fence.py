"""The simulated vehicles' geofence (sitl_sim/fence.py) in lockstep virtual time: uploaded
over the mission protocol, enforced at the exact moment a segment leaves it, the
firmware's fence action taken (PX4's GF_ACTION, ArduPilot's FENCE_ACTION), and RTL to
the nearest rally point or home."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as m2

from fleet_link.firmware import ArduPilotFlavor, PX4Flavor
from fleet_link.fleet.fence import FencePolygon, Geofence, fence_items, rally_items
from fleet_link.mission.upload import MissionUpload
from sitl_sim.errors import SimConfigError
from sitl_sim.vehicle import SimVehicle
from tests.sitl_sim.bus import Bus, Ground, of_type
from tests.sitl_sim.helpers import HOME, at, command, copter, rover, rover_mission, uav_mission

ARM, SET_MODE = 400, 176
PX4_MISSION = (1, 4, 4)
AP_ROVER_AUTO = (1, 10, 0)


def _square(e0, n0, e1, n1, inclusion):
    return FencePolygon(inclusion, tuple(at(e, n) for e, n in ((e0, n0), (e1, n0), (e1, n1),
                                                                (e0, n1))))


#: an area of +-300 m around home, a no-go box between 40 and 60 m north, a rally point
FENCE = Geofence((_square(-300, -300, 300, 300, True), _square(-50, 40, 50, 60, False)), (),
                 ((*at(-100, 150), 10.0),))


def rig(cfg, fence=FENCE, items=()):
    bus = Bus()
    vehicle = SimVehicle(cfg, None)
    bus.add(vehicle, cfg.sysid, 1)
    g = bus.add(Ground(), 255, 190)
    fl = PX4Flavor() if cfg.flavor == "px4" else ArduPilotFlavor()
    for mission_type, its in ((1, fence_items(fence)), (2, rally_items(fence))):
        up = MissionUpload(cfg.sysid, 1, its, mission_type=mission_type)
        node = bus.add(up, 255, 190)
        up.start(bus.now)
        bus._pump(node)
        bus.run_until(bus.now + 60, stop=lambda up=up: up.done)
        bus.nodes.remove(node)
        assert up.result.ok, up.result
    if items:
        vehicle.server.load(fl.prepare_upload(items, HOME))
    return bus, vehicle, g


def breaches(v):
    return [e for e in v.events if e.what == "fence_breach"]


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_a_leg_into_a_no_go_box_breaches_at_its_edge_and_returns(flavor):
    """North from home through the box (40-60 m): the breach is at its edge, 40 m north;
    the vehicle says so (PX4 a STATUSTEXT; ArduPilot also FENCE_STATUS, cleared once it
    disarms) and returns to the nearest of home (40 m away) and the rally point (about
    150 m): home. (The next test's breach is nearer the rally point.)"""
    items = uav_mission([(0, 100)], alt=20.0, hold=1.0)
    bus, v, g = rig(copter(flavor=flavor), items=items)
    assert v.fence.active and len(v.fence.rally) == 1
    bus.send(g, command(1, ARM, 1))
    if flavor == "px4":
        bus.send(g, command(1, SET_MODE, *PX4_MISSION))
    else:
        bus.send(g, command(1, SET_MODE, 1, 3, 0))
        bus.send(g, command(1, 300, 0))
    bus.run_until(200, stop=lambda: bool(breaches(v)) and not v.armed)
    (breach,) = breaches(v)
    east, north, action = breach.detail
    assert action == "return"
    assert north == pytest.approx(40.0, abs=0.02) and abs(east) < 0.02  # degE7: ~1 cm
    texts = [m.text for _, m in of_type(g, "STATUSTEXT")]
    status = [m.breach_status for _, m in of_type(g, "FENCE_STATUS")]
    if flavor == "px4":
        assert "Geofence violated, returning" in texts and status == []
    else:
        assert "Fence Breached: RTL" in texts and status[:1] == [1] and status[-1] == 0
    assert not v.armed and math.hypot(v.pos[0], v.pos[1]) < 1e-6  # home was nearer


def test_a_vehicle_pushed_outside_returns_to_the_nearest_rally_point():
    """Pushed 400 m north-west of home, out of the area: it breaches at once and its RTL
    goes to the rally point (nearer than home from there), where it lands and disarms."""
    items = uav_mission([(100, 0), (100, -100)], alt=20.0, hold=1.0)
    bus, v, g = rig(copter(), items=items)
    bus.send(g, command(1, ARM, 1))
    bus.send(g, command(1, SET_MODE, *PX4_MISSION))
    bus.run_until(40)
    assert v.armed and v.in_air and not breaches(v)
    v.push(bus.now, -350.0, 300.0)
    bus.run_until(bus.now + 300, stop=lambda: not v.armed)
    assert breaches(v)[0].detail[2] == "return"
    assert any(e.what == "rtl_rally" for e in v.events)
    rally = v.fence.rally[0]
    assert math.hypot(v.pos[0] - rally[0], v.pos[1] - rally[1]) < 1e-6
    assert not v.in_air and not v.armed


@pytest.mark.parametrize("flavor,value,action,mode", [
    ("px4", 1, "report", "mission"), ("px4", 2, "hold", "hold"), ("px4", 5, "land", "land"),
    ("ardupilot", 0, "report", "mission"), ("ardupilot", 2, "hold", "hold")])
def test_each_fence_action_value_does_what_the_firmware_does(flavor, value, action, mode):
    """A rover drives north through the box with the action parameter at ``value``."""
    items = rover_mission([(0, 100)], hold=1.0)
    cfg = rover(flavor=flavor, fence_action=value) if flavor == "ardupilot" else \
        copter(flavor="px4", fence_action=value)
    if flavor == "px4":
        items = uav_mission([(0, 100)], alt=20.0, hold=1.0)
    bus, v, g = rig(cfg, items=items)
    sysid = cfg.sysid
    bus.send(g, command(sysid, ARM, 1))
    bus.send(g, command(sysid, SET_MODE, *(PX4_MISSION if flavor == "px4" else AP_ROVER_AUTO)))
    bus.run_until(120, stop=lambda: bool(breaches(v)))
    bus.run_until(bus.now + 1.0)
    assert breaches(v)[0].detail[2] == action
    assert v.mode.value == mode
    if action == "report":  # the mission goes on through the box and ends
        bus.run_until(bus.now + 400, stop=lambda: v.mission_state == m2.MISSION_STATE_COMPLETE)
        assert v.mission_state == m2.MISSION_STATE_COMPLETE


def test_a_fence_action_the_firmware_has_not_is_refused():
    with pytest.raises(SimConfigError, match="GF_ACTION 4 is not a px4 fence action"):
        copter(fence_action=4)
    with pytest.raises(SimConfigError, match="FENCE_ACTION 3 is not a ardupilot fence action"):
        rover(fence_action=3)


def test_no_fence_no_breach_and_the_track_is_reported_at_least_once_a_second():
    items = uav_mission([(0, 100), (50, 100)], alt=20.0, hold=2.0)
    bus, v, g = rig(copter(), fence=Geofence(), items=items)
    assert not v.fence.active
    track = []
    v.follow_track(lambda t, sysid, pos, geo: track.append((t, pos)))
    bus.send(g, command(1, ARM, 1))
    bus.send(g, command(1, SET_MODE, *PX4_MISSION))
    bus.run_until(300, stop=lambda: v.mission_state == m2.MISSION_STATE_COMPLETE
                  and not v.armed)
    assert not breaches(v)
    times = [t for t, _ in track]
    assert times == sorted(times) and max(b - a for a, b in zip(times, times[1:])) <= 1.0
    # every turning point is there: the waypoints (20 m up) and home
    for want in ((0.0, 100.0), (50.0, 100.0), (0.0, 0.0)):
        assert min(math.dist(want, p[:2]) for _, p in track) < 0.05
