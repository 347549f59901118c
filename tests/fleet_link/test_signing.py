"""MAVLink 2 signing: key loading (hex, MAVProxy passphrase, errors), and the link's
accept/drop rules with their per-peer counters (unsigned, wrong key, replayed from the
same or another port, RADIO_STATUS unsigned, a forged far-future timestamp)."""

from __future__ import annotations

import hashlib
import os
import struct

import pytest
from pymavlink.dialects.v20 import common as m2

from fleet_link.endpoint import LinkConfig
from fleet_link.errors import (
    EmptySigningKeyError,
    FleetLinkError,
    NonAsciiPassphraseError,
    SigningKeyError,
    SigningKeyFileError,
)
from fleet_link.link import MavlinkLink
from fleet_link.signing import (
    ENV_VAR,
    SIGNING_EPOCH,
    SigningConfig,
    key_from_text,
    load_signing_config,
    passphrase_key,
    wall_timestamp,
)
from fleet_link.tlog import TlogWriter
from tests.sitl_sim.test_mavproxy import CACHE as MAVPROXY_CACHE
from tests.sitl_sim.test_mavproxy import mavproxy_env  # noqa: F401 (fixture: installs MAVProxy)

NOW = 1.8e9  # a fixed wall clock (2027)
KEY = passphrase_key("PASS")
HEXKEY = bytes(range(32))
A = ("127.0.0.1", 7001)
B = ("127.0.0.1", 7002)
C = ("127.0.0.1", 7003)


def clock(t: float = NOW):
    return lambda: t


def cfg(key: bytes = KEY, t: float = NOW) -> SigningConfig:
    return SigningConfig(key, clock(t))


def _link(signing: SigningConfig | None = None, **kw) -> MavlinkLink:
    return MavlinkLink("udpin:127.0.0.1:0", signing=signing, **kw)


def _vehicle(signing: SigningConfig | None, sysid: int = 1) -> MavlinkLink:
    """A sender standing in for a vehicle (its own sysid/compid)."""
    return MavlinkLink("udpin:127.0.0.1:0", LinkConfig(source_system=sysid, source_component=1),
                       signing=signing)


def _hb() -> m2.MAVLink_heartbeat_message:
    return m2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)


def _clear(target: int = 1) -> m2.MAVLink_mission_clear_all_message:
    return m2.MAVLink_mission_clear_all_message(target, 1, 0)


# ----------------------------------------------------------------- keys


def test_hex_key_is_the_raw_key_and_a_passphrase_is_hashed_as_mavproxy_does():
    """64 hex digits are the 32 bytes themselves (either case); anything else is a
    passphrase hashed as MAVProxy's ``signing key``: sha256(passphrase.encode('ascii'))."""
    assert key_from_text(HEXKEY.hex()) == HEXKEY
    assert key_from_text(HEXKEY.hex().upper() + "\n") == HEXKEY
    assert key_from_text("PASS") == hashlib.sha256(b"PASS").digest()
    assert key_from_text("PASS\n") == key_from_text("PASS\r\n") == key_from_text("PASS")
    assert key_from_text("PASS ") != key_from_text("PASS")  # only newlines are stripped
    assert key_from_text(HEXKEY.hex()[:63]) == hashlib.sha256(HEXKEY.hex()[:63].encode()).digest()


def test_the_passphrase_hash_equals_mavproxys_own_function(mavproxy_env):  # noqa: F811
    """MAVProxy's own signing module (the tests' pinned install) gives the same key."""
    path = os.path.join(MAVPROXY_CACHE, "MAVProxy", "modules", "mavproxy_signing.py")
    source = open(path, encoding="utf-8").read()
    start = source.index("    def passphrase_to_key")
    body = source[start:source.index("    def ", start + 10)]
    ns: dict = {}
    exec("import sys\n" + "\n".join(line[4:] for line in body.splitlines()), ns)  # noqa: S102
    for phrase in ("PASS", "correct horse battery staple", "x"):
        assert ns["passphrase_to_key"](None, phrase) == passphrase_key(phrase)


