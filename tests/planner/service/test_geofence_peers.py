"""The geofence and rally points the planner uploads, read back by a ground station that is
not hazfleet: MAVSDK downloads them from a simulated vehicle of each firmware and gets
exactly the geometry of the scenario's ``.plan`` (as MAVSDK's own import of that file
reads it, and as its JSON says).

The upload is the planner service's own: the fleet facade's ``UploadGeofence`` of the
geofence the service builds from the scenario (``planner.service.actions.geofence_of``),
over a fleet_link link to the vehicle's UDP socket (OS-chosen ports, loopback).
"""

from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import pytest_asyncio

from fleet_link.endpoint import LinkConfig
from fleet_link.fleet.commands import UploadGeofence
from fleet_link.fleet.facade import Fleet
from fleet_link.fleet.fence import fence_items, rally_items
from fleet_link.geo import GeoPoint
from fleet_link.link import open_link
from fleet_link.mission.items import missions_equal
from hazmodel.scenario import load_scenario
from planner.service.actions import geofence_of
from sitl_sim.fleet import FleetOptions, SimFleet
from tests.waiting import wait_until_async

pytestmark = pytest.mark.asyncio

EXAMPLE = Path(__file__).resolve().parents[3] / "missions" / "examples"
PLAN = EXAMPLE / "plant_area.plan"


@pytest_asyncio.fixture
async def mavsdk_ground():
    """``await make(port)`` -> MAVSDK's mission_raw plugin for the autopilot on ``port``."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync

    made = []

    async def make(port):
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        made.append([sdk])
        await sdk.add_any_connection(f"udpout://127.0.0.1:{port}")
        system = await sdk.first_autopilot(10.0)
        assert system is not None, "MAVSDK saw no autopilot"
        plugin = MissionRawAsync(system)
        made[-1].append(plugin)
        return plugin

    yield make
    for sdk, *plugins in made:
        for plugin in plugins:
            plugin.destroy()
        sdk.destroy()


def _geometry(items):
    """(command, lat e7, lon e7, param1 as float32) of fence items, in order."""
    return [(i.command, i.x, i.y, float(np.float32(i.param1))) for i in items]


def _rally(items):
    return [(i.command, i.x, i.y, float(np.float32(i.z))) for i in items]


@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
async def test_mavsdk_downloads_the_plans_fence_and_rally_points_after_the_planners_upload(
        mavsdk_ground, flavor):
    scenario = load_scenario(EXAMPLE / "plant.toml").with_overrides(fleet={"uavs": 1,
                                                                          "ugvs": 1})
    home = GeoPoint(scenario.home.lat, scenario.home.lon, scenario.home.alt)
    async with SimFleet(scenario, FleetOptions(flavor=flavor, speedup=20.0)) as sim:
        for sysid in (1, 2):  # a copter and a rover
            link = await open_link(f"udpout:127.0.0.1:{sim.address(sysid)[1]}", LinkConfig())
            try:
                fleet = Fleet([link], home=home, sites={})
                await wait_until_async(
                    lambda f=fleet, s=sysid: any(v.sysid == s for v in f.vehicles()),
                    30.0, f"vehicle {sysid}'s heartbeat")
                fleet.adopt([(sysid, "uav" if sysid == 1 else "ugv")], lambda _e: None)
                result = await fleet.execute(UploadGeofence(
                    sysid, geofence_of(scenario.area.fence)))
                fleet.close()
            finally:
                await link.close()
            assert result.ok, result.error
            assert (result.fence_items, result.rally_items) == (10, 2)

            mission = await mavsdk_ground(sim.address(sysid)[1])
            fence = await mission.download_geofence()
            rally = await mission.download_rallypoints()
            imported = await mission.import_qgroundcontrol_mission(str(PLAN))
            assert _geometry(fence) == _geometry(imported.geofence_items)
            assert _rally(rally) == _rally(imported.rally_items)

            # and the JSON itself: every vertex, the circle and its radius, the rally points
            plan = json.loads(PLAN.read_text())["geoFence"]
            want = [(5001 if p["inclusion"] else 5002, round(v[0] * 1e7), round(v[1] * 1e7),
                     float(len(p["polygon"]))) for p in plan["polygons"] for v in p["polygon"]]
            want += [(5003 if c["inclusion"] else 5004, round(c["circle"]["center"][0] * 1e7),
                      round(c["circle"]["center"][1] * 1e7), float(c["circle"]["radius"]))
                     for c in plan["circles"]]
            assert _geometry(fence) == want
            points = json.loads(PLAN.read_text())["rallyPoints"]["points"]
            assert [(r.x, r.y) for r in rally] == [(round(p[0] * 1e7), round(p[1] * 1e7))
                                                  for p in points]
            assert all(math.isclose(r.z, p[2]) for r, p in zip(rally, points, strict=True))


def _clear_fence_with_pymavlink(port: int) -> int:
    """Another ground station (pymavlink) clears vehicle 1's FENCE mission; the ACK type."""
    from pymavlink import mavutil

    gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=254,
                                     source_component=190, dialect="common")
    try:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
            gcs.mav.mission_clear_all_send(1, 1, 1)  # mission_type FENCE
            ack = gcs.recv_match(type="MISSION_ACK", blocking=True, timeout=1.0)
            if ack is not None and ack.mission_type == 1:
                return int(ack.type)
        raise AssertionError("no MISSION_ACK to MISSION_CLEAR_ALL")
    finally:
        gcs.close()


