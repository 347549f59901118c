"""The asyncio runtime on loopback UDP: peers, junk, lockstep clock, loss, latency, death."""

import asyncio
import socket
import time

import pytest
import pytest_asyncio
from pymavlink.dialects.v20 import common as m2

from fleet_link.client import ClientConfig, VehicleClient
from fleet_link.link import open_link
from fleet_link.mission.items import Timeouts
from sitl_sim.clock import VirtualClock
from sitl_sim.config import LinkFaults
from sitl_sim.errors import SimStateError
from sitl_sim.fleet import FleetOptions, SimFleet
from sitl_sim.runtime import SimRuntime
from sitl_sim.vehicle import SimVehicle
from tests.sitl_sim.helpers import HOME, command, copter, scenario, uav_mission
from tests.waiting import wait_until_async

pytestmark = pytest.mark.asyncio

TWO = scenario("[fleet]\nuavs = 1\nugvs = 1\n")


class RawGround:
    """A bare UDP socket speaking MAVLink 2 as sysid 255/190."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.enc = m2.MAVLink(None, srcSystem=255, srcComponent=190)
        self.parser = m2.MAVLink(None)

    @property
    def address(self):
        return self.sock.getsockname()

    def send(self, msg, dest) -> None:
        self.sock.sendto(msg.pack(self.enc), dest)
        self.enc.seq = (self.enc.seq + 1) % 256

    def send_raw(self, data: bytes, dest) -> None:
        self.sock.sendto(data, dest)

    async def collect(self, seconds: float) -> list:
        loop = asyncio.get_running_loop()
        out = []
        deadline = loop.time() + seconds
        while loop.time() < deadline:
            try:
                data = self.sock.recv(65535)
            except BlockingIOError:
                await asyncio.sleep(0.005)
                continue
            out.extend(m for m in self.parser.parse_buffer(data) or []
                       if m.get_type() != "BAD_DATA")
        return out

    def close(self) -> None:
        self.sock.close()


@pytest_asyncio.fixture
async def raw_ground():
    g = RawGround()
    yield g
    g.close()


async def test_vehicle_waits_for_a_ground_station_then_answers_it(raw_ground):
    """Like PX4 SITL the vehicle sends nothing until a ground station speaks; then it
    heartbeats to that peer and acks its commands."""
    async with SimFleet(TWO, FleetOptions(speedup=10.0)) as fleet:
        await asyncio.sleep(0.3)
        assert fleet.counters(1).datagrams_out == 0
        raw_ground.send(command(1, 31337), fleet.address(1))
        got = await raw_ground.collect(0.4)
        types = {m.get_type() for m in got}
        assert {"HEARTBEAT", "GLOBAL_POSITION_INT", "SYS_STATUS", "COMMAND_ACK"} <= types
        ack = next(m for m in got if m.get_type() == "COMMAND_ACK")
        assert (ack.command, ack.result) == (31337, m2.MAV_RESULT_UNSUPPORTED)
        assert all(m.get_srcSystem() == 1 and m.get_srcComponent() == 1 for m in got)


async def test_junk_truncated_and_bad_crc_datagrams_are_counted_not_raised(raw_ground):
    """Random bytes, a truncated packet and a packet with a broken CRC are counted as parse
    errors; the next good command is still answered."""
    async with SimFleet(TWO, FleetOptions(speedup=10.0)) as fleet:
        dest = fleet.address(1)
        good = command(1, 31337).pack(m2.MAVLink(None, srcSystem=255, srcComponent=190))
        bad_crc = good[:-1] + bytes([good[-1] ^ 0xFF])
        for junk in (b"\x00\xffjunk" * 20, good[:9], bad_crc, b""):
            raw_ground.send_raw(junk, dest)
        raw_ground.send(command(1, 31337), dest)
        got = await raw_ground.collect(0.3)
        assert any(m.get_type() == "COMMAND_ACK" for m in got)
        counters = fleet.counters(1)
        assert counters.parse_errors >= 3 and counters.messages_in == 1


async def test_lockstep_virtual_clock_over_udp(raw_ground):
    """With a VirtualClock time stands still until the test advances it: the first datagram
    releases only what is due at t=0; advancing to 4.95 s of sim time yields exactly 5
    heartbeats and 50 positions in all (1 Hz / 10 Hz)."""
    clock = VirtualClock()
    runtime = SimRuntime(clock)
    runtime.add(SimVehicle(copter()))
    async with runtime:
        raw_ground.send(m2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), runtime.address(1))
        for _ in range(100):
            if runtime.counters(1).messages_in:
                break
            await asyncio.sleep(0.005)
        at_zero = await raw_ground.collect(0.05)  # what was due at t=0
        assert [m.get_type() for m in at_zero].count("HEARTBEAT") == 1
        assert await raw_ground.collect(0.05) == []  # time stands still
        clock.advance_to(4.95)
        got = at_zero + await raw_ground.collect(0.2)
    kinds = [m.get_type() for m in got]
    assert kinds.count("HEARTBEAT") == 5 and kinds.count("GLOBAL_POSITION_INT") == 50
    with pytest.raises(SimStateError):
        runtime.add(SimVehicle(copter(sysid=2)))


async def test_latency_applies_both_ways(raw_ground):
    """LinkFaults(latency_s=0.1): a command's ACK comes back after at least 0.2 s."""
    opts = FleetOptions(speedup=10.0, link_faults={1: LinkFaults(latency_s=0.1)})
    async with SimFleet(TWO, opts) as fleet:
        raw_ground.send(m2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), fleet.address(1))
        await raw_ground.collect(0.3)
        t0 = time.monotonic()
        raw_ground.send(command(1, 31337), fleet.address(1))
        ack_at = None
        loop = asyncio.get_running_loop()
        deadline = loop.time() + 2
        while ack_at is None and loop.time() < deadline:
            for m in await raw_ground.collect(0.01):
                if m.get_type() == "COMMAND_ACK":
                    ack_at = time.monotonic()
        assert ack_at is not None and ack_at - t0 >= 0.2


