"""Testing a ground station against the sitl_fleet fixture: plain pytest and pytest-asyncio.

The example of docs/sitl.md ("In your tests"), word for word. It needs only pytest,
pytest-asyncio, MAVSDK, pymavlink and hazfleet installed: tests/sitl_sim/test_plugin.py
runs this file in a project of its own, outside this repository.
"""

import socket

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.plugins.mission_raw import MissionItem
from pymavlink.dialects.v20 import common as mavlink2


def test_a_command_arms_the_rover(sitl_fleet):
    """Plain pytest: a COMMAND_LONG over a UDP socket, the vehicle's own state checked."""
    fleet = sitl_fleet(uavs=1, ugvs=1)
    rover = fleet.vehicle("ugv1")  # sysid 2, ArduPilot by default
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    arm = mav.command_long_encode(rover.sysid, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as ground:
        ground.sendto(arm.pack(mav), rover.address)
        fleet.wait_for(lambda: rover.armed, timeout=30)
    assert rover.mode == "MANUAL" and not fleet.vehicle("uav1").armed


def item(seq, command, lat=0.0, lon=0.0, alt=0.0, frame=6):
    """A MISSION_ITEM_INT: lat/lon in degrees (sent as 1e7 integers), alt above home."""
    return MissionItem(seq, frame, command, int(seq == 0), 1, 0.0, 0.0, 0.0, 0.0,
                       round(lat * 1e7), round(lon * 1e7), alt, 0)


@pytest.mark.asyncio
@pytest.mark.timeout(120)
@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
async def test_mavsdk_flies_a_mission_to_the_end(sitl_fleet, flavor):
    """pytest-asyncio: MAVSDK uploads, arms and starts; every item is reached, in order."""
    fleet = sitl_fleet(uavs=1, uav_flavor=flavor, speedup=20.0)
    uav = fleet.vehicles[0]
    lat, lon, _ = uav.position()
    mission = [item(0, 22, lat, lon, 20.0),  # take off to 20 m
               item(1, 16, lat + 0.0009, lon, 20.0),  # 100 m north
               item(2, 16, lat + 0.0009, lon + 0.0013, 20.0),  # then 100 m east
               item(3, 20, frame=2)]  # return to launch
    if flavor == "ardupilot":  # ArduPilot's seq 0 is its home: send a placeholder there
        mission = [item(0, 16, lat, lon, frame=0)] + [
            item(it.seq + 1, it.command, it.x / 1e7, it.y / 1e7, it.z, it.frame)
            for it in mission]
    first = 1 if flavor == "ardupilot" else 0
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    plugins = []
    try:
        await sdk.add_any_connection(uav.mavsdk_url)
        system = await sdk.first_autopilot(10.0)
        assert system is not None and await system.get_system_id() == uav.sysid
        mission_raw, action = MissionRawAsync(system), ActionAsync(system)
        plugins += [mission_raw, action]
        await mission_raw.upload_mission(mission)
        assert [i[:3] for i in uav.mission_items()] == [(i.seq, i.frame, i.command)
                                                        for i in mission]
        await action.arm()
        await mission_raw.start_mission()
        await fleet.wait_for_async(
            lambda: uav.reached() == list(range(first, len(mission))) and not uav.armed,
            timeout=60)
        assert await mission_raw.is_mission_finished()
    finally:
        for plugin in plugins:
            plugin.destroy()
        sdk.destroy()
    assert not uav.in_air and uav.battery_pct > 20
