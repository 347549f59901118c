"""SimVehicle as a pure machine in lockstep virtual time (no sockets, no sleeps)."""

import math

import pytest
from pymavlink.dialects.v20 import common as m2

from fleet_link.commands import MissionProgress
from fleet_link.firmware import ArduPilotFlavor, PX4Flavor
from fleet_link.mission.items import missions_equal
from fleet_link.mission.upload import MissionUpload
from fleet_link.readings import ReadingKind, decode_reading, is_reading_message
from sitl_sim.config import VehicleFaults
from sitl_sim.vehicle import SimVehicle
from tests.sitl_sim.bus import Bus, Ground, of_type
from tests.sitl_sim.helpers import (
    HOME,
    at,
    command,
    copter,
    rover,
    rover_mission,
    small_world,
    uav_mission,
)

ARM, SET_MODE, START, RTL, TAKEOFF = 400, 176, 300, 20, 22
PX4_MISSION = (1, 4, 4)
AP_COPTER_AUTO = (1, 3, 0)
AP_ROVER_AUTO = (1, 10, 0)


def rig(cfg, world=None, items=None, flavor=None):
    bus = Bus()
    vehicle = SimVehicle(cfg, world)
    bus.add(vehicle, cfg.sysid, 1)
    gnode = bus.add(Ground(), 255, 190)
    if items is not None:
        fl = flavor or (PX4Flavor() if cfg.flavor == "px4" else ArduPilotFlavor())
        vehicle.server.load(fl.prepare_upload(items, HOME))
    return bus, vehicle, gnode


def acks(gnode, cmd):
    return [m.result for _, m in of_type(gnode, "COMMAND_ACK") if m.command == cmd]


def reached(gnode):
    return [m.seq for _, m in of_type(gnode, "MISSION_ITEM_REACHED")]


def dedup(seq):
    out = []
    for s in seq:
        if s not in out:
            out.append(s)
    return out


def start_px4(bus, g, sysid=1):
    bus.send(g, command(sysid, ARM, 1))
    bus.send(g, command(sysid, SET_MODE, *PX4_MISSION))


def test_px4_mission_runs_reports_each_item_and_ends_at_count():
    """PX4: arm + AUTO.MISSION flies takeoff/waypoints/RTL; every item reached in order
    (repeated 3x), MISSION_CURRENT ends at seq == count, disarmed at home on the ground."""
    items = uav_mission([(0, 100), (80, 100), (80, 0)], hold=1.0)
    bus, v, g = rig(copter(), items=items)
    start_px4(bus, g)
    assert acks(g, ARM) == [0] and acks(g, SET_MODE) == [0]
    bus.run_until(300, stop=lambda: v.mission_state == m2.MISSION_STATE_COMPLETE)
    bus.run_until(bus.now + 2)
    raw = reached(g)
    assert dedup(raw) == [0, 1, 2, 3, 4]
    assert all(raw.count(s) == 3 for s in range(5))
    progress = MissionProgress(1, 1, count=len(items))
    events = [e for _, m in g.log for e in progress.receive(m, 0.0)]
    assert [e.seq for e in events if e.kind == "reached"] == [0, 1, 2, 3, 4]
    assert progress.finished
    last = of_type(g, "MISSION_CURRENT")[-1][1]
    assert (last.seq, last.total, last.mission_state) == (5, 5, m2.MISSION_STATE_COMPLETE)
    assert not v.armed and not v.in_air
    assert math.hypot(v.pos[0], v.pos[1]) < 1e-6 and v.pos[2] == 0.0
    pos = of_type(g, "GLOBAL_POSITION_INT")[-1][1]
    assert abs(pos.lat - round(HOME[0] * 1e7)) <= 1 and pos.relative_alt == 0
    hb = of_type(g, "HEARTBEAT")[-1][1]
    assert hb.base_mode & m2.MAV_MODE_FLAG_SAFETY_ARMED == 0