async def test_uploads_complete_with_20_percent_loss_both_ways():
    """With 20 % seeded loss in both directions fleet_link's client still completes and
    verifies uploads to PX4 and ArduPilot vehicles (and the loss really happened)."""
    opts = FleetOptions(speedup=10.0, loss=0.2, seed=4)
    items = uav_mission([(0, 50), (50, 50), (50, 0), (0, 20)], hold=1.0)
    # the ground's silent window must outlast the vehicle's re-request period (PX4 0.25 s,
    # ArduPilot 1 s) a few times over. Retries: a request and its answer both get through
    # with p = 0.8 x 0.8 = 0.64, so 7 tries in a row fail with p = 0.36^7 = 8e-4 and, over
    # the ~40 exchanges here, one run in about 30 failed at random (seen in CI: "no
    # MISSION_ITEM for seq 4 of 5 after 7 requests"); 13 tries: 0.36^13 = 2e-6 an exchange
    configs = {1: ClientConfig(mission=Timeouts(message=0.25, item=0.15, max_retries=12),
                               heartbeat_timeout=5.0),
               2: ClientConfig(mission=Timeouts(message=0.7, item=0.25, max_retries=12,
                                                final_ack_windows=4),
                               heartbeat_timeout=5.0)}
    sc = scenario('[fleet]\nuavs = 1\nugvs = 1\nugv_flavor = "ardupilot"\nuav_flavor = "px4"\n')
    async with SimFleet(sc, opts) as fleet:
        for sysid, uploads, n in ((1, 3, len(items)), (2, 1, 3)):
            link = await open_link(fleet.connect(sysid))
            client = VehicleClient(link, sysid, config=configs[sysid])
            try:
                await client.connect()
                for k in range(uploads):
                    mission = items[: n - k]
                    # home= as a ground station knowing the depot would: ArduPilot's seq 0
                    result = await client.upload_and_verify(mission, home=HOME)
                    assert result.ok, result.error
            finally:
                client.close()
                await link.close()
        lost = [fleet.counters(s).lost_in + fleet.counters(s).lost_out for s in (1, 2)]
        assert all(n > 0 for n in lost)