def test_key_file_and_environment(tmp_path):
    """A file (trailing newline stripped) wins over $HAZFLEET_SIGNING_KEY; neither: None."""
    f = tmp_path / "fleet.key"
    f.write_text("PASS\n")
    got = load_signing_config(f, env={ENV_VAR: "OTHER"}, wall_clock=clock())
    assert got is not None and got.key == KEY and got.source == f"file {f}"
    env = load_signing_config(None, env={ENV_VAR: HEXKEY.hex()}, wall_clock=clock())
    assert env is not None and env.key == HEXKEY and env.source == f"${ENV_VAR}"
    assert load_signing_config(None, env={}, wall_clock=clock()) is None
    assert load_signing_config(None, env=None, wall_clock=clock()) is None


def test_key_errors_are_typed_and_never_show_the_key(tmp_path):
    """Missing, a directory, empty, only a newline, non-ASCII: each a SigningKeyError
    subclass (a FleetLinkError) naming the file or variable, never its content."""
    with pytest.raises(SigningKeyFileError, match="no such file") as err:
        load_signing_config(tmp_path / "nope.key", env=None, wall_clock=clock())
    assert err.value.path == str(tmp_path / "nope.key")
    with pytest.raises(SigningKeyFileError, match="directory"):
        load_signing_config(tmp_path, env=None, wall_clock=clock())
    empty = tmp_path / "empty.key"
    for text in ("", "\n", "\r\n"):
        empty.write_text(text)
        with pytest.raises(EmptySigningKeyError, match=str(empty)):
            load_signing_config(empty, env=None, wall_clock=clock())
    odd = tmp_path / "odd.key"
    odd.write_bytes("pässwört-secret\n".encode())
    with pytest.raises(NonAsciiPassphraseError) as err2:
        load_signing_config(odd, env=None, wall_clock=clock())
    assert "pässwört" not in str(err2.value) and "secret" not in str(err2.value)
    with pytest.raises(NonAsciiPassphraseError, match=ENV_VAR):
        load_signing_config(None, env={ENV_VAR: "clé-secret"}, wall_clock=clock())
    with pytest.raises(EmptySigningKeyError, match=ENV_VAR):
        load_signing_config(None, env={ENV_VAR: ""}, wall_clock=clock())
    assert issubclass(SigningKeyError, FleetLinkError) and issubclass(SigningKeyError, ValueError)
    with pytest.raises(SigningKeyError):
        SigningConfig(b"short", clock())


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads any file")
def test_unreadable_key_file(tmp_path):
    f = tmp_path / "locked.key"
    f.write_text("PASS")
    f.chmod(0)
    try:
        with pytest.raises(SigningKeyFileError, match="cannot read"):
            load_signing_config(f, env=None, wall_clock=clock())
    finally:
        f.chmod(0o600)


def test_repr_and_str_never_show_the_key():
    """The config's repr shows its source and a fingerprint only."""
    c = SigningConfig(HEXKEY, clock(), source="file k.key")
    for text in (repr(c), str(c), c.describe()):
        assert HEXKEY.hex() not in text and HEXKEY.hex().upper() not in text
        assert repr(HEXKEY) not in text and "k.key" in text
    assert c.fingerprint in repr(c) and len(c.fingerprint) == 8
    assert cfg().fingerprint != c.fingerprint
    assert SigningConfig(HEXKEY, clock(1.0)) == SigningConfig(HEXKEY, clock(2.0))  # key decides


def test_outgoing_timestamp_starts_at_the_wall_clock_and_never_lags_it():
    """10 us units since 2015-01-01; each packet at least the wall clock, strictly rising."""
    t = [NOW]
    link = _link(SigningConfig(KEY, lambda: t[0]))

    def ts(buf: bytes) -> int:
        low, high = struct.unpack("<IH", buf[-12:-6])
        return low + (high << 32)

    first = ts(link.encode(_hb()))
    assert first == wall_timestamp(clock()) == int((NOW - SIGNING_EPOCH) * 100_000)
    second = ts(link.encode(_hb()))
    assert second == first + 1
    t[0] = NOW + 10.0
    assert ts(link.encode(_hb())) == first + 10 * 100_000
    t[0] = NOW - 100.0  # the wall clock stepped back: the timestamps do not
    assert ts(link.encode(_hb())) == first + 10 * 100_000 + 1