def test_dwell_and_loiter_time_are_exact():
    """Takeoff climbs at 3 m/s, cruise is 10 m/s, NAV_WAYPOINT holds param1 s and
    NAV_LOITER_TIME param1 s before MISSION_ITEM_REACHED."""
    items = uav_mission([(0, 100)], alt=30.0, hold=7.0, rtl=False)
    lat, lon = at(0, 200)
    from fleet_link.mission.items import MissionItem

    items.append(MissionItem.waypoint(2, lat, lon, 30.0, hold=4.0, command=19))
    bus, v, g = rig(copter(), items=items)
    start_px4(bus, g)
    t0 = bus.now
    bus.run_until(200, stop=lambda: v.mission_state == m2.MISSION_STATE_COMPLETE)
    times = {m.seq: t for t, m in of_type(g, "MISSION_ITEM_REACHED") if m.seq not in ()}
    first = {}
    for t, m in of_type(g, "MISSION_ITEM_REACHED"):
        first.setdefault(m.seq, t)
    assert first[0] - t0 == pytest.approx(30.0 / 3.0, abs=1e-6)
    assert first[1] - first[0] == pytest.approx(100.0 / 10.0 + 7.0, abs=1e-3)
    assert first[2] - first[1] == pytest.approx(100.0 / 10.0 + 4.0, abs=1e-3)
    assert times  # repeats exist too
    # mission without RTL: PX4 holds in the air at the last waypoint
    assert v.in_air and v.mode.value == "hold"


def test_ardupilot_copter_waits_for_mission_start_and_reports_once():
    """ArduCopter: AUTO while armed on the ground does not fly; MISSION_START does.
    Home (seq 0) is never executed, each item is reached once, and at the end
    MISSION_CURRENT holds the last seq with mission_state COMPLETE."""
    items = uav_mission([(0, 60), (60, 60)], hold=1.0)
    bus, v, g = rig(copter(flavor="ardupilot"), items=items)
    bus.send(g, command(1, ARM, 1))
    bus.send(g, command(1, SET_MODE, *AP_COPTER_AUTO))
    bus.run_until(20)
    assert not v.in_air and reached(g) == []
    bus.send(g, command(1, START))
    assert acks(g, START) == [0]
    bus.run_until(300, stop=lambda: v.mission_state == m2.MISSION_STATE_COMPLETE)
    bus.run_until(bus.now + 2)
    assert reached(g) == [1, 2, 3, 4]  # seq 0 is home
    last = of_type(g, "MISSION_CURRENT")[-1][1]
    assert (last.seq, last.total, last.mission_state) == (4, 5, m2.MISSION_STATE_COMPLETE)
    hb = of_type(g, "HEARTBEAT")[-1][1]
    assert (hb.type, hb.autopilot) == (2, 3)
    assert not v.armed and math.hypot(*v.pos[:2]) < 1e-6


def test_ardupilot_rover_auto_starts_and_stays_on_the_ground():
    """ArduRover: AUTO while armed starts the mission at once; altitude stays 0; HEARTBEAT
    type 10 with custom_mode 10 while in AUTO."""
    bus, v, g = rig(rover(), items=rover_mission([(20, 0), (20, 20)], hold=1.0))
    bus.send(g, command(3, ARM, 1))
    bus.send(g, command(3, SET_MODE, *AP_ROVER_AUTO))
    bus.run_until(3)
    hb = of_type(g, "HEARTBEAT")[-1][1]
    assert (hb.type, hb.autopilot, hb.custom_mode) == (10, 3, 10)
    bus.run_until(200, stop=lambda: v.mission_state == m2.MISSION_STATE_COMPLETE)
    assert reached(g) == [1, 3, 5]  # NAV items only: waypoints and RTL
    assert all(m.relative_alt == 0 for _, m in of_type(g, "GLOBAL_POSITION_INT"))
    assert not v.armed and math.hypot(*v.pos[:2]) < 1e-6


