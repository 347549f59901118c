"""Tests for fleet_link.link: codec, per-peer parsing, routing, UDP behaviour."""

import asyncio
import random
import socket

import pytest
from pymavlink.dialects.v20 import common as m2

from fleet_link.endpoint import Endpoint, LinkConfig, parse_connection_string
from fleet_link.errors import ConnectionStringError, ReplyTimeoutError, VehicleNotFoundError
from fleet_link.link import MavlinkLink
from fleet_link.registry import SysidClash, VehicleAppeared, VehicleLost

A = ("127.0.0.1", 6000)
B = ("127.0.0.1", 6001)


def _pkt(msg, sysid, compid=1):
    return msg.pack(m2.MAVLink(None, srcSystem=sysid, srcComponent=compid))


def _hb(sysid, mtype=2, autopilot=12):
    return _pkt(m2.MAVLink_heartbeat_message(mtype, autopilot, 0, 0, 4, 3), sysid)


def _pos(sysid, lat):
    return _pkt(m2.MAVLink_global_position_int_message(0, lat, 0, 0, 0, 0, 0, 0, 0), sysid)


@pytest.mark.parametrize(
    "url,expected",
    [
        ("udpin:0.0.0.0:14550", Endpoint("udpin", "0.0.0.0", 14550)),
        ("udpout:127.0.0.1:14540", Endpoint("udpout", "127.0.0.1", 14540)),
        ("udp:127.0.0.1:0", Endpoint("udpin", "127.0.0.1", 0)),
        ("udpin://:14550", Endpoint("udpin", "0.0.0.0", 14550)),
    ],
)
def test_parse_connection_string(url, expected):
    """pymavlink-style connection strings parse to the right endpoint."""
    assert parse_connection_string(url) == expected


@pytest.mark.parametrize("url", ["", "tcp:1.2.3.4:5", "udpin:host", "udpout:h:x", "udpin:h:70000", "udpout:h:0"])
def test_bad_connection_strings(url):
    """Malformed connection strings raise ConnectionStringError."""
    with pytest.raises(ConnectionStringError):
        parse_connection_string(url)


def test_corrupt_truncated_random_bytes_never_raise_and_are_counted():
    """Random, truncated and CRC-corrupted bytes are absorbed and counted, never raised."""
    link = MavlinkLink("udpin:127.0.0.1:0")
    rng = random.Random(7)
    good = _hb(3)
    corrupt = bytearray(good)
    corrupt[-1] ^= 0xFF
    link.feed_datagram(bytes(corrupt), A)
    assert link.counters.parse_errors >= 1
    for _ in range(300):
        n = rng.randrange(0, 300)
        data = bytes(rng.randrange(256) for _ in range(n))
        if rng.random() < 0.3:
            data = b"\xfd" + data  # look like a MAVLink 2 start
        link.feed_datagram(data, (A[0], 7000 + rng.randrange(4)))
    link.feed_datagram(good[:7], B)  # truncated
    assert link.counters.parse_errors > 10
    # the link still works afterwards, even on a peer that sent garbage
    link.feed_datagram(b"\x00\x01" + good, B)
    assert link.registry.get(3, 1) is not None


def test_interleaved_peers_have_separate_parsers():
    """Datagrams of several packets from two peers, interleaved, decode per peer."""
    link = MavlinkLink("udpin:127.0.0.1:0")
    link.feed_datagram(_hb(1) + _pos(1, 5), A)
    link.feed_datagram(_hb(2) + _pos(2, 6), B)
    link.feed_datagram(_pos(1, 7) + _pos(1, 8), A)
    assert link.registry.get(1, 1).peer == A and link.registry.get(2, 1).peer == B
    assert link.counters.parse_errors == 0 and link.counters.messages_received == 6


def test_truncated_datagram_does_not_poison_the_next():
    """A datagram ending in half a packet is counted; the next whole datagram still decodes."""
    link = MavlinkLink("udpin:127.0.0.1:0")
    link.feed_datagram(_hb(1)[:9], A)
    assert link.counters.parse_errors == 1
    routed = link.feed_datagram(_hb(1), A)
    assert [m.get_type() for m in routed] == ["HEARTBEAT"]


def test_unknown_sysid_never_reaches_another_vehicles_subscribers():
    """Messages from an unknown sysid or a clashing peer never reach vehicle 1's subscribers."""
    link = MavlinkLink("udpin:127.0.0.1:0")
    got = []
    link.subscribe(1, lambda msg, peer: got.append((msg.get_type(), msg.get_srcSystem(), peer)))
    events = []
    link.add_event_listener(events.append)
    link.feed_datagram(_hb(1), A)
    link.feed_datagram(_pos(2, 111), A)  # unknown sysid 2, same peer
    link.feed_datagram(_hb(1, mtype=10, autopilot=3), B)  # clash on sysid 1
    link.feed_datagram(_pos(1, 222), B)  # from the clashing peer
    link.feed_datagram(_pos(1, 333), A)
    assert got == [("HEARTBEAT", 1, A), ("GLOBAL_POSITION_INT", 1, A)]
    assert [type(e) for e in events] == [VehicleAppeared, SysidClash]
    assert link.registry.counters.unknown_source_dropped == 1
    assert link.registry.counters.clash_messages_dropped == 2


def test_subscription_close_and_callback_errors_contained():
    """A failing callback is counted, not raised; closed subscriptions get nothing."""
    link = MavlinkLink("udpin:127.0.0.1:0")

    def boom(msg, peer):
        raise RuntimeError("bad consumer")

    got = []
    link.subscribe(None, boom)
    sub = link.subscribe(1, lambda m, p: got.append(m))
    link.feed_datagram(_hb(1), A)
    sub.close()
    sub.close()
    link.feed_datagram(_hb(1), A)
    assert len(got) == 1 and link.counters.callback_errors == 2
    assert link.subscription_count == 1