# ----------------------------------------------------------------- the link


def test_signed_accepted_unsigned_and_wrong_key_dropped_and_counted_per_peer():
    ground = _link(cfg())
    good = _vehicle(cfg(), sysid=1)
    wrong = _vehicle(cfg(passphrase_key("WRONG")), sysid=2)
    plain = _vehicle(None, sysid=3)
    assert len(ground.feed_datagram(good.encode(_hb()), A)) == 1
    assert ground.feed_datagram(wrong.encode(_hb()), B) == []
    assert ground.feed_datagram(plain.encode(_hb()), C) == []
    assert ground.feed_datagram(plain.encode(_clear()), C) == []
    c = ground.counters
    assert (c.signed_ok, c.bad_signature, c.unsigned_dropped, c.replayed) == (1, 1, 2, 0)
    assert c.parse_errors == 0  # a refusal is not a parse error
    assert c.signing_by_peer[A].signed_ok == 1
    assert c.signing_by_peer[B].bad_signature == 1
    assert c.signing_by_peer[C].unsigned_dropped == 2
    assert [v.sysid for v in ground.vehicles()] == [1]  # only the authentic vehicle
    body = c.signing_dict()
    assert body["by_peer"]["127.0.0.1:7003"]["unsigned_dropped"] == 2
    assert body["signed_ok"] == 1


def test_replay_of_the_same_bytes_from_the_same_or_another_port_is_dropped():
    """An accepted packet sent again is a replay; from a new source port too (the parsers
    of one link share the stream timestamp table)."""
    ground = _link(cfg())
    vehicle = _vehicle(cfg())
    buf = vehicle.encode(_hb())
    assert len(ground.feed_datagram(buf, A)) == 1
    assert ground.feed_datagram(buf, A) == []
    assert ground.feed_datagram(buf, B) == []
    c = ground.counters
    assert (c.signed_ok, c.replayed) == (1, 2)
    assert c.signing_by_peer[A].replayed == 1 and c.signing_by_peer[B].replayed == 1
    # the genuine stream goes on
    assert len(ground.feed_datagram(vehicle.encode(_hb()), A)) == 1


def test_replay_into_another_link_made_with_the_same_config_is_dropped():
    """One planner, several links, one key: a packet heard on one link and replayed into
    another is still a replay (the config's stream table is shared)."""
    shared = cfg()
    one, two = _link(shared), _link(shared)
    vehicle = _vehicle(cfg())
    buf = vehicle.encode(_hb())
    assert len(one.feed_datagram(buf, A)) == 1
    assert two.feed_datagram(buf, B) == []
    assert two.counters.replayed == 1


def test_a_recording_over_a_minute_old_is_a_replay_even_on_a_fresh_link():
    """A new stream whose timestamp is more than a minute behind our clock is refused."""
    old = _vehicle(cfg(t=NOW - 120.0)).encode(_hb())
    recent = _vehicle(cfg(t=NOW - 30.0)).encode(_hb())
    ground = _link(cfg())
    assert ground.feed_datagram(old, A) == []
    assert ground.counters.replayed == 1
    assert len(ground.feed_datagram(recent, B)) == 1


def test_a_restarted_sender_is_ahead_of_its_previous_life():
    """Same link id and sysid after a restart: its timestamps start at the (later) wall
    clock, so the receiver takes them; a sender whose clock had not moved would not be."""
    ground = _link(cfg())
    vehicle = LinkConfig(source_system=1, source_component=1)
    before = MavlinkLink("udpin:127.0.0.1:0", vehicle, signing=SigningConfig(KEY, clock(NOW)),
                         link_id=9)
    for _ in range(5):
        assert ground.feed_datagram(before.encode(_hb()), A)
    after = MavlinkLink("udpin:127.0.0.1:0", vehicle, signing=SigningConfig(KEY, clock(NOW + 1)),
                        link_id=9)
    ground.feed_datagram(after.encode(_hb()), B)  # (the registry sees a sysid clash: B is new)
    assert ground.counters.signed_ok == 6
    stuck = MavlinkLink("udpin:127.0.0.1:0", vehicle, signing=SigningConfig(KEY, clock(NOW)),
                        link_id=9)
    ground.feed_datagram(stuck.encode(_hb()), C)
    assert ground.counters.replayed == 1 and ground.counters.signed_ok == 6


