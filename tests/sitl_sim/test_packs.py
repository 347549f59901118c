"""A scenario's packs in the simulated vehicles (hazmodel/battery.py): they drain only at
work, exactly as the model costs a sortie; BATTERY_STATUS and GPS_RAW_INT; the no-fix
fault; the world's swap command (the field team). Lockstep, no sockets."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as m2

from hazmodel.battery import PackModel, reported_pct
from sitl_sim.config import VehicleFaults
from sitl_sim.truth import SWAP_COMMAND, WorldComponent
from sitl_sim.vehicle import SimVehicle
from tests.sitl_sim.bus import Bus, Ground, of_type
from tests.sitl_sim.helpers import command, copter, rover, rover_mission, small_world, uav_mission
from tests.sitl_sim.test_vehicle import ARM, acks, rig, start_px4

PACK = dict(battery_endurance_s=240.0, battery_work_only=True, battery_failsafe_pct=10.0)


def test_a_sortie_drains_the_pack_as_the_model_costs_it():
    """Climb to 20 m, three legs and back, 5 s at each of two sites, descent: the pack
    left is 100 % less the model's cost of that sortie; idle on the ground (before the
    start, armed, and after landing) draws nothing."""
    points = [(0, 300), (300, 300)]
    bus, v, g = rig(copter(**PACK), items=uav_mission(points, alt=20.0, hold=5.0))
    bus.run_until(30)
    assert v.battery_pct == 100.0
    bus.send(g, command(1, ARM, 1))  # armed, still in HOLD on the ground
    bus.run_until(bus.now + 40)
    assert v.battery_pct == 100.0
    bus.send(g, command(1, 176, 1, 4, 4))  # AUTO.MISSION
    bus.run_until(bus.now + 400, stop=lambda: v.mission_state == m2.MISSION_STATE_COMPLETE)
    model = PackModel("uav", 240.0, 10.0, 5.0, 20.0 / 3.0 + 20.0 / 1.5, 20.0)
    km = (300 + 300 + math.hypot(300, 300)) / 1000.0
    # (the waypoints travel in 1e-7 degrees: the legs flown differ by millimetres)
    assert v.battery_pct == pytest.approx(100.0 - model.sortie_pct(km, 2), abs=1e-3)
    left = v.battery_pct
    bus.run_until(bus.now + 60)
    assert v.battery_pct == left
    status = of_type(g, "BATTERY_STATUS")[-1][1]
    assert status.battery_remaining == reported_pct(left)
    assert status.time_remaining == int(left / 100 * 240.0)  # PX4 estimates it
    assert status.charge_state == m2.MAV_BATTERY_CHARGE_STATE_OK
    # the landing's status came before the mission's end was said
    t_land = next(t for t, m in of_type(g, "BATTERY_STATUS") if m.battery_remaining == reported_pct(left))
    t_done = next(t for t, m in of_type(g, "MISSION_CURRENT")
                  if m.mission_state == m2.MISSION_STATE_COMPLETE)
    assert t_land <= t_done


def test_a_rover_draws_while_moving_and_holding_at_a_site():
    bus, v, g = rig(rover(**PACK), items=rover_mission([(100, 0)], hold=10.0),
                    world=small_world())
    bus.send(g, command(3, ARM, 1))
    bus.send(g, command(3, 176, 1, 10, 0))  # ArduRover AUTO: starts at once
    bus.run_until(600, stop=lambda: v.mission_state == m2.MISSION_STATE_COMPLETE)
    speed = v.config.cruise_speed_mps
    assert v.battery_pct == pytest.approx(100.0 - 100.0 * (200.0 / speed + 10.0) / 240.0,
                                          abs=1e-3)  # the waypoint in 1e-7 degrees
    assert of_type(g, "BATTERY_STATUS")[-1][1].time_remaining == 0  # ArduPilot: unknown


def test_gps_fix_and_the_pre_arm_check_and_the_no_fix_fault():
    bus, v, g = rig(copter())
    bus.run_until(3)
    gps = of_type(g, "GPS_RAW_INT")[-1][1]
    status = of_type(g, "SYS_STATUS")[-1][1]
    prearm = m2.MAV_SYS_STATUS_PREARM_CHECK
    assert gps.fix_type == 3 and status.onboard_control_sensors_health & prearm
    bus, v, g = rig(copter(faults=VehicleFaults(no_gps_fix=True)))
    bus.run_until(3)
    gps = of_type(g, "GPS_RAW_INT")[-1][1]
    status = of_type(g, "SYS_STATUS")[-1][1]
    assert gps.fix_type == 1 and status.onboard_control_sensors_present & prearm
    assert not status.onboard_control_sensors_health & prearm
    bus.send(g, command(1, ARM, 1))
    assert acks(g, ARM)[-1] == m2.MAV_RESULT_DENIED


def test_a_low_pack_fault_starts_the_vehicle_on_it():
    bus, v, g = rig(copter(faults=VehicleFaults(pack_pct=40.0)))
    bus.run_until(2)
    assert of_type(g, "BATTERY_STATUS")[-1][1].battery_remaining == 40


def test_the_failsafe_trips_at_its_level_and_says_critical():
    bus, v, g = rig(copter(**{**PACK, "battery_endurance_s": 60.0}),
                    items=uav_mission([(0, 2000)], hold=0.0))
    start_px4(bus, g)
    bus.run_until(200, stop=lambda: v.failsafe)
    assert v.battery_pct == pytest.approx(10.0, abs=1e-6)
    assert of_type(g, "BATTERY_STATUS")[-1][1].charge_state == m2.MAV_BATTERY_CHARGE_STATE_CRITICAL


def test_the_world_swaps_a_pack_at_home_after_the_swap_time():
    """MAV_CMD_USER_2 to the world: a vehicle disarmed at home gets a fresh pack the swap
    time later (said at once in BATTERY_STATUS); one in the air is refused; repeats of a
    swap under way change nothing."""
    bus = Bus()
    v = SimVehicle(copter(**{**PACK, "faults": VehicleFaults(pack_pct=30.0)}), None)
    comp = WorldComponent(small_world())
    comp.swap = lambda sysid, now: v.swap_pack(now, 120.0) if sysid == 1 else False
    bus.add(v, 1, 1)
    bus.add(comp, 250, 1)
    g = bus.add(Ground(), 255, 190)
    bus.run_until(5)
    bus.send(g, command(250, SWAP_COMMAND, 1))
    t0 = bus.now
    bus.run_until(t0 + 60)
    bus.send(g, command(250, SWAP_COMMAND, 1))  # a repeat
    bus.send(g, command(250, SWAP_COMMAND, 9))  # no such vehicle
    assert acks(g, SWAP_COMMAND) == [m2.MAV_RESULT_ACCEPTED, m2.MAV_RESULT_ACCEPTED,
                                      m2.MAV_RESULT_DENIED]
    assert v.battery_pct == 30.0
    bus.run_until(t0 + 121)
    assert v.battery_pct == 100.0
    fresh = [t for t, m in of_type(g, "BATTERY_STATUS") if m.battery_remaining == 100]
    assert fresh and fresh[0] == pytest.approx(t0 + 120.0, abs=1e-6)
