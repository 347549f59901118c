"""The asyncio client against MAVSDK 4.1 acting as the vehicle (mission_raw_server, compid 1).

Each MAVSDK vehicle is its own in-process ``Mavsdk`` instance that udpouts to
our ``udpin:127.0.0.1:0`` link; everything is stopped by the fixtures. The last
tests run the same client against helper-1's PX4/ArduPilot vehicle models
behind a UDP shim (conftest.UdpVehicle) for firmware-specific behaviour.
"""

import asyncio

import pytest
import pytest_asyncio
from pymavlink.dialects.v20 import common as m2

from fleet_link.client import ClientConfig, VehicleClient
from fleet_link.commands import MissionEvent
from fleet_link.driver import attach_reading_collector, run_machine
from fleet_link.errors import RouteError, VehicleNotFoundError
from fleet_link.firmware import ArduPilotFlavor, PX4Flavor, VehicleKind
from fleet_link.fleet_client import FleetClient
from fleet_link.geo import GeoPoint, sites_from_local_km
from fleet_link.link import open_link
from fleet_link.mission import MissionItem, MissionUpload, Timeouts, missions_equal
from fleet_link.readings import Reading, ReadingCollector, ReadingKind, encode_reading
from fleet_link.routes import route_to_mission
from fleet_link.telemetry import Battery, Position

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


# --- the same client against helper-1's vehicle models on UDP (conftest.UdpVehicle) ---


async def test_ardupilot_rover_verify_strips_home_and_modes(link, udp_vehicles):
    """ArduPilot rover: upload_and_verify compares without the home item; AUTO is mode 10."""
    veh = await udp_vehicles(21, ArduPilotFlavor(), link.local_address, mav_type=10)
    client = VehicleClient(link, 21)
    try:
        await client.connect(3.0)
        assert client.kind is VehicleKind.ROVER and client.flavor.name == "ardupilot"
        res = await client.upload_and_verify(_items(4), home=(47.0, 8.0, 400.0))
        assert res.ok, res.error
        stored = veh.server.items()
        assert len(stored) == 5 and stored[0].frame == 0  # home placeholder at seq 0
        assert (await client.set_mode_auto()).ok
        assert (veh.commands[-1].command, veh.commands[-1].param2) == (176, 10.0)
        started = await client.start_mission()  # rover: arm, then AUTO starts it
        assert started.ok and [n for n, _ in started.steps] == ["arm", "MAV_CMD_DO_SET_MODE"]
    finally:
        client.close()


async def test_lossy_link_upload_exact_or_clean_failure(link, udp_vehicles):
    """At 20% seeded loss each way a PX4 upload completes with the exact items (atomic slot)."""
    veh = await udp_vehicles(22, PX4Flavor(), link.local_address, loss=0.2, seed=5)
    veh.server.load(_items(2, lat=10.0))
    cfg = ClientConfig(mission=Timeouts(message=0.3, item=0.1, max_retries=8))
    client = VehicleClient(link, 22, config=cfg)
    try:
        await client.connect(3.0)
        items = _items(12)
        res = await client.upload_mission(items)
        stored = veh.server.items()
        if res.ok:
            assert missions_equal(items, stored)
        else:  # a clean failure leaves the old mission whole
            assert missions_equal(_items(2, lat=10.0), stored) or missions_equal(items, stored)
        assert res.ok, res.error
    finally:
        client.close()


async def test_telemetry_position_battery_and_rtl(link, udp_vehicles):
    """GLOBAL_POSITION_INT and SYS_STATUS become Position/Battery; RTL is ACKed."""
    veh = await udp_vehicles(23, PX4Flavor(), link.local_address)
    client = VehicleClient(link, 23)
    seen = []
    client.add_listener(seen.append)
    try:
        await client.connect(3.0)
        veh.send(m2.MAVLink_global_position_int_message(1000, 473977420, 85455940, 510000, 22000, 0, 0, 0, 0))
        veh.send(m2.MAVLink_sys_status_message(0, 0, 0, 0, 15800, 1250, 76, 0, 0, 0, 0, 0, 0))
        veh.send(m2.MAVLink_sys_status_message(0, 0, 0, 0, 65535, -1, -1, 0, 0, 0, 0, 0, 0))
        await asyncio.sleep(0.1)
        assert client.position == Position(47.397742, 8.545594, 510.0, 22.0, 1000)
        batteries = [e for e in seen if isinstance(e, Battery)]
        assert batteries == [Battery(15.8, 12.5, 76), Battery(None, None, None)]
        assert (await client.return_to_launch()).ok
        assert veh.commands[-1].command == 20
    finally:
        client.close()


async def test_route_upload_and_readings_attributed_end_to_end(link, udp_vehicles):
    """A route flown by an ArduPilot UAV: readings over UDP land on the right sites only."""
    home = GeoPoint(47.397742, 8.545594, 488.0)
    sites = sites_from_local_km({31: (0.0, 1.0), 32: (1.0, 0.0)}, home)
    uav = await udp_vehicles(24, ArduPilotFlavor(), link.local_address, mav_type=2)
    other = await udp_vehicles(25, ArduPilotFlavor(), link.local_address, mav_type=2)
    client = VehicleClient(link, 24)
    collector = ReadingCollector()
    sub = attach_reading_collector(link, collector)
    try:
        await client.connect(3.0)
        with pytest.raises(RouteError):  # built for PX4, flown by ArduPilot: refused
            await client.upload_route(route_to_mission([31, 32], sites, home, VehicleKind.COPTER))
        route = route_to_mission([32, 31], sites, home, VehicleKind.COPTER, flavor=client.flavor)
        assert route.seq_to_site == {2: 32, 3: 31}  # home at 0, takeoff at 1
        res = await client.upload_route(route, collector=collector)
        assert res.ok, res.error
        for seq, site in route.seq_to_site.items():
            r = Reading(ReadingKind.HAZARD, route.mission_id, seq, site, 0, site / 100)
            uav.send(encode_reading(r))
            uav.send(encode_reading(r))  # duplicate
            # the other vehicle claims the same mission id: not its mission
            other.send(encode_reading(r))
        await asyncio.sleep(0.1)
        got = {a.site_id: (a.sysid, a.reading.value) for a in collector.readings}
        assert got == {32: (24, pytest.approx(0.32)), 31: (24, pytest.approx(0.31))}
        assert collector.counters.duplicates == 2 and collector.counters.unknown_mission == 2
    finally:
        sub.close()
        client.close()
