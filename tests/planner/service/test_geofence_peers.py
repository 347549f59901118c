"""The geofence and rally points the planner uploads, read back by a ground station that is
not hazfleet: MAVSDK downloads them from a simulated vehicle of each firmware and gets
exactly the geometry of the scenario's ``.plan`` (as MAVSDK's own import of that file
reads it, and as its JSON says).

The upload is the planner service's own: the fleet facade's ``UploadGeofence`` of the
geofence the service builds from the scenario (``planner.service.actions.geofence_of``),
over a fleet_link link to the vehicle's UDP socket (OS-chosen ports, loopback).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import pytest_asyncio

from fleet_link.endpoint import LinkConfig
from fleet_link.fleet.commands import UploadGeofence
from fleet_link.fleet.facade import Fleet
from fleet_link.geo import GeoPoint
from fleet_link.link import open_link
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
