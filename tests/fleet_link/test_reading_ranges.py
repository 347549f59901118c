"""The reading collector's value checks (issue 10, item 3): a non-finite value is
undecodable, a value outside its kind's range is dropped and counted, and neither uses
up the reading's duplicate key."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as m2

from fleet_link.errors import ReadingDecodeError
from fleet_link.readings import (
    Reading,
    ReadingCollector,
    ReadingKind,
    decode_reading,
    encode_reading,
)

RANGES = {ReadingKind.HAZARD: (0.0, 250.0), ReadingKind.CLEANING: (0.0, 1.0)}


def _wire(reading: Reading, sysid: int = 1):
    """``reading`` packed and parsed back, as the link hands it over."""
    buf = encode_reading(reading).pack(m2.MAVLink(None, srcSystem=sysid, srcComponent=1))
    return m2.MAVLink(None).parse_buffer(buf)[0]


def _raw_value(value: float):
    """A hazfleet reading whose data[5] is ``value`` (NaN and inf included)."""
    data = [0.0] * 58
    data[:7] = [1.0, 7.0, 1.0, 0.0, 1.0, value, 0.0]
    msg = m2.MAVLink_debug_float_array_message(0, b"HZFLEET", 1, data)
    buf = msg.pack(m2.MAVLink(None, srcSystem=1, srcComponent=1))
    return m2.MAVLink(None).parse_buffer(buf)[0]


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_values_are_undecodable(value):
    with pytest.raises(ReadingDecodeError, match="not finite"):
        decode_reading(_raw_value(value))
    col = ReadingCollector(value_ranges=RANGES)
    col.register_mission(1, 7, {1: 0})
    assert col.accept_message(_raw_value(value)) is None
    assert col.counters.undecodable == 1 and col.counters.accepted == 0


@pytest.mark.parametrize("kind,value", [(ReadingKind.HAZARD, -0.5), (ReadingKind.HAZARD, 1e6),
                                        (ReadingKind.HAZARD, 250.001),
                                        (ReadingKind.CLEANING, 2.0),
                                        (ReadingKind.CLEANING, -1.0)])
def test_out_of_range_values_are_counted_and_do_not_use_up_the_key(kind, value):
    """A reading outside its range is dropped (out_of_range, part of dropped); the same
    reading with a plausible value is accepted afterwards, not taken for a duplicate."""
    col = ReadingCollector(value_ranges=RANGES)
    col.register_mission(1, 7, {1: 0})
    bad = Reading(kind, 7, 1, 0, 1, value)
    assert col.accept_message(_wire(bad)) is None
    assert col.counters.out_of_range == 1 and col.counters.dropped == 1
    good = Reading(kind, 7, 1, 0, 1, 1.0)
    got = col.accept_message(_wire(good))
    assert got is not None and got.reading.value == 1.0
    assert col.counters.accepted == 1 and col.counters.duplicates == 0
    assert col.readings == (got,)


def test_without_ranges_every_finite_value_is_accepted_as_before():
    """No value_ranges (the default): the collector attributes, the mission machine judges."""
    col = ReadingCollector()
    col.register_mission(1, 7, {1: 0, 2: 1})
    assert col.accept_message(_wire(Reading(ReadingKind.HAZARD, 7, 1, 0, 1, -3.0)))
    assert col.accept_message(_wire(Reading(ReadingKind.HAZARD, 7, 2, 1, 1, 1e6)))
    assert col.counters.out_of_range == 0 and col.counters.accepted == 2