def test_rtl_command_mid_mission_returns_lands_and_disarms():
    """MAV_CMD_NAV_RETURN_TO_LAUNCH after the first waypoint: no later item is reached,
    the copter flies home, lands and disarms; RTL on the ground is refused."""
    bus, v, g = rig(copter(), items=uav_mission([(0, 100), (100, 100)], hold=1.0))
    bus.send(g, command(1, RTL))
    assert acks(g, RTL) == [m2.MAV_RESULT_DENIED]  # on the ground
    start_px4(bus, g)
    bus.run_until(100, stop=lambda: 1 in reached(g))
    bus.send(g, command(1, RTL))
    assert acks(g, RTL)[-1] == m2.MAV_RESULT_ACCEPTED
    bus.run_until(bus.now + 120)
    assert max(reached(g)) == 1
    assert not v.armed and not v.in_air and math.hypot(*v.pos[:2]) < 1e-6
    assert v.mission_state == m2.MISSION_STATE_PAUSED
    assert of_type(g, "HEARTBEAT")[-1][1].custom_mode == (4 << 16) | (5 << 24)  # AUTO.RTL


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_mission_longer_than_range_is_refused(flavor):
    """A UAV with a 1 km range refuses (ACK DENIED + STATUSTEXT) to start a 1.2 km mission
    and accepts a 0.8 km one."""
    long_items = uav_mission([(0, 300), (300, 300)])  # 300+300+424 = 1024 m
    bus, v, g = rig(copter(flavor=flavor, max_distance_m=1000.0), items=long_items)
    bus.send(g, command(1, ARM, 1))
    if flavor == "px4":
        bus.send(g, command(1, SET_MODE, *PX4_MISSION))
        refused = acks(g, SET_MODE)
    else:
        bus.send(g, command(1, SET_MODE, *AP_COPTER_AUTO))
        bus.send(g, command(1, START))
        refused = acks(g, START)
    assert refused == [m2.MAV_RESULT_DENIED]
    assert any(b"range" in m.text.encode() if isinstance(m.text, str) else b"range" in m.text
               for _, m in of_type(g, "STATUSTEXT"))
    bus.run_until(20)
    assert not v.in_air
    fl = PX4Flavor() if flavor == "px4" else ArduPilotFlavor()
    v.server.load(fl.prepare_upload(uav_mission([(0, 200), (200, 200)]), HOME))  # 883 m
    bus.send(g, command(1, SET_MODE, *(PX4_MISSION if flavor == "px4" else AP_COPTER_AUTO)))
    if flavor == "ardupilot":
        bus.send(g, command(1, START))
    bus.run_until(30)
    assert v.in_air


def test_range_policy_rtl_aborts_before_a_leg_it_could_not_return_from():
    """range_policy="rtl": the mission starts, the copter turns home before the leg that
    would leave it short, and its path never exceeds the range."""
    items = uav_mission([(0, 300), (300, 300), (300, 0)], hold=0.0)  # 300+300+300+300
    bus, v, g = rig(copter(max_distance_m=1100.0, range_policy="rtl"), items=items)
    start_px4(bus, g)
    assert acks(g, SET_MODE) == [0]
    bus.run_until(400, stop=lambda: not v.armed and v.now > 10)
    assert dedup(reached(g)) == [0, 1, 2]
    assert any(e.what == "range_abort" for e in v.events)
    assert v.odometer_m == pytest.approx(300 + 300 + math.hypot(300, 300))  # <= 1100
    assert math.hypot(*v.pos[:2]) < 1e-6 and not v.in_air


