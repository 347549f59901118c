"""The asyncio client against MAVSDK 4.1 acting as the vehicle (mission_raw_server, compid 1).

Each MAVSDK vehicle is its own in-process ``Mavsdk`` instance that udpouts to
our ``udpin:127.0.0.1:0`` link; everything is stopped by the fixtures.
"""

import asyncio

import pytest
import pytest_asyncio

from fleet_link.client import FleetClient, VehicleClient, run_machine
from fleet_link.commands import MissionEvent
from fleet_link.errors import VehicleNotFoundError
from fleet_link.link import open_link
from fleet_link.mission import MissionItem, MissionUpload, missions_equal

pytestmark = pytest.mark.asyncio


def _items(n, lat=47.3977, lon=8.5456, alt=20.0):
    return tuple(
        MissionItem.waypoint(i, lat + i * 0.0005, lon + i * 0.0003, alt + i, hold=1.0) for i in range(n)
    )


@pytest_asyncio.fixture
async def link():
    """A started udpin link on an OS-chosen loopback port, closed afterwards."""
    lk = await open_link("udpin:127.0.0.1:0")
    yield lk
    await lk.close()


def _plan_items(plan):
    return [
        (it.seq, it.frame, it.command, it.x, it.y, it.z, it.param1) for it in plan.mission_items
    ]


async def test_upload_download_compare(link, mavsdk_vehicles):
    """Upload reaches MAVSDK item for item; download-compare verifies it; generic autopilot OK."""
    veh = await mavsdk_vehicles(7, link.local_address[1])
    client = VehicleClient(link, 7)
    try:
        info = await client.connect(5.0)
        assert (info.mav_type, info.autopilot) == (0, 0)  # MAVSDK reports generic
        items = _items(6)
        result = await client.upload_and_verify(items)
        assert result.ok, result.error
        assert result.upload.ack == 0 and missions_equal(items, result.download.items)
        await veh.wait_for(lambda: len(veh.incoming) == 1)
        assert _plan_items(veh.incoming[0]) == [
            (it.seq, it.frame, it.command, it.x, it.y, it.z, it.param1) for it in items
        ]
    finally:
        client.close()
    assert link.subscription_count == 0


async def test_clear_then_download_empty(link, mavsdk_vehicles):
    """clear_mission is ACKed, MAVSDK sees MISSION_CLEAR_ALL, and a download is then empty."""
    veh = await mavsdk_vehicles(8, link.local_address[1])
    client = VehicleClient(link, 8)
    try:
        await client.connect(5.0)
        assert (await client.upload_mission(_items(3))).ok
        cleared = await client.clear_mission()
        assert cleared.ok and cleared.ack == 0
        await veh.wait_for(lambda: len(veh.clears) == 1)
        down = await client.download_mission()
        assert down.ok and down.items == ()
    finally:
        client.close()


async def test_start_mission_and_progress(link, mavsdk_vehicles):
    """start_mission arms and switches to Mission mode; progress events are de-duplicated."""
    veh = await mavsdk_vehicles(9, link.local_address[1])
    client = VehicleClient(link, 9)
    events = []
    client.add_listener(lambda e: events.append(e) if isinstance(e, MissionEvent) else None)
    try:
        await client.connect(5.0)
        assert (await client.upload_mission(_items(3))).ok
        started = await client.start_mission()
        assert started.ok, started.error
        assert [name for name, _ in started.steps] == ["arm", "MAV_CMD_DO_SET_MODE"]
        await veh.wait_for(lambda: veh.modes and veh.arms)
        assert int(veh.modes[-1]) == 4  # MAVSDK FlightMode.MISSION
        await veh.complete_current_item()
        await veh.wait_for(lambda: any(e.kind == "reached" for e in events), timeout=3.0)
        await veh.wait_for(lambda: client.progress.current == 1, timeout=3.0)
        reached = [e.seq for e in events if e.kind == "reached"]
        assert reached == [0]
        # the heartbeat now says armed, custom mode AUTO.MISSION (PX4 encoding)
        await veh.wait_for(lambda: client.info.armed and client.info.custom_mode == (4 << 16 | 4 << 24))
    finally:
        client.close()


async def test_several_vehicles_behind_one_socket_get_only_their_own(link, mavsdk_vehicles):
    """Three MAVSDK vehicles on one socket: upload_many gives each exactly its own mission."""
    port = link.local_address[1]
    vehicles = {s: await mavsdk_vehicles(s, port) for s in (11, 12, 13)}
    missions = {s: _items(3 + i, lat=40.0 + s) for i, s in enumerate(vehicles)}
    fleet = FleetClient(link, max_concurrency=2)
    try:
        results = await fleet.upload_many(missions, verify=True, connect_timeout=5.0)
        assert all(r.ok for r in results.values()), results
        for s, veh in vehicles.items():
            await veh.wait_for(lambda v=veh: len(v.incoming) >= 1)
            await asyncio.sleep(0.05)
            assert len(veh.incoming) == 1, f"vehicle {s} got {len(veh.incoming)} missions"
            got = _plan_items(veh.incoming[0])
            assert got == [(it.seq, it.frame, it.command, it.x, it.y, it.z, it.param1) for it in missions[s]]
        assert len(link.registry.vehicles()) == 3
    finally:
        fleet.close()
    assert link.subscription_count == 0


async def test_absent_vehicle_times_out_and_cancel_cleans_up(link, mavsdk_vehicles):
    """No heartbeat -> VehicleNotFoundError; a cancelled upload leaves no subscription or timer."""
    client = VehicleClient(link, 42)
    with pytest.raises(VehicleNotFoundError):
        await client.connect(0.2)
    client.close()
    veh = await mavsdk_vehicles(14, link.local_address[1])
    probe = VehicleClient(link, 14)
    await probe.connect(5.0)
    probe.close()
    base = link.subscription_count
    # drive an upload machine against a component that never answers (compid 99)
    task = asyncio.create_task(run_machine(link, 14, MissionUpload(14, 99, _items(2))))
    await asyncio.sleep(0.1)
    assert link.subscription_count == base + 1
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert link.subscription_count == base
    assert veh.incoming == []
