"""What a link could not take, by the sysid its packets claim, and the one line that says why
(:mod:`fleet_link.link_report`); a keyed link makes a peer only of whom it verifies."""

from __future__ import annotations

import asyncio
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as m2

from fleet_link.endpoint import LinkConfig
from fleet_link.errors import SigningKeyError
from fleet_link.link import MavlinkLink, open_link
from fleet_link.link_report import link_trouble, signing_mismatch, sysid_ranges, unverified_signers
from fleet_link.signing import ALLOW_UNSIGNED, SigningConfig, passphrase_key
from tests.waiting import pending_datagrams, wait_until_async

KEY = passphrase_key("PASS")
OTHER = passphrase_key("OTHER")
PEER = ("127.0.0.1", 7001)


def cfg(key: bytes = KEY) -> SigningConfig:
    return SigningConfig(key, time.time)


def _sender(signing: SigningConfig | None, sysid: int) -> MavlinkLink:
    return MavlinkLink("udpin:127.0.0.1:0", LinkConfig(source_system=sysid, source_component=1),
                       signing=signing)


def _hb() -> m2.MAVLink_heartbeat_message:
    return m2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)


def test_sysid_ranges():
    assert sysid_ranges([3, 1, 2, 4]) == "sysids 1-4"
    assert sysid_ranges([7]) == "sysid 7"
    assert sysid_ranges([1, 2, 5, 9, 10, 250]) == "sysids 1-2, 5, 9-10, 250"


def test_a_keyed_link_counts_what_it_drops_by_sysid_and_names_the_mismatch():
    """Unsigned heartbeats from sysids 1-4 and wrongly signed ones from 7: counted by the
    sysid their headers claim; the line names both kinds (wrong key first) and says what
    to do."""
    ground = MavlinkLink("udpin:127.0.0.1:0", signing=cfg())
    for sysid in (1, 2, 3, 4):
        plain = _sender(None, sysid)
        for _ in range(3):
            assert ground.feed_datagram(plain.encode(_hb()), PEER) == []
    by = ground.counters.signing_by_sysid
    assert {s: c.unsigned_dropped for s, c in by.items()} == {1: 3, 2: 3, 3: 3, 4: 3}
    line = signing_mismatch([ground])
    assert line.startswith("12 unsigned packets from sysids 1-4 were dropped")
    assert "do not sign" in line and "signing setup" in line and "drop --signing-key" in line
    wrong = _sender(cfg(OTHER), 7)
    assert ground.feed_datagram(wrong.encode(_hb()), PEER) == []
    assert by[7].bad_signature == 1
    line = signing_mismatch([ground])
    assert line.startswith("1 signed packets from sysid 7 that no key verifies (ours has "
                           f"fingerprint {cfg().fingerprint})")
    assert "pass the vehicles' --signing-key" in line
    assert signing_mismatch([ground], sysids=[9]) == ""  # only the sysids asked about


def test_a_link_without_a_key_counts_the_signed_packets_it_cannot_verify():
    """Signed heartbeats on a link without a key are taken (as pymavlink and MAVProxy do)
    and counted by sysid: their senders sign and will drop what it sends unsigned."""
    ground = MavlinkLink("udpin:127.0.0.1:0")
    for sysid in (1, 2):
        assert len(ground.feed_datagram(_sender(cfg(), sysid).encode(_hb()), PEER)) == 1
    ground.feed_datagram(_sender(None, 3).encode(_hb()), ("127.0.0.1", 7003))
    c = ground.counters
    assert c.signed_unverified == 2 and c.signed_unverified_by_sysid == {1: 1, 2: 1}
    line = unverified_signers([ground], [1, 2, 3])
    assert line.startswith("2 signed packets from sysids 1-2 that no key verifies")
    assert "signing" in line and "--signing-key" in line
    assert unverified_signers([ground], [3]) == ""
    assert "no --signing-key given" in signing_mismatch([ground])


@pytest.mark.asyncio
async def test_a_silent_link_is_named_with_the_signing_hint():
    """A link that heard nothing: without a key the hint is to pass the vehicles' key; with
    one (the vehicles may sign with another, and so answer nothing), to give theirs."""
    link = await open_link("udpout:127.0.0.1:9")
    keyed = await open_link("udpout:127.0.0.1:9", signing=cfg())
    try:
        line = link_trouble([link])
        assert line.startswith("nothing heard on udpout:127.0.0.1:9")
        assert "if they sign, pass the vehicles' --signing-key" in line
        line = link_trouble([keyed])
        assert line.startswith("nothing heard on udpout:127.0.0.1:9")
        assert line.endswith("(if they sign with another key, give --signing-key theirs)")
    finally:
        await link.close()
        await keyed.close()


def test_heartbeat_can_never_pass_unsigned():
    """A heartbeat makes its sender a peer: a configuration letting it through unsigned is
    refused, so a keyed link learns peers only from verified packets."""
    with pytest.raises(SigningKeyError, match="HEARTBEAT cannot pass unsigned"):
        SigningConfig(KEY, time.time, allow_unsigned=ALLOW_UNSIGNED | {0})


@pytest.mark.asyncio
async def test_a_keyed_link_sends_nothing_to_a_stranger_it_cannot_verify():
    """A planner link listening (udpin) with a key: a stranger's unsigned heartbeat, and
    one signed with another key, make no vehicle and get no datagram back in 3 s; a
    heartbeat signed with the key makes a vehicle, which then gets the link's heartbeats."""
    link = await open_link("udpin:127.0.0.1:0", LinkConfig(heartbeat_interval=0.2),
                           signing=cfg())
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind(("127.0.0.1", 0))
    stranger.setblocking(False)
    try:
        for signing in (None, cfg(OTHER)):
            stranger.sendto(_sender(signing, 5).encode(_hb()), link.local_address)
        await wait_until_async(lambda: link.counters.signing_dropped == 2, 10.0, "the drops")
        await asyncio.sleep(3.0)  # the acceptance's window: ~15 heartbeats of the link
        assert pending_datagrams(stranger) == [] and not list(link.vehicles())
        stranger.sendto(_sender(cfg(), 5).encode(_hb()), link.local_address)
        await wait_until_async(lambda: [v.sysid for v in link.vehicles()] == [5], 10.0,
                               "the verified vehicle")
        got: list[bytes] = []
        await wait_until_async(lambda: bool(got.extend(pending_datagrams(stranger))) or len(got) >= 2,
                               10.0, "the link's heartbeats")
    finally:
        stranger.close()
        await link.close()