def test_battery_failsafe_returns_to_launch_and_blocks_arming():
    """A battery fault mid-mission drops the level below the failsafe threshold: the copter
    says so (STATUSTEXT), returns home, lands, disarms, and refuses to arm again."""
    cfg = copter(faults=VehicleFaults(battery_fails_at=20.0))
    bus, v, g = rig(cfg, items=uav_mission([(0, 300), (300, 300)], hold=1.0))
    start_px4(bus, g)
    bus.run_until(200, stop=lambda: not v.armed and v.now > 21)
    assert v.failsafe
    assert any("battery" in (m.text if isinstance(m.text, str) else m.text.decode())
               for _, m in of_type(g, "STATUSTEXT"))
    assert dedup(reached(g)) == [0]  # never reached the first waypoint at 300 m
    assert math.hypot(*v.pos[:2]) < 1e-6 and not v.in_air
    bus.run_until(bus.now + 2)
    status = of_type(g, "SYS_STATUS")[-1][1]
    assert status.battery_remaining < 20
    assert of_type(g, "HEARTBEAT")[-1][1].system_status == m2.MAV_STATE_CRITICAL
    bus.send(g, command(1, ARM, 1))
    assert acks(g, ARM)[-1] == m2.MAV_RESULT_DENIED


def test_battery_drains_while_flying_and_triggers_failsafe_by_itself():
    """With a 60 s endurance the battery reported in SYS_STATUS drops while flying and
    the failsafe fires at 20 % (after 48 s of flight) without any fault injected."""
    cfg = copter(battery_endurance_s=60.0)
    bus, v, g = rig(cfg, items=uav_mission([(0, 2000)], hold=0.0))
    bus.run_until(5)
    idle = [m.battery_remaining for _, m in of_type(g, "SYS_STATUS")]
    assert idle and set(idle) == {100}
    start_px4(bus, g)
    t0 = bus.now
    bus.run_until(t0 + 120, stop=lambda: v.failsafe)
    assert bus.now - t0 == pytest.approx(48.0, abs=0.01)
    levels = [m.battery_remaining for t, m in of_type(g, "SYS_STATUS") if t > t0]
    assert levels == sorted(levels, reverse=True) and levels[-1] < 25
    assert v.mode.value == "rtl"


def test_battery_is_swapped_at_home_between_sorties_but_not_after_a_fault():
    """battery_swap_at_home: a copter that flew its pack low lands at home with a full one
    and may arm again; a pack that failed by an injected fault is not swapped."""
    cfg = copter(battery_endurance_s=60.0, battery_swap_at_home=True)
    bus, v, g = rig(cfg, items=uav_mission([(0, 2000)], hold=0.0))
    start_px4(bus, g)
    bus.run_until(bus.now + 300, stop=lambda: v.failsafe)
    assert v.failsafe and v.battery_pct < 25
    bus.run_until(bus.now + 300, stop=lambda: not v.armed and not v.in_air)
    assert any(e.what == "battery_swapped" for e in v.events)
    assert v.battery_pct == 100.0 and not v.failsafe
    bus.send(g, command(1, ARM, 1))
    assert acks(g, ARM)[-1] == m2.MAV_RESULT_ACCEPTED

    cfg = copter(faults=VehicleFaults(battery_fails_at=20.0), battery_swap_at_home=True)
    bus, v, g = rig(cfg, items=uav_mission([(0, 300), (300, 300)], hold=1.0))
    start_px4(bus, g)
    bus.run_until(200, stop=lambda: not v.armed and v.now > 21)
    assert not any(e.what == "battery_swapped" for e in v.events)
    bus.send(g, command(1, ARM, 1))
    assert acks(g, ARM)[-1] == m2.MAV_RESULT_DENIED


def test_vehicle_that_dies_goes_silent_for_good():
    """faults.dies_at: nothing at all is sent after the time of death (no heartbeat, no
    acks), next_timer() is None and the vehicle stops where it was."""
    cfg = copter(faults=VehicleFaults(dies_at=15.0))
    bus, v, g = rig(cfg, items=uav_mission([(0, 300)], hold=1.0))
    start_px4(bus, g)
    bus.run_until(15.0 - 1e-9)
    v.advance(15.0 - 1e-9)
    where = v.pos
    bus.run_until(60)
    assert v.dead and v.next_timer() is None
    assert all(t < 15.0 for t, _ in g.log)
    bus.send(g, command(1, RTL))
    assert all(t < 15.0 for t, _ in g.log)
    assert v.pos == pytest.approx(where, abs=0.5)