async def test_a_check_finds_the_fence_held_and_mends_one_another_station_cleared():
    """What a resumed mission asks (``check_first``): a vehicle that still holds its fence
    and rally points is left alone; one whose fence another ground station cleared gets it
    again, and holds exactly the plan's items afterwards."""
    scenario = load_scenario(EXAMPLE / "plant.toml").with_overrides(fleet={"uavs": 1,
                                                                          "ugvs": 1})
    home = GeoPoint(scenario.home.lat, scenario.home.lon, scenario.home.alt)
    geofence = geofence_of(scenario.area.fence)
    async with SimFleet(scenario, FleetOptions(speedup=20.0)) as sim:
        port = sim.address(1)[1]
        link = await open_link(f"udpout:127.0.0.1:{port}", LinkConfig())
        try:
            fleet = Fleet([link], home=home, sites={})
            await wait_until_async(lambda: any(v.sysid == 1 for v in fleet.vehicles()),
                                   30.0, "vehicle 1's heartbeat")
            fleet.adopt([(1, "uav")], lambda _e: None)
            first = await fleet.execute(UploadGeofence(1, geofence))
            held = await fleet.execute(UploadGeofence(1, geofence, check_first=True))
            vehicle = sim.vehicles[1]
            assert first.ok and first.uploaded and vehicle.fence.active
            assert held.ok and not held.uploaded, held

            assert await asyncio.to_thread(_clear_fence_with_pymavlink, port) == 0  # ACCEPTED
            await wait_until_async(lambda: not vehicle.fence.active, 10.0, "fence cleared")
            mended = await fleet.execute(UploadGeofence(1, geofence, check_first=True))
            fleet.close()
        finally:
            await link.close()
    assert mended.ok and mended.uploaded and (mended.fence_items, mended.rally_items) == (10, 2)
    assert vehicle.fence.active
    assert missions_equal(tuple(fence_items(geofence)), tuple(vehicle.server.items(1)))
    assert missions_equal(tuple(rally_items(geofence)), tuple(vehicle.server.items(2)))


async def test_mavsdk_imports_the_exported_plan_as_the_original(mavsdk_ground, tmp_path):
    """``hazfleet area export`` writes a .plan a ground station reads: MAVSDK's own
    QGroundControl import gives the same fence and rally items as the original's."""
    out = tmp_path / "exported.plan"
    proc = subprocess.run([sys.executable, "-m", "planner.cli", "area", "export",
                           str(EXAMPLE / "plant.toml"), "--plan", str(out)],
                          capture_output=True, text=True, cwd=EXAMPLE.parents[1], timeout=120)
    assert proc.returncode == 0, proc.stderr
    scenario = load_scenario(EXAMPLE / "plant.toml").with_overrides(fleet={"uavs": 1,
                                                                          "ugvs": 1})
    async with SimFleet(scenario, FleetOptions(speedup=20.0)) as sim:
        mission = await mavsdk_ground(sim.address(1)[1])
        original = await mission.import_qgroundcontrol_mission(str(PLAN))
        exported = await mission.import_qgroundcontrol_mission(str(out))
    assert len(exported.geofence_items) == 10 and len(exported.rally_items) == 2
    assert _geometry(exported.geofence_items) == _geometry(original.geofence_items)
    assert _rally(exported.rally_items) == _rally(original.rally_items)
