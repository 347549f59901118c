"""Random and mutated bytes into the link layer (issue 10, item 3), seeded.

``MavlinkLink.feed_datagram`` (no socket) gets random bytes, bit flips, truncations,
splices, length-byte edits, CRC-valid packets with random payloads for every
common-dialect message id, MAVLink 1 packets, packets flagged as signed, unknown ids,
hazfleet readings with random fields, huge and zero-length datagrams, from the
vehicle's own address, a spoofer and hundreds of random addresses. Nothing raises,
nothing is logged as an error, the counters account for every datagram, and a valid
packet right after each junk datagram from the same peer still decodes.
``benchmarks/fuzz.py`` runs the same fuzzer (:mod:`tests.fuzzers`) for longer.
"""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as m2

from fleet_link.link import MavlinkLink
from tests.fuzzers import (
    MAX_UDP,
    MESSAGE_CLASSES,
    Budget,
    JunkMaker,
    fuzz_link,
    heartbeat,
    position,
    raw_v2,
)

VEHICLE = ("127.0.0.1", 14550)
CASES = 1500  # about a second; benchmarks/fuzz.py runs more


@pytest.mark.timeout(60)
@pytest.mark.parametrize("seed", [0, 1])
def test_fuzzed_datagrams_never_raise_and_are_all_accounted_for(seed):
    report = fuzz_link(Budget(cases=CASES), seed)
    assert report.failures == [], "\n".join(report.failures[:20])
    assert report.cases == CASES
    assert set(report.kinds) == set(JunkMaker.KINDS)  # every kind of junk was tried
    assert report.counters["parse_errors"] > 0 and report.counters["unknown_messages"] > 0
    assert report.counters["registry_clash_messages_dropped"] > 0
    assert report.counters["callback_errors"] == 0


def _link_with_vehicle() -> MavlinkLink:
    link = MavlinkLink("udpin:127.0.0.1:0", now=lambda: 0.0)
    link.feed_datagram(heartbeat(1), VEHICLE)
    return link


def test_a_crc_valid_random_payload_for_every_message_id():
    """For every common-dialect id: payloads of length 0, 1, the message's size, 255 and
    random bytes, CRC right, from the vehicle: each decodes (and is routed) or is counted as
    a parse error; then a position report from the same address is still routed."""
    rng = np.random.default_rng(7)
    link = _link_with_vehicle()
    c = link.counters
    for msgid, cls in MESSAGE_CLASSES.items():
        for n in (0, 1, cls.unpacker.size, 255, int(rng.integers(0, 256))):
            before = (c.messages_received, c.parse_errors, c.unknown_messages)
            routed = link.feed_datagram(raw_v2(msgid, rng.bytes(n)), VEHICLE)
            after = (c.messages_received, c.parse_errors, c.unknown_messages)
            assert after != before, (cls.msgname, n)
            if msgid != 256:  # SETUP_SIGNING is taken by the link, never routed
                assert len(routed) == after[0] - before[0], (cls.msgname, n)
            assert link.feed_datagram(position(1), VEHICLE), (cls.msgname, n)
    assert c.callback_errors == 0


@pytest.mark.parametrize("size", [0, 1, 9, MAX_UDP, 1 << 20])
def test_zero_length_tiny_and_huge_datagrams_are_counted(size):
    """A zero-length datagram is a parse error like any junk; 64 KiB and 1 MiB of random
    bytes are counted, and the next packet from the same address decodes."""
    link = _link_with_vehicle()
    data = np.random.default_rng(size).bytes(size)
    link.feed_datagram(data, VEHICLE)
    assert link.counters.datagrams_received == 2 and link.counters.parse_errors >= 1
    assert link.feed_datagram(position(1), VEHICLE)


def test_a_datagram_of_hundreds_of_valid_packets_is_all_decoded():
    """65 kB of back-to-back valid packets in one datagram: every one decodes and routes."""
    link = _link_with_vehicle()
    one = position(1)
    n = MAX_UDP // len(one)
    routed = link.feed_datagram(one * n, VEHICLE)
    assert len(routed) == n and link.counters.parse_errors == 0


def test_mutations_of_a_valid_packet_never_route_a_changed_message():
    """Every single-bit flip of a valid GLOBAL_POSITION_INT from the vehicle: none raises,
    and none delivers a message that differs from the original (the CRC catches them)."""
    link = _link_with_vehicle()
    good = position(1)
    original = m2.MAVLink(None).parse_buffer(good)[0].to_dict()
    for i in range(len(good)):
        for bit in range(8):
            buf = bytearray(good)
            buf[i] ^= 1 << bit
            for msg in link.feed_datagram(bytes(buf), VEHICLE):
                assert msg.to_dict() == original, (i, bit)
    assert link.feed_datagram(good, VEHICLE)
