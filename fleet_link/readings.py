"""Hazard readings (UAVs) and cleaning reports (rovers) over standard MAVLink.

Carrier: DEBUG_FLOAT_ARRAY (id 350) -- see ``docs/mavlink-conventions.md``.

* ``name`` = ``"HZFLEET"`` (fixed; anything else is not ours and is ignored)
* ``array_id`` = 1 for a hazard reading, 2 for a cleaning report
* ``time_usec`` = the vehicle's timestamp of the measurement
* ``data[0..6]`` = ``[version, mission_id, mission_seq, site_id, round, value, visit]``,
  ``data[7..8]`` = the value's float32 residuals (optional: zero from a sender that
  does not fill them), the rest zero. ``version`` is 1. The value read is
  ``data[5] + data[7] + data[8]`` in double precision: a double split into three
  float32 parts comes back exactly, so a reading's value survives the float32
  carrier bit for bit (a plain float32 would perturb beliefs in the 8th digit).

``mission_id`` identifies the uploaded mission (an integer 1..2**24-1, exact
in float32); :func:`mission_id_for_items` derives one from the items so a
vehicle can compute it from its stored mission too. ``mission_seq`` is the seq
*as stored on the vehicle* of the NAV item at which the measurement was made
(what MISSION_ITEM_REACHED reports). ``site_id`` is the site the vehicle
believes it is at; ``round`` the planning round; ``visit`` counts visits of the
same seq within one mission run (0 for the first), so a repeated visit is
not mistaken for a duplicate.

Attribution (:class:`ReadingCollector`) uses only the ground's own record of
the uploaded mission (mission id -> seq -> site). A reading is accepted when
its mission id is registered *for the sysid that sent it*, its seq is a
sensing item of that mission, and its site id agrees with the map; anything
else is dropped and counted, never guessed. Duplicates (same sysid, kind,
mission, seq, round, visit) are dropped and counted; order does not matter.
"""

from __future__ import annotations

import enum
import math
import struct
import zlib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.errors import ReadingDecodeError
from fleet_link.mission.items import MissionItem

__all__ = [
    "READING_NAME",
    "READING_VERSION",
    "MAX_MISSION_ID",
    "ReadingKind",
    "Reading",
    "AttributedReading",
    "CollectorCounters",
    "ReadingCollector",
    "encode_reading",
    "decode_reading",
    "is_reading_message",
    "mission_id_for_items",
]

READING_NAME = "HZFLEET"
READING_VERSION = 1
MAX_MISSION_ID = 2**24 - 1  # integers up to 2**24 are exact in float32
_DATA_LEN = 58


class ReadingKind(enum.IntEnum):
    """DEBUG_FLOAT_ARRAY.array_id values."""

    HAZARD = 1
    CLEANING = 2


@dataclass(frozen=True)
class Reading:
    """One decoded reading, as the vehicle reported it."""

    kind: ReadingKind
    mission_id: int
    seq: int
    site_id: int
    round: int
    value: float
    visit: int = 0
    time_usec: int = 0


@dataclass(frozen=True)
class AttributedReading:
    """A reading the collector accepted: attributed to ``site_id`` of vehicle ``sysid``."""

    sysid: int
    site_id: int
    reading: Reading


def _exact_f32_int(value: int, what: str, hi: int) -> float:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= hi:
        raise ReadingDecodeError(f"{what} must be an integer in 0..{hi}, got {value!r}")
    return float(value)


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _split_f32(value: float) -> tuple[float, float, float]:
    """``value`` as three float32 parts whose double-precision sum is ``value`` (exact
    for doubles well inside float32's range, as readings are)."""
    try:
        hi = _f32(value)
    except OverflowError:  # beyond float32: let the message encoder complain as before
        return value, 0.0, 0.0
    r1 = value - hi
    mid = _f32(r1)
    lo = _f32(r1 - mid)
    return hi, mid, lo


