"""MAVSDK 4.1 as the ground station against simulated PX4 and ArduPilot vehicles on UDP.

MAVSDK udpouts to the vehicle's socket (127.0.0.1, OS-chosen port), uploads with
``mission_raw``, downloads the items back, arms (``action``), starts the mission
(``mission_raw.start_mission``: PX4 mode switch; ArduPilot AUTO + MISSION_START),
and watches MISSION_ITEM_REACHED with ``mavlink_direct`` (independent of our
code). The fleet runs at 50x so each flight takes about a second.
"""

import asyncio
import contextlib
import json
import math

import pytest
import pytest_asyncio

from fleet_link.firmware import ArduPilotFlavor, PX4Flavor
from fleet_link.mission.items import MissionItem, missions_equal
from sitl_sim.fleet import FleetOptions, SimFleet
from tests.sitl_sim.helpers import HOME, rover_mission, scenario, uav_mission

pytestmark = pytest.mark.asyncio


@pytest_asyncio.fixture
async def ground():
    """Factory ``await make(port)`` -> (system, plugins dict); everything destroyed after."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    made = []

    async def make(port):
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        made.append((sdk, []))
        await sdk.add_any_connection(f"udpout://127.0.0.1:{port}")
        system = await sdk.first_autopilot(5.0)
        assert system is not None, "MAVSDK saw no autopilot"
        plugins = {"mission": MissionRawAsync(system), "action": ActionAsync(system),
                   "direct": MavlinkDirectAsync(system), "telemetry": TelemetryAsync(system)}
        made[-1][1].extend(plugins.values())
        return system, plugins

    yield make
    for sdk, plugins in made:
        for plugin in plugins:
            plugin.destroy()
        sdk.destroy()


def _raw(items):
    from mavsdk.plugins.mission_raw import MissionItem as RawItem

    return [RawItem(it.seq, it.frame, it.command, int(it.seq == 0), it.autocontinue, it.param1,
                    it.param2, it.param3, it.param4, it.x, it.y, it.z, 0) for it in items]


def _ours(raw):
    return tuple(MissionItem(seq=r.seq, frame=r.frame, command=r.command, current=r.current,
                             autocontinue=r.autocontinue, param1=r.param1, param2=r.param2,
                             param3=r.param3, param4=r.param4, x=r.x, y=r.y, z=r.z)
                 for r in raw)


@pytest.mark.parametrize("flavor,kind", [("px4", "uav"), ("ardupilot", "uav"),
                                         ("ardupilot", "ugv")])
async def test_mavsdk_uploads_downloads_flies_and_sees_every_item_reached(ground, flavor, kind):
    """Upload, download-compare, arm, start; every NAV item's MISSION_ITEM_REACHED arrives
    in order (PX4 repeats collapse), the mission finishes and the vehicle is back home,
    landed and disarmed."""
    sc = scenario("[fleet]\nuavs = 1\nugvs = 1\n")
    async with SimFleet(sc, FleetOptions(flavor=flavor, speedup=50.0)) as fleet:
        sysid = 1 if kind == "uav" else 2
        vehicle = fleet.vehicles[sysid]
        system, p = await ground(fleet.address(sysid)[1])
        assert await system.get_system_id() == sysid
        fl = PX4Flavor() if flavor == "px4" else ArduPilotFlavor()
        user = (uav_mission([(0, 60), (60, 60), (60, 0)], hold=1.0) if kind == "uav"
                else rover_mission([(15, 0), (15, 15)], hold=1.0))
        shaped = fl.prepare_upload(user, HOME)
        nav = [it.seq for it in shaped if it.command < 95 and not (fl.seq0_is_home and it.seq == 0)]

        reached = []

        async def watch():
            async for msg in p["direct"].subscribe_message("MISSION_ITEM_REACHED"):
                reached.append(json.loads(msg.fields_json)["seq"])

        watcher = asyncio.create_task(watch())
        try:
            await p["mission"].upload_mission(_raw(shaped))
            down = await p["mission"].download_mission()
            assert missions_equal(shaped, _ours(down))
            assert missions_equal(user, fl.strip_download(_ours(down)))
            await p["action"].arm()
            await p["mission"].start_mission()
            for _ in range(400):
                if await p["mission"].is_mission_finished() and not vehicle.armed:
                    break
                await asyncio.sleep(0.02)
            await asyncio.sleep(0.2)  # the last repeats
        finally:
            watcher.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await watcher
        collapsed = [s for i, s in enumerate(reached) if i == 0 or reached[i - 1] != s]
        assert collapsed == nav
        if flavor == "px4":
            assert all(reached.count(s) == 3 for s in nav)
        else:
            assert reached == nav
        assert await p["mission"].is_mission_finished()
        position = await p["telemetry"].position()
        assert math.isclose(position.latitude_deg, HOME[0], abs_tol=2e-7)
        assert math.isclose(position.longitude_deg, HOME[1], abs_tol=2e-7)
        assert abs(position.relative_altitude_m) < 0.01
        assert not await p["telemetry"].armed()