def test_silent_period_drops_traffic_both_ways_but_the_vehicle_keeps_flying():
    """faults.silent_from/until: no messages in the window, commands then are ignored,
    telemetry resumes afterwards and shows the vehicle moved on."""
    cfg = copter(faults=VehicleFaults(silent_from=10.0, silent_until=20.0))
    bus, v, g = rig(cfg, items=uav_mission([(0, 300)], hold=1.0))
    start_px4(bus, g)
    bus.run_until(12)
    bus.send(g, command(1, RTL))
    assert acks(g, RTL) == []
    bus.run_until(25)
    assert not [t for t, _ in g.log if 10.0 <= t < 20.0]
    before = [m for t, m in of_type(g, "GLOBAL_POSITION_INT") if t < 10.0][-1]
    after = [m for t, m in of_type(g, "GLOBAL_POSITION_INT") if t >= 20.0][0]
    assert after.lat > before.lat  # flew north meanwhile
    assert v.mode.value == "mission"


def test_commands_acks_per_flavour():
    """Unsupported commands get UNSUPPORTED; takeoff (PX4 NaN -> default altitude, AMSL
    param7; ArduPilot relative); disarm in the air DENIED; rover takeoff UNSUPPORTED;
    SET_MODE message acked as DO_SET_MODE (PX4) or command 11 (ArduPilot)."""
    bus, v, g = rig(copter())
    bus.send(g, command(1, 31337))
    bus.send(g, command(1, TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan))
    assert acks(g, 31337) == [m2.MAV_RESULT_UNSUPPORTED]
    assert acks(g, TAKEOFF) == [m2.MAV_RESULT_DENIED]  # disarmed
    bus.send(g, command(1, ARM, 1))
    bus.send(g, command(1, TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan))
    bus.run_until(5)
    assert v.pos[2] == pytest.approx(2.5) and v.in_air
    bus.send(g, command(1, ARM, 0))
    assert acks(g, ARM)[-1] == m2.MAV_RESULT_DENIED
    bus.send(g, m2.MAVLink_set_mode_message(1, 1, (4 << 16) | (6 << 24)))  # AUTO.LAND
    assert [m for _, m in of_type(g, "COMMAND_ACK")][-1].command == SET_MODE
    bus.run_until(10)
    assert not v.in_air and not v.armed

    bus2, v2, g2 = rig(copter(flavor="ardupilot"))
    bus2.send(g2, command(1, ARM, 1))
    bus2.send(g2, command(1, TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0))
    bus2.run_until(5)
    assert v2.pos[2] == pytest.approx(10.0)
    bus2.send(g2, m2.MAVLink_set_mode_message(1, 1, 9))  # LAND
    ack = [m for _, m in of_type(g2, "COMMAND_ACK")][-1]
    assert (ack.command, ack.result) == (11, 0)
    bus2.send(g2, m2.MAVLink_set_mode_message(1, 1, 99))
    assert [m for _, m in of_type(g2, "COMMAND_ACK")][-1].result == m2.MAV_RESULT_FAILED

    bus3, v3, g3 = rig(rover())
    bus3.send(g3, command(3, ARM, 1))
    bus3.send(g3, command(3, TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0))
    assert acks(g3, TAKEOFF) == [m2.MAV_RESULT_UNSUPPORTED]


def test_telemetry_rates_and_heartbeat_fields():
    """Over 10 s of sim time: HEARTBEAT at 1 Hz (type 2, autopilot 12, armed flag, custom
    mode), GLOBAL_POSITION_INT at 10 Hz, SYS_STATUS and MISSION_CURRENT at 1 Hz."""
    bus, v, g = rig(copter())
    bus.run_until(9.999)
    counts = {t: len(of_type(g, t)) for t in
              ("HEARTBEAT", "GLOBAL_POSITION_INT", "SYS_STATUS", "MISSION_CURRENT")}
    assert counts == {"HEARTBEAT": 10, "GLOBAL_POSITION_INT": 100, "SYS_STATUS": 10,
                      "MISSION_CURRENT": 10}
    hb = of_type(g, "HEARTBEAT")[-1][1]
    assert (hb.type, hb.autopilot, hb.base_mode & 128) == (2, 12, 0)
    bus.send(g, command(1, ARM, 1))
    bus.run_until(11)
    assert of_type(g, "HEARTBEAT")[-1][1].base_mode & m2.MAV_MODE_FLAG_SAFETY_ARMED