def encode_reading(reading: Reading, target_system: int = 0, target_component: int = 0):
    """The DEBUG_FLOAT_ARRAY message carrying ``reading`` (for vehicles and the simulator).

    Raises :class:`ReadingDecodeError` if an integer field does not fit exactly in float32.
    """
    del target_system, target_component  # DEBUG_FLOAT_ARRAY is a broadcast message
    data = [0.0] * _DATA_LEN
    data[0] = float(READING_VERSION)
    data[1] = _exact_f32_int(reading.mission_id, "mission_id", MAX_MISSION_ID)
    data[2] = _exact_f32_int(reading.seq, "seq", 65535)
    data[3] = _exact_f32_int(reading.site_id, "site_id", MAX_MISSION_ID)
    data[4] = _exact_f32_int(reading.round, "round", MAX_MISSION_ID)
    if not math.isfinite(reading.value):
        raise ReadingDecodeError(f"value must be finite, got {reading.value!r}")
    data[5], data[7], data[8] = _split_f32(float(reading.value))
    data[6] = _exact_f32_int(reading.visit, "visit", 65535)
    return mavlink2.MAVLink_debug_float_array_message(
        time_usec=int(reading.time_usec),
        name=READING_NAME.encode("ascii"),
        array_id=int(reading.kind),
        data=data,
    )


def _name_of(msg) -> str:
    name = msg.name
    if isinstance(name, bytes):
        name = name.decode("ascii", errors="replace")
    return name.rstrip("\x00")


def is_reading_message(msg) -> bool:
    """True for a DEBUG_FLOAT_ARRAY named :data:`READING_NAME` (whatever its content)."""
    return msg.get_type() == "DEBUG_FLOAT_ARRAY" and _name_of(msg) == READING_NAME


def _as_int(value: float, what: str) -> int:
    if not math.isfinite(value) or value != int(value) or value < 0:
        raise ReadingDecodeError(f"{what} is not a non-negative integer: {value!r}")
    return int(value)


def decode_reading(msg) -> Reading:
    """Decode a hazfleet DEBUG_FLOAT_ARRAY. Raises :class:`ReadingDecodeError`."""
    if not is_reading_message(msg):
        raise ReadingDecodeError(f"not a {READING_NAME} DEBUG_FLOAT_ARRAY: {msg.get_type()}")
    try:
        kind = ReadingKind(int(msg.array_id))
    except ValueError:
        raise ReadingDecodeError(f"unknown array_id {msg.array_id}") from None
    data = list(msg.data)
    if len(data) < 7:
        raise ReadingDecodeError("data too short")
    version = _as_int(data[0], "version")
    if version != READING_VERSION:
        raise ReadingDecodeError(f"unsupported reading version {version}")
    value = float(data[5])
    if len(data) >= 9:
        value = value + float(data[7]) + float(data[8])
    if not math.isfinite(value):
        raise ReadingDecodeError(f"value is not finite: {value!r}")
    return Reading(
        kind=kind,
        mission_id=_as_int(data[1], "mission_id"),
        seq=_as_int(data[2], "seq"),
        site_id=_as_int(data[3], "site_id"),
        round=_as_int(data[4], "round"),
        value=value,
        visit=_as_int(data[6], "visit"),
        time_usec=int(msg.time_usec),
    )


def mission_id_for_items(items: Iterable[MissionItem]) -> int:
    """A deterministic mission id (1..2**24-1) from the items' content (CRC-32 based).

    Packs each item's seq, frame, command, params (float32), x, y and z; a
    vehicle holding the same mission computes the same id.
    """
    crc = 0
    for it in items:
        crc = zlib.crc32(
            struct.pack(
                "<HBHffffiif",
                it.seq,
                it.frame,
                it.command,
                it.param1,
                it.param2,
                it.param3,
                it.param4,
                it.x,
                it.y,
                it.z,
            ),
            crc,
        )
    return (crc % MAX_MISSION_ID) + 1


@dataclass
class CollectorCounters:
    """Why readings were accepted or dropped."""

    accepted: int = 0
    duplicates: int = 0
    undecodable: int = 0
    unknown_mission: int = 0
    not_sensing_seq: int = 0
    site_mismatch: int = 0
    out_of_range: int = 0  # attributable, but the value is outside its kind's range

    @property
    def dropped(self) -> int:
        """All readings not accepted (duplicates included)."""
        return (
            self.duplicates
            + self.undecodable
            + self.unknown_mission
            + self.not_sensing_seq
            + self.site_mismatch
            + self.out_of_range
        )


@dataclass
class _MissionRecord:
    sysid: int
    seq_to_site: dict[int, int]
    kinds: frozenset[ReadingKind]