async def test_killed_vehicle_stops_heartbeating_and_stays_silent():
    """A UAV killed mid-mission sends nothing more (no heartbeat, no telemetry, no ack to a
    command) while the other vehicle keeps talking; it stays frozen where it died."""
    opts = FleetOptions(speedup=20.0)
    async with SimFleet(TWO, opts) as fleet:
        link = await open_link(fleet.connect(1))
        cfg = ClientConfig(command_timeout=0.2, command_retries=1)
        client = VehicleClient(link, 1, config=cfg)
        try:
            await client.connect(3.0)
            assert (await client.upload_mission(uav_mission([(0, 300)], hold=1.0))).ok
            assert (await client.start_mission()).ok
            vehicle = fleet.vehicles[1]
            await wait_until_async(lambda: vehicle.in_air, 60.0, "UAV 1 in the air", interval=0.02)
            await asyncio.sleep(0.3)  # not a timing assertion: it flies on a little first
            fleet.kill(1)
            where = vehicle.position_geodetic
            sent = fleet.counters(1).datagrams_out
            heard = []
            sub = link.subscribe(1, lambda msg, _peer: heard.append(msg))
            try:
                await asyncio.sleep(0.05)  # anything already in flight
                heard.clear()
                result = await client.return_to_launch()
                await asyncio.sleep(0.7)  # 14 s of sim time
            finally:
                sub.close()
            assert not result.ok and result.result is None
            assert heard == []
            assert fleet.counters(1).datagrams_out == sent
            assert vehicle.position_geodetic == where and vehicle.next_timer() is None
        finally:
            client.close()
            await link.close()


async def test_start_mission_arms_a_vehicle_whose_last_heartbeat_still_said_armed():
    """start_mission sends the arm command whatever the last heartbeat said: a client whose
    record still says armed (a heartbeat from before a landing's disarm) starts a disarmed
    vehicle's mission, and the vehicle arms and flies it (it used to skip the arm, get
    the mode change acknowledged and report a start while the vehicle stayed down)."""
    async with SimFleet(TWO, FleetOptions(speedup=20.0)) as fleet:
        link = await open_link(fleet.connect(1))
        client = VehicleClient(link, 1)
        beats = []
        sub = link.subscribe(1, lambda msg, _peer: beats.append(msg)
                             if msg.get_type() == "HEARTBEAT" else None)
        try:
            await client.connect(3.0)
            assert (await client.upload_mission(uav_mission([(0, 300)], hold=1.0))).ok
            # connect() returned on a heartbeat, delivered to the subscription first
            assert beats, "no heartbeat from vehicle 1"
            vehicle = fleet.vehicles[1]
            assert not vehicle.armed and not client.info.armed
            stale = beats[-1]
            stale.base_mode |= m2.MAV_MODE_FLAG_SAFETY_ARMED  # what it said before it landed
            link.registry.accept(stale, link.registry.owner_peer(1))
            assert client.info.armed and not vehicle.armed  # the client's view is stale
            before = len(vehicle.events)
            # (the old code read the record before its first await: deterministic here)
            started = await client.start_mission()
            assert started.ok, started.error
            assert [name for name, _ in started.steps][0] == "arm"
            # the vehicle armed and began the mission (by its own record: it may have
            # flown on by the time this runs)
            assert {"armed", "mission_start"} <= {e.what for e in vehicle.events[before:]}
        finally:
            sub.close()
            client.close()
            await link.close()