@pytest.mark.parametrize("flavor", [PX4Flavor(), ArduPilotFlavor()])
def test_upload_through_the_composed_mission_server_in_link_time(flavor):
    """fleet_link's MissionUpload machine uploads to the vehicle over the bus; with
    link_time_scale=100 the vehicle's protocol timers are in link seconds (a PX4
    re-request after 0.25 link s = 25 sim s)."""
    cfg = copter(flavor=flavor.name, link_time_scale=100.0)
    bus, v, g = rig(cfg)
    items = flavor.prepare_upload(uav_mission([(0, 50), (50, 50)]), HOME)
    up = MissionUpload(1, 1, items)
    unode = bus.add(up, 255, 190)
    up.start(bus.now)
    bus._pump(unode)
    bus.run_until(60, stop=lambda: up.done)
    assert up.result.ok, up.result
    assert missions_equal(items, v.server.items())
    # a second upload that stalls after the count: the vehicle's re-request is due in link time
    stalled = bus.add(Ground(), 254, 190)
    bus.send(stalled, m2.MAVLink_mission_count_message(1, 1, 3, 0))
    due = v.server.next_timer()
    assert due is not None
    assert v.next_timer() <= due * 100.0 + 1e-9
    assert due * 100.0 - bus.now * 1.0 == pytest.approx(flavor.rerequest_period * 100.0, rel=1e-6)


def test_sensing_waypoints_return_readings_with_the_world_noise():
    """A UAV at a sensing waypoint sends a HZFLEET reading: site found by position, round 1,
    per-seq visit 0, value = the world's (site, round, world-visit) draw; a waypoint
    that is no site sends nothing; two passes over one site use world visits 0 and 1."""
    world = small_world()
    twin = small_world()
    pts = [(100, 0), (30, 30), (0, 200), (100, 0)]  # site 0, nowhere, site 1, site 0 again
    items = uav_mission(pts, hold=1.0)
    bus, v, g = rig(copter(), world=world, items=items)
    start_px4(bus, g)
    bus.run_until(400, stop=lambda: v.mission_state == m2.MISSION_STATE_COMPLETE)
    readings = [decode_reading(m) for _, m in g.log if is_reading_message(m)]
    assert [(r.kind, r.seq, r.site_id, r.round, r.visit) for r in readings] == [
        (ReadingKind.HAZARD, 1, 0, 1, 0), (ReadingKind.HAZARD, 3, 1, 1, 0),
        (ReadingKind.HAZARD, 4, 0, 1, 0),
    ]
    expected = [twin.world.sense(0, 1, 0), twin.world.sense(1, 1, 0), twin.world.sense(0, 1, 1)]
    assert [r.value for r in readings] == pytest.approx(expected, rel=1e-6)
    assert {r.mission_id for r in readings} == {v.mission_id} and v.mission_id > 0
    assert [(rec.site, rec.visit) for rec in world.readings] == [(0, 0), (1, 0), (0, 1)]