@pytest.mark.asyncio
async def test_udpout_heartbeats_from_start_and_routes_replies():
    """udpout sends our GCS heartbeat at once (src 255/190); the vehicle's reply is routed."""
    veh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    veh.bind(("127.0.0.1", 0))
    veh.setblocking(False)
    port = veh.getsockname()[1]
    loop = asyncio.get_running_loop()
    link = MavlinkLink(f"udpout:127.0.0.1:{port}", LinkConfig(heartbeat_interval=0.2))
    await link.start()
    try:
        data, addr = await asyncio.wait_for(loop.sock_recvfrom(veh, 4096), 2.0)
        msgs = m2.MAVLink(None).parse_buffer(data)
        assert msgs[0].get_type() == "HEARTBEAT" and msgs[0].type == 6
        assert (msgs[0].get_srcSystem(), msgs[0].get_srcComponent()) == (255, 190)
        assert data[0] == 0xFD  # MAVLink 2
        veh.sendto(_hb(12, mtype=10, autopilot=3), addr)
        info = await link.wait_for_vehicle(12, timeout=2.0)
        assert info.peer == ("127.0.0.1", port)
        waiter = asyncio.create_task(
            link.wait_for_message(12, lambda m: m.get_type() == "GLOBAL_POSITION_INT", 2.0)
        )
        await asyncio.sleep(0)
        veh.sendto(_pos(12, 4242), addr)
        assert (await waiter).lat == 4242
        assert link.subscription_count == 0
    finally:
        veh.close()
        await link.close()


def _rmem(name):
    try:
        with open(f"/proc/sys/net/core/{name}") as f:
            return int(f.read())
    except OSError:
        return None


@pytest.mark.asyncio
@pytest.mark.skipif((_rmem("rmem_max") or 0) < 4 * 1024 * 1024
                    or (_rmem("rmem_default") or 1 << 30) > 512 * 1024,
                    reason="needs Linux with net.core.rmem_max >= 4 MiB above a default "
                           "receive buffer of at most 512 KiB")
async def test_a_burst_while_the_loop_is_busy_waits_in_the_receive_buffer():
    """5,000 datagrams (a position report each) sent while the link's event loop is held
    (as by a long round's plan) all reach the link once it runs again: it asks the
    kernel for a 4 MiB receive buffer. The same burst into a link on the system's
    default buffer (``receive_buffer = 0``) loses some."""
    received = {}
    for name, config in (("asked", LinkConfig()), ("default", LinkConfig(receive_buffer=0))):
        link = MavlinkLink("udpin:127.0.0.1:0", config)
        await link.start()
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            packet = _pos(7, 4242)
            for _ in range(5000):  # the loop does not run meanwhile: the kernel queues them
                sender.sendto(packet, link.local_address)
            deadline = asyncio.get_running_loop().time() + 30.0
            last = -1
            while link.counters.datagrams_received != last:  # until nothing more comes
                last = link.counters.datagrams_received
                if last == 5000 or asyncio.get_running_loop().time() > deadline:
                    break
                await asyncio.sleep(0.2)
            received[name] = link.counters.datagrams_received
        finally:
            sender.close()
            await link.close()
    assert received["asked"] == 5000
    assert received["default"] < 5000


def test_a_negative_receive_buffer_is_refused():
    with pytest.raises(ValueError, match="receive_buffer must be >= 0"):
        LinkConfig(receive_buffer=-1)


@pytest.mark.asyncio
async def test_wait_for_message_cleans_up_on_timeout_and_cancel():
    """A reply matcher removes its subscription on timeout and on cancellation."""
    link = MavlinkLink("udpin:127.0.0.1:0")
    await link.start()
    try:
        with pytest.raises(ReplyTimeoutError):
            await link.wait_for_message(3, lambda m: True, 0.05)
        assert link.subscription_count == 0
        task = asyncio.create_task(link.wait_for_message(3, lambda m: True, 5.0))
        await asyncio.sleep(0.01)
        assert link.subscription_count == 1
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        assert link.subscription_count == 0
        with pytest.raises(VehicleNotFoundError):
            await link.wait_for_vehicle(3, timeout=0.05)
        assert link.subscription_count == 0
    finally:
        await link.close()


@pytest.mark.asyncio
async def test_link_loss_event_over_udp():
    """A vehicle that stops heartbeating is reported lost after the configured timeout."""
    cfg = LinkConfig(link_loss_timeout=0.3, housekeeping_interval=0.05)
    link = MavlinkLink("udpin:127.0.0.1:0", cfg)
    await link.start()
    events = []
    link.add_event_listener(events.append)
    veh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        veh.sendto(_hb(8), link.local_address)
        await link.wait_for_vehicle(8, timeout=2.0)
        await asyncio.sleep(0.6)
        assert any(isinstance(e, VehicleLost) and e.info.sysid == 8 for e in events)
        assert link.registry.get(8, 1).lost
    finally:
        veh.close()
        await link.close()


def test_foreign_dialect_message_counted_not_an_error():
    """A valid ardupilotmega-only packet is counted as unknown, not as a parse error, not routed."""
    from pymavlink.dialects.v20 import ardupilotmega as apm

    link = MavlinkLink("udpin:127.0.0.1:0")
    link.feed_datagram(_hb(5, autopilot=3), A)
    enc = apm.MAVLink(None, srcSystem=5, srcComponent=1)
    pkt = apm.MAVLink_ahrs_message(0, 0, 0, 0, 0, 0, 0).pack(enc)
    assert link.feed_datagram(pkt, A) == []
    assert link.counters.unknown_messages == 1 and link.counters.parse_errors == 0
