"""Tests for fleet_link.tlog: .tlog files pymavlink can read back."""

import socket
import struct

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as m2

from fleet_link.link import MavlinkLink
from fleet_link.tlog import TlogWriter, pack_record


def test_record_format_is_big_endian_microseconds():
    """Each record is a big-endian uint64 of microseconds followed by the packet bytes."""
    rec = pack_record(b"\xfd\x01", 1700000000.25)
    assert rec[:8] == struct.pack(">Q", 1700000000250000) and rec[8:] == b"\xfd\x01"


def test_pymavlink_reads_our_tlog_with_timestamps(tmp_path):
    """mavutil.mavlink_connection reads back every message and its injected timestamp."""
    t = [1700000000.0]
    path = tmp_path / "a.tlog"
    enc = m2.MAVLink(None, srcSystem=3, srcComponent=1)
    with TlogWriter(path, now=lambda: t[0]) as tlog:
        for i in range(5):
            msg = m2.MAVLink_global_position_int_message(i, 470000000 + i, 80000000, 0, 0, 0, 0, 0, 0)
            tlog.write(msg.pack(enc))
            enc.seq += 1
            t[0] += 0.5
    conn = mavutil.mavlink_connection(str(path))
    got = []
    while (m := conn.recv_match(type="GLOBAL_POSITION_INT")) is not None:
        got.append((m.time_boot_ms, m.lat, m._timestamp))
    conn.close()
    assert [g[0] for g in got] == [0, 1, 2, 3, 4]
    assert [g[2] for g in got] == pytest.approx([1700000000.0 + 0.5 * i for i in range(5)])
    assert all(g[1] == 470000000 + g[0] for g in got)


@pytest.mark.asyncio
async def test_link_tlogs_both_directions(tmp_path):
    """A link with a tlog records our outgoing heartbeat and incoming vehicle packets."""
    path = tmp_path / "link.tlog"
    link = MavlinkLink("udpin:127.0.0.1:0", tlog=TlogWriter(path, now=lambda: 1.7e9))
    await link.start()
    veh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    veh.bind(("127.0.0.1", 0))
    try:
        enc = m2.MAVLink(None, srcSystem=4, srcComponent=1)
        veh.sendto(m2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(enc), link.local_address)
        await link.wait_for_vehicle(4, timeout=2.0)
        link.send_to_vehicle(4, m2.MAVLink_mission_request_list_message(4, 1, 0))
    finally:
        veh.close()
        await link.close()
    conn = mavutil.mavlink_connection(str(path))
    seen = set()
    while (m := conn.recv_match()) is not None:
        seen.add((m.get_type(), m.get_srcSystem()))
    conn.close()
    assert ("HEARTBEAT", 4) in seen and ("MISSION_REQUEST_LIST", 255) in seen