def test_rover_cleaning_uses_the_tank_and_reports_what_remains():
    """DO_SET_SERVO after a site's waypoint cleans it: min(H, Q_unit, tank) removed in
    visit order, a CLEANING report (1 = hazard remains, 0 = safe) for the waypoint's
    seq; the tank is refilled to capacity at the next mission start."""
    world = small_world(hazard=(60.0, 80.0, 10.0))
    items = rover_mission([(100, 0), (100, 0), (100, 0), (-150, -50)], hold=1.0)
    bus, v, g = rig(rover(tank_capacity=70.0), world=world, items=items)
    bus.send(g, command(3, ARM, 1))
    bus.send(g, command(3, SET_MODE, *AP_ROVER_AUTO))
    bus.run_until(2000, stop=lambda: v.mission_state == m2.MISSION_STATE_COMPLETE)
    removed = [(c.site, c.removed, c.hazard_remains) for c in world.cleanings]
    assert removed == [(0, 25.0, True), (0, 25.0, True), (0, 10.0, False), (2, 10.0, False)]
    reports = [decode_reading(m) for _, m in g.log if is_reading_message(m)]
    assert [(r.kind, r.seq, r.site_id, r.value) for r in reports] == [
        (ReadingKind.CLEANING, 1, 0, 1.0), (ReadingKind.CLEANING, 3, 0, 1.0),
        (ReadingKind.CLEANING, 5, 0, 0.0), (ReadingKind.CLEANING, 7, 2, 0.0),
    ]
    assert v.tank == 0.0
    truth = world.truth()
    assert truth.hazard[0] == 0.0 and truth.resolved[0] and truth.removed_total == 70.0
    bus.send(g, command(3, ARM, 1))
    bus.send(g, command(3, SET_MODE, *AP_ROVER_AUTO))
    assert v.tank == 70.0


def test_two_rovers_cleaning_one_site_apply_in_arrival_order():
    """Two rovers share the world: the nearer one's visit is applied first, the other
    then sees what is left (several rovers at one site, in arrival order)."""
    world = small_world(hazard=(40.0, 80.0, 10.0))
    bus = Bus()
    g = bus.add(Ground(), 255, 190)
    fast = SimVehicle(rover(sysid=3, cruise_speed_mps=4.0, tank_capacity=30.0), world)
    slow = SimVehicle(rover(sysid=4, cruise_speed_mps=1.0, tank_capacity=30.0), world)
    for v in (fast, slow):
        bus.add(v, v.system_id, 1)
        v.server.load(ArduPilotFlavor().prepare_upload(rover_mission([(100, 0)], hold=0.0), HOME))
    for sysid in (4, 3):
        bus.send(g, command(sysid, ARM, 1))
        bus.send(g, command(sysid, SET_MODE, *AP_ROVER_AUTO))
    bus.run_until(400)
    assert [(c.sysid, c.removed) for c in world.cleanings] == [(3, 25.0), (4, 15.0)]
    assert world.truth().removed_by_vehicle == {3: 25.0, 4: 15.0}
    assert world.truth().resolved[0]


def test_mission_set_current_jumps_while_flying():
    """MISSION_SET_CURRENT to a later item during the mission: the vehicle goes there next
    and never reports the skipped item."""
    bus, v, g = rig(copter(), items=uav_mission([(0, 100), (0, 200), (0, 300)], hold=0.0))
    start_px4(bus, g)
    bus.run_until(100, stop=lambda: 1 in reached(g))
    bus.send(g, m2.MAVLink_mission_set_current_message(1, 1, 3))
    bus.run_until(300, stop=lambda: v.mission_state == m2.MISSION_STATE_COMPLETE)
    assert dedup(reached(g)) == [0, 1, 3, 4]