def test_a_forged_far_future_timestamp_does_not_poison_the_stream():
    """pymavlink's own check records a stream's timestamp before checking the signature;
    ours checks the signature first, so a wrong-key packet claiming the vehicle's stream
    with the largest timestamp does not make the genuine packets look old."""
    ground = _link(cfg())
    vehicle = _vehicle(cfg())
    assert ground.feed_datagram(vehicle.encode(_hb()), A)
    forged = bytearray(vehicle.encode(_hb()))
    forged[-12:-6] = struct.pack("<IH", 0xFFFFFFFF, 0xFFFF)  # timestamp 2^48 - 1, bad signature
    assert ground.feed_datagram(bytes(forged), B) == []
    assert ground.counters.bad_signature == 1
    assert len(ground.feed_datagram(vehicle.encode(_hb()), A)) == 1
    assert ground.counters.signed_ok == 2


def test_radio_status_passes_unsigned_and_is_counted():
    """RADIO_STATUS (a SiK radio's own, never signed) passes; RADIO (166) is outside the
    common dialect, so it is an unknown message, never routed, either way."""
    ground = _link(cfg())
    plain = m2.MAVLink(None, srcSystem=51, srcComponent=68)
    radio_status = m2.MAVLink_radio_status_message(200, 190, 90, 10, 8, 0, 0).pack(plain)
    ground.feed_datagram(radio_status, A)
    ground.feed_datagram(radio_status, A)
    assert ground.counters.unsigned_allowed == 2 and ground.counters.signing_dropped == 0
    assert ground.counters.messages_received == 2
    assert ground.counters.signing_by_peer[A].unsigned_allowed == 2
    assert 166 in cfg().allow_unsigned and 109 in cfg().allow_unsigned


def test_stock_pymavlink_signing_interoperates():
    """A pymavlink MAVLink object signing as mavutil's ``setup_signing`` sets it up
    verifies our packets with pymavlink's own check, and we accept its packets."""
    peer = m2.MAVLink(None, srcSystem=1, srcComponent=1)
    peer.signing.secret_key = KEY
    peer.signing.sign_outgoing = True
    peer.signing.link_id = 3
    peer.signing.timestamp = wall_timestamp(clock())
    ground = _link(cfg())
    assert len(ground.feed_datagram(_hb().pack(peer), A)) == 1
    ours = ground.encode(ground.heartbeat_message())
    msgs = peer.parse_buffer(ours)
    assert msgs and msgs[0].get_type() == "HEARTBEAT" and msgs[0]._signed
    assert peer.signing.goodsig_count == 1


def test_setup_signing_is_never_sent_nor_logged(tmp_path):
    """SETUP_SIGNING carries a key in the clear: the link refuses to send it and never
    writes a received one to the tlog (nor routes it)."""
    path = tmp_path / "link.tlog"
    ground = _link(cfg(), tlog=TlogWriter(str(path), now=clock()))
    secret = list(HEXKEY)
    with pytest.raises(ValueError, match="SETUP_SIGNING"):
        ground.send(m2.MAVLink_setup_signing_message(1, 1, secret, 5))
    vehicle = _vehicle(cfg())
    assert ground.feed_datagram(vehicle.encode(m2.MAVLink_setup_signing_message(255, 190, secret, 5)), A) == []
    assert ground.feed_datagram(vehicle.encode(_hb()), A)
    ground.tlog.close()
    data = path.read_bytes()
    assert data and HEXKEY not in data and KEY not in data


def test_unsigned_link_is_unchanged():
    """Without a key nothing is checked or counted (and a signed packet still decodes)."""
    ground = _link(None)
    assert ground.signing is None
    assert ground.feed_datagram(_vehicle(None).encode(_hb()), A)
    assert ground.feed_datagram(_vehicle(cfg(), sysid=2).encode(_hb()), B)
    assert ground.counters.signing_dropped == 0 and ground.counters.signed_ok == 0
