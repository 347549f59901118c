"""A sysid spoofed from another address (issue 10, item 3): dropped, counted, harmless.

The registry gives a sysid to the first address that heartbeats it; a second
address claiming it while the owner is alive is a clash. Its HEARTBEATs, its
MISSION_ACKs and its readings are dropped and counted, and the real vehicle's
record, its client's state, an upload in flight and the reading collector are
untouched.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket

import pytest
from pymavlink.dialects.v20 import common as m2

from fleet_link.client import VehicleClient
from fleet_link.driver import attach_reading_collector
from fleet_link.firmware import PX4Flavor
from fleet_link.link import MavlinkLink, open_link
from fleet_link.mission import MissionItem, missions_equal
from fleet_link.readings import Reading, ReadingCollector, ReadingKind, encode_reading
from fleet_link.registry import MAX_CLASH_MEMORY, ComponentKind, SysidClash, VehicleRegistry
from fleet_link.telemetry import ArmedState

VEHICLE = ("127.0.0.1", 6000)
SPOOFER = ("127.0.0.1", 6666)
ARMED = m2.MAV_MODE_FLAG_SAFETY_ARMED | m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def _pack(msg, sysid=1, compid=1) -> bytes:
    return msg.pack(m2.MAVLink(None, srcSystem=sysid, srcComponent=compid))


def _hb(base_mode=0, mav_type=2, sysid=1) -> bytes:
    return _pack(m2.MAVLink_heartbeat_message(mav_type, 12, base_mode, 0, 4, 3), sysid)


def _reading(value: float, seq: int = 1, site: int = 0) -> bytes:
    return _pack(encode_reading(Reading(ReadingKind.HAZARD, 7, seq, site, 1, value)))


def _ack() -> bytes:
    return _pack(m2.MAVLink_mission_ack_message(255, 190, m2.MAV_MISSION_ACCEPTED, 0))


def test_spoofed_heartbeat_ack_and_reading_are_dropped_counted_and_change_nothing():
    """With sysid 1 owned by VEHICLE: a spoofer's HEARTBEAT (armed, a ground station's
    type), MISSION_ACK and reading for sysid 1 reach no subscriber, the client reports no
    armed change, the collector accepts nothing (and the real reading of the same key is
    still accepted after), the registry record is the real vehicle's, one SysidClash event
    and every dropped message are counted."""
    clock = [0.0]
    link = MavlinkLink("udpin:127.0.0.1:0", now=lambda: clock[0])
    client = VehicleClient(link, 1)
    armed: list[bool] = []
    client.add_listener(lambda ev: armed.append(ev.armed) if isinstance(ev, ArmedState) else None)
    seen: list[str] = []
    link.subscribe(1, lambda msg, _peer: seen.append(msg.get_type()))
    events = []
    link.add_event_listener(events.append)
    collector = ReadingCollector()
    collector.register_mission(1, 7, {1: 0, 2: 1})
    attach_reading_collector(link, collector)

    link.feed_datagram(_hb(), VEHICLE)
    before = link.registry.vehicle_for(1)
    assert before is not None and before.peer == VEHICLE and armed == [False]
    seen.clear()
    events.clear()  # the real vehicle's VehicleAppeared

    spoofed = [_hb(ARMED, mav_type=6), _ack(), _reading(150.0), _hb(ARMED), _reading(3.0, seq=2)]
    for data in spoofed:
        assert link.feed_datagram(data, SPOOFER) == []
    assert seen == [] and armed == [False]
    after = link.registry.vehicle_for(1)
    assert after == before  # same peer, kind, base_mode, last heartbeat
    assert after.kind is ComponentKind.MULTICOPTER and not after.armed
    assert collector.counters.accepted == 0 and collector.counters.dropped == 0
    reg = link.registry.counters
    assert reg.clashes == 1 and reg.clash_messages_dropped == len(spoofed)
    assert len(events) == 1 and isinstance(events[0], SysidClash)
    assert (events[0].owner_peer, events[0].other_peer) == (VEHICLE, SPOOFER)

    # the real vehicle's reading of the same key is accepted: the spoof used up nothing
    assert link.feed_datagram(_reading(42.0), VEHICLE)
    assert collector.counters.accepted == 1
    assert collector.readings[0].reading.value == pytest.approx(42.0)
    assert link.counters.callback_errors == 0
    client.close()


def test_spoofed_heartbeats_from_many_addresses_stay_bounded():
    """Spoofed heartbeats for a live sysid from ever new addresses: every one is dropped and
    counted, but the registry remembers at most MAX_CLASH_MEMORY (sysid, address) pairs."""
    reg = VehicleRegistry(lambda: 0.0)
    hb = m2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)
    hb.pack(m2.MAVLink(None, srcSystem=1, srcComponent=1))  # sets the header fields
    assert reg.accept(hb, VEHICLE)[0]
    n = MAX_CLASH_MEMORY + 500
    for i in range(n):
        routable, _ = reg.accept(hb, (f"10.0.{i // 250}.{i % 250 + 1}", 14550))
        assert not routable
    assert reg.counters.clash_messages_dropped == n and reg.counters.clashes == n
    assert len(reg._clash_seen) == MAX_CLASH_MEMORY
    assert reg.owner_peer(1) == VEHICLE


@pytest.mark.asyncio
@pytest.mark.timeout(30)
async def test_spoofed_mission_ack_during_an_upload_does_not_end_it(udp_vehicles):
    """While an upload of 20 items runs over UDP, a spoofer on another port floods
    MISSION_ACK(ACCEPTED), MISSION_COUNT and MISSION_REQUEST_INT for sysid 1: the upload still
    sends every item, the vehicle holds exactly the mission uploaded, and the spoofed
    packets are counted as clash drops."""
    link = await open_link("udpin:127.0.0.1:0")
    spoofer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spoofer.bind(("127.0.0.1", 0))
    spoofer.setblocking(False)
    flood: asyncio.Task | None = None
    try:
        vehicle = await udp_vehicles(1, PX4Flavor(), link.local_address)
        await link.wait_for_vehicle(1, timeout=5.0)
        # the spoofer heartbeats as sysid 1 too, then floods acks and requests
        bad = [_hb(ARMED), _ack(),
               _pack(m2.MAVLink_mission_count_message(255, 190, 0, 0)),
               _pack(m2.MAVLink_mission_request_int_message(255, 190, 19, 0))]

        async def spoof() -> None:
            while True:
                for data in bad:
                    spoofer.sendto(data, link.local_address)
                await asyncio.sleep(0.002)

        flood = asyncio.get_running_loop().create_task(spoof())
        client = VehicleClient(link, 1)
        items = [MissionItem.waypoint(i, 47.3977 + i * 1e-4, 8.5456, 30.0) for i in range(20)]
        result = await client.upload_mission(items, home=(47.397742, 8.545594, 488.0))
        assert result.ok, result
        assert missions_equal(items, PX4Flavor().strip_download(vehicle.server.items()))
        assert link.registry.owner_peer(1) == (vehicle.address[0], vehicle.address[1])
        assert link.registry.counters.clash_messages_dropped > 0
        assert link.counters.callback_errors == 0
        client.close()
    finally:
        if flood is not None:
            flood.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await flood
        spoofer.close()
        await link.close()