def _texts(gnode) -> list[str]:
    return [m.text if isinstance(m.text, str) else m.text.decode()
            for _, m in of_type(gnode, "STATUSTEXT")]


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_gps_loss_lands_a_copter_where_it_is_and_refuses_what_needs_a_position(flavor):
    """An injected GPS loss mid-mission: the copter lands where it is (not home), says so,
    reports the GPS unhealthy, refuses to arm, take off, start or switch to a position
    mode; once the fix is back it may arm again."""
    items = uav_mission([(0, 300)], hold=1.0)
    bus, v, g = rig(copter(flavor=flavor), items=items)
    refusal = m2.MAV_RESULT_DENIED if flavor == "px4" else m2.MAV_RESULT_FAILED
    bus.send(g, command(1, ARM, 1))
    if flavor == "px4":
        bus.send(g, command(1, SET_MODE, *PX4_MISSION))
    else:
        bus.send(g, command(1, SET_MODE, *AP_COPTER_AUTO))
        bus.send(g, command(1, START))
    bus.run_until(30)
    north = v.pos[1]
    assert v.in_air and 50 < north < 290
    v.lose_gps(bus.now)
    assert not v.gps_ok and v.mode.value == "land"
    bus.run_until(bus.now + 60, stop=lambda: not v.armed)
    assert not v.in_air and v.pos[1] == pytest.approx(north, abs=1.0)  # down where it was
    assert "Failsafe: GPS lost, landing" in _texts(g)
    bus.run_until(bus.now + 2)
    status = of_type(g, "SYS_STATUS")[-1][1]
    assert not status.onboard_control_sensors_health & m2.MAV_SYS_STATUS_SENSOR_GPS
    assert status.onboard_control_sensors_present & m2.MAV_SYS_STATUS_SENSOR_GPS
    bus.send(g, command(1, ARM, 1))
    assert acks(g, ARM)[-1] == refusal and "Arming denied: no GPS fix" in _texts(g)
    bus.send(g, command(1, SET_MODE, *(PX4_MISSION if flavor == "px4" else AP_COPTER_AUTO)))
    assert acks(g, SET_MODE)[-1] == refusal
    bus.send(g, command(1, ARM, 1, 21196))  # forced: armed, but still no position modes
    bus.send(g, command(1, TAKEOFF))
    bus.send(g, command(1, START))
    assert acks(g, TAKEOFF)[-1] == refusal and acks(g, START)[-1] == refusal
    bus.send(g, command(1, ARM, 0))
    v.regain_gps(bus.now)
    bus.run_until(bus.now)  # delivers what the vehicle said
    assert v.gps_ok and "GPS fix regained" in _texts(g)
    bus.send(g, command(1, ARM, 1))
    assert acks(g, ARM)[-1] == m2.MAV_RESULT_ACCEPTED


def test_gps_loss_holds_a_driving_rover_and_its_battery_failsafe_stays_put():
    """An armed rover without a fix stops where it is (HOLD) and stays armed; a battery
    failsafe then cannot take it home either: it stays where it is."""
    bus, v, g = rig(rover(), items=rover_mission([(60, 0)], hold=1.0))
    bus.send(g, command(3, ARM, 1))
    bus.send(g, command(3, SET_MODE, *AP_ROVER_AUTO))
    bus.run_until(10)
    east = v.pos[0]
    assert 5 < east < 55
    v.lose_gps(bus.now)
    bus.run_until(bus.now + 30)
    assert v.mode.value == "hold" and v.armed and v.pos[0] == pytest.approx(east, abs=0.1)
    assert "Failsafe: GPS lost, holding" in _texts(g)
    v.fail_battery(bus.now)
    bus.run_until(bus.now + 30)
    assert v.failsafe and v.mode.value == "hold" and v.pos[0] == pytest.approx(east, abs=0.1)
    assert "Failsafe: battery low, no GPS, holding" in _texts(g)


def test_a_cut_radio_drops_traffic_both_ways_until_restored():
    """cut_radio: nothing is sent or heard while it is cut, the mission flies on;
    cut=False brings the telemetry back."""
    bus, v, g = rig(copter(), items=uav_mission([(0, 300)], hold=1.0))
    start_px4(bus, g)
    bus.run_until(10)
    v.cut_radio(bus.now)
    bus.run_until(12)
    bus.send(g, command(1, RTL))
    bus.run_until(20)
    assert acks(g, RTL) == [] and not [t for t, _ in g.log if 10.0 < t < 20.0]
    v.cut_radio(bus.now, False)
    bus.run_until(25)
    assert of_type(g, "HEARTBEAT")[-1][0] > 20.0 and v.mode.value == "mission"
    assert [e.what for e in v.events if e.what.startswith("radio")] == ["radio_cut",
                                                                        "radio_restored"]