@dataclass
class ReadingCollector:
    """Attributes readings to sites; pure (no I/O, no clock).

    Register each uploaded mission with :meth:`register_mission`, then feed
    every DEBUG_FLOAT_ARRAY (or decoded :class:`Reading`) with its source
    sysid to :meth:`accept_message` / :meth:`accept`.

    ``value_ranges`` (optional): for each kind listed, the closed interval
    ``(low, high)`` its values must lie in, e.g. ``{ReadingKind.HAZARD: (0.0, 250.0),
    ReadingKind.CLEANING: (0.0, 1.0)}``; a reading outside it (NaN never gets this far:
    :func:`decode_reading` refuses non-finite values) is dropped and counted in
    :attr:`CollectorCounters.out_of_range`, and does not use up its duplicate key.
    """

    counters: CollectorCounters = field(default_factory=CollectorCounters)
    value_ranges: Mapping[ReadingKind, tuple[float, float]] = field(default_factory=dict)
    _missions: dict[tuple[int, int], _MissionRecord] = field(default_factory=dict)
    _seen: set[tuple] = field(default_factory=set)
    _accepted: list[AttributedReading] = field(default_factory=list)

    def register_mission(
        self,
        sysid: int,
        mission_id: int,
        seq_to_site: Mapping[int, int],
        kinds: Iterable[ReadingKind] = (ReadingKind.HAZARD, ReadingKind.CLEANING),
    ) -> None:
        """Record that ``sysid`` flies mission ``mission_id`` with sensing items ``seq_to_site``."""
        if not 1 <= mission_id <= MAX_MISSION_ID:
            raise ValueError(f"mission_id {mission_id} outside 1..{MAX_MISSION_ID}")
        self._missions[(sysid, mission_id)] = _MissionRecord(
            sysid, dict(seq_to_site), frozenset(kinds)
        )

    def accept_message(self, msg, sysid: int | None = None) -> AttributedReading | None:
        """Decode and :meth:`accept` a message; non-hazfleet messages return None uncounted."""
        if not is_reading_message(msg):
            return None
        try:
            reading = decode_reading(msg)
        except ReadingDecodeError:
            self.counters.undecodable += 1
            return None
        return self.accept(reading, msg.get_srcSystem() if sysid is None else sysid)

    def accept(self, reading: Reading, sysid: int) -> AttributedReading | None:
        """Attribute ``reading`` from ``sysid`` or drop (and count) it."""
        record = self._missions.get((sysid, reading.mission_id))
        if record is None or reading.kind not in record.kinds:
            self.counters.unknown_mission += 1
            return None
        site = record.seq_to_site.get(reading.seq)
        if site is None:
            self.counters.not_sensing_seq += 1
            return None
        if site != reading.site_id:
            self.counters.site_mismatch += 1
            return None
        bounds = self.value_ranges.get(reading.kind)
        if bounds is not None and not (
            math.isfinite(reading.value) and bounds[0] <= reading.value <= bounds[1]
        ):
            self.counters.out_of_range += 1
            return None
        key = (sysid, reading.kind, reading.mission_id, reading.seq, reading.round, reading.visit)
        if key in self._seen:
            self.counters.duplicates += 1
            return None
        self._seen.add(key)
        self.counters.accepted += 1
        out = AttributedReading(sysid, site, reading)
        self._accepted.append(out)
        return out

    @property
    def readings(self) -> tuple[AttributedReading, ...]:
        """Accepted readings in arrival order."""
        return tuple(self._accepted)

    def by_site(self) -> dict[int, list[AttributedReading]]:
        """Accepted readings grouped by site id, each list sorted by (round, seq, visit)."""
        out: dict[int, list[AttributedReading]] = {}
        for r in self._accepted:
            out.setdefault(r.site_id, []).append(r)
        for lst in out.values():
            lst.sort(key=lambda a: (a.reading.round, a.reading.seq, a.reading.visit))
        return out

    def missing_sites(self, sysid: int, mission_id: int, round_: int) -> set[int]:
        """Sites of a registered mission without an accepted reading in ``round_`` (lost packets)."""
        record = self._missions.get((sysid, mission_id))
        if record is None:
            return set()
        have = {
            r.site_id
            for r in self._accepted
            if r.sysid == sysid
            and r.reading.mission_id == mission_id
            and r.reading.round == round_
        }
        return set(record.seq_to_site.values()) - have
