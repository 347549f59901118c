"""Tests for fleet_link.readings: the DEBUG_FLOAT_ARRAY convention and attribution."""

import random

import pytest
from pymavlink.dialects.v20 import common as m2

from fleet_link.errors import ReadingDecodeError
from fleet_link.readings import (
    READING_NAME,
    Reading,
    ReadingCollector,
    ReadingKind,
    decode_reading,
    encode_reading,
    is_reading_message,
)

SEQ_TO_SITE = {1: 10, 2: 11, 3: 12, 4: 13}


def _wire(msg, sysid=7):
    """Encode ``msg`` as vehicle ``sysid`` and decode it again (what the link delivers)."""
    enc = m2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    dec = m2.MAVLink(None)
    return dec.parse_buffer(msg.pack(enc))[0]


def _reading(seq, site=None, value=0.5, round_=0, visit=0, mission_id=4242, kind=ReadingKind.HAZARD):
    return Reading(kind, mission_id, seq, SEQ_TO_SITE.get(seq, 0) if site is None else site,
                   round_, value, visit, time_usec=1000 + seq)


def test_encode_decode_over_the_wire():
    """A reading survives encode -> MAVLink 2 bytes -> decode exactly (value as float32)."""
    r = _reading(3, value=0.25, round_=2, visit=1)
    msg = _wire(encode_reading(r))
    assert msg.get_type() == "DEBUG_FLOAT_ARRAY" and is_reading_message(msg)
    assert msg.array_id == 1
    assert decode_reading(msg) == r


def test_decode_rejects_foreign_and_bad_layout():
    """Another name, an unknown array_id, a bad version or a fractional seq do not decode."""
    good = encode_reading(_reading(1))
    other = m2.MAVLink_debug_float_array_message(0, b"OTHER", 1, [1.0] * 58)
    with pytest.raises(ReadingDecodeError):
        decode_reading(_wire(other))
    bad_id = m2.MAVLink_debug_float_array_message(0, READING_NAME.encode(), 9, list(good.data))
    with pytest.raises(ReadingDecodeError, match="array_id"):
        decode_reading(_wire(bad_id))
    data = list(good.data)
    data[0] = 2.0
    with pytest.raises(ReadingDecodeError, match="version"):
        decode_reading(_wire(m2.MAVLink_debug_float_array_message(0, READING_NAME.encode(), 1, data)))
    data = list(good.data)
    data[2] = 1.5
    with pytest.raises(ReadingDecodeError, match="seq"):
        decode_reading(_wire(m2.MAVLink_debug_float_array_message(0, READING_NAME.encode(), 1, data)))


def test_encode_refuses_unrepresentable_mission_id():
    """A mission id that float32 cannot carry exactly is refused at encode time."""
    with pytest.raises(ReadingDecodeError):
        encode_reading(_reading(1, mission_id=2**24 + 1))


def test_attribution_with_loss_duplicates_and_reordering():
    """Shuffled, duplicated, partly lost readings attribute to exactly the right sites."""
    rng = random.Random(1234)
    col = ReadingCollector()
    col.register_mission(7, 4242, SEQ_TO_SITE)
    sent = [_reading(seq, value=seq / 10) for seq in SEQ_TO_SITE]
    lost = sent[1]
    stream = [r for r in sent if r is not lost] * 3  # every surviving reading thrice
    rng.shuffle(stream)
    for r in stream:
        col.accept_message(_wire(encode_reading(r)))
    accepted = {a.site_id: a.reading.value for a in col.readings}
    assert accepted == pytest.approx({10: 0.1, 12: 0.3, 13: 0.4})
    assert col.counters.accepted == 3 and col.counters.duplicates == 6
    assert col.missing_sites(7, 4242, 0) == {11}


def test_unattributable_readings_dropped_and_counted():
    """Unknown mission, non-sensing seq, disagreeing site and wrong sysid are dropped, counted."""
    col = ReadingCollector()
    col.register_mission(7, 4242, SEQ_TO_SITE)
    assert col.accept(_reading(1, mission_id=999), 7) is None
    assert col.accept(_reading(9, site=10), 7) is None
    assert col.accept(_reading(2, site=12), 7) is None  # map says seq 2 is site 11
    assert col.accept(_reading(1), 8) is None  # mission belongs to sysid 7
    c = col.counters
    assert (c.unknown_mission, c.not_sensing_seq, c.site_mismatch, c.accepted) == (2, 1, 1, 0)
    assert c.dropped == 4 and col.readings == ()


def test_repeat_visit_and_new_round_are_not_duplicates():
    """The same seq in a later round or on a second visit is a new reading, not a duplicate."""
    col = ReadingCollector()
    col.register_mission(7, 4242, SEQ_TO_SITE)
    assert col.accept(_reading(1), 7) is not None
    assert col.accept(_reading(1, visit=1), 7) is not None
    assert col.accept(_reading(1, round_=1), 7) is not None
    assert col.accept(_reading(1, kind=ReadingKind.CLEANING), 7) is not None
    assert col.accept(_reading(1), 7) is None
    assert col.counters.accepted == 4 and col.counters.duplicates == 1
    assert len(col.by_site()[10]) == 4


def test_garbled_reading_counted_undecodable():
    """A hazfleet-named array that does not decode is counted undecodable, not attributed."""
    col = ReadingCollector()
    col.register_mission(7, 4242, SEQ_TO_SITE)
    bad = m2.MAVLink_debug_float_array_message(0, READING_NAME.encode(), 1, [float("nan")] * 58)
    assert col.accept_message(_wire(bad)) is None
    assert col.counters.undecodable == 1
    # a message that is not ours at all is ignored without counting
    assert col.accept_message(_wire(m2.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3))) is None
    assert col.counters.dropped == 1
