"""Seeded fuzzers of hostile input (issue 10, item 3), shared by the tests and the benchmark.

Targets:

* :func:`fuzz_link` -- bytes into :meth:`fleet_link.link.MavlinkLink.feed_datagram`
  (no socket), with a ReadingCollector and a VehicleClient listening: nothing
  raises, the counters account for every datagram, and a valid packet right after
  each junk datagram from the same peer still decodes (and is routed only when
  that peer owns the sysid).
* :func:`fuzz_vehicle` -- random but decodable messages of every common-dialect
  type into the pure :meth:`sitl_sim.vehicle.SimVehicle.receive` (copter and rover,
  PX4 and ArduPilot), timers run in between: no error is logged or counted, every
  message the vehicle sends still packs, its timers and position stay finite.
* :func:`fuzz_sim_runtime` -- the same junk as the link's over loopback UDP into a
  :class:`sitl_sim.runtime.SimRuntime` on a :class:`~sitl_sim.clock.VirtualClock`:
  every datagram is counted, and the vehicle still answers a command afterwards.
* :func:`fuzz_planner` -- a running planner (a ``hazfleet rehearse`` of scenario 1:
  SimFleet, PlannerService, Zenoh bus) whose links get junk while the mission flies:
  over UDP from an attacker's socket (everything, spoofed sysids of the fleet
  included) and, as a broken radio, in the vehicles' own names (bytes that can hold
  no valid packet). The mission must end with the headless engine's rounds.

Every fuzzer takes a :class:`Budget` (cases, or seconds: the benchmark) and a seed
(``numpy.random.Generator``), and returns a :class:`FuzzReport` of what it tried
(cases per kind) and what failed. A failure is a string naming the case; the
tests assert there are none.
"""

from __future__ import annotations

import asyncio
import logging
import math
import socket
import struct
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as m2

__all__ = [
    "Budget", "FuzzReport", "JunkMaker", "random_message", "raw_v2", "fuzz_link",
    "fuzz_vehicle", "fuzz_sim_runtime", "fuzz_planner", "MESSAGE_CLASSES", "ErrorLogCatcher",
]

#: every message class of the common dialect, by id
MESSAGE_CLASSES: dict[int, type] = dict(sorted(m2.mavlink_map.items()))
_CMD_IDS = sorted(m2.enums["MAV_CMD"].keys())
_INT_RANGES = {"b": (-(2**7), 2**7 - 1), "B": (0, 2**8 - 1), "h": (-(2**15), 2**15 - 1),
               "H": (0, 2**16 - 1), "i": (-(2**31), 2**31 - 1), "I": (0, 2**32 - 1),
               "q": (-(2**63), 2**63 - 1), "Q": (0, 2**64 - 1)}
_F32_MAX = 3.4028234663852886e38
_SPECIAL = (0.0, -0.0, math.nan, math.inf, -math.inf, 1e-45, _F32_MAX, -_F32_MAX, 1.0, -1.0,
            0.5, 1e7, -1e7, 65535.0, 65536.0, 2.0**24, 2.0**31, 1e30, -1e30)
MAX_UDP = 65507


@dataclass(frozen=True)
class Budget:
    """How much to try: ``cases`` (deterministic, the tests) or ``seconds`` (the benchmark)."""

    cases: int | None = None
    seconds: float | None = None

    def __post_init__(self) -> None:
        if (self.cases is None) == (self.seconds is None):
            raise ValueError("give exactly one of cases and seconds")

    def running(self, done: int, started: float) -> bool:
        if self.cases is not None:
            return done < self.cases
        return time.monotonic() - started < float(self.seconds or 0.0)


@dataclass
class FuzzReport:
    """What one fuzzer tried (cases per kind of input) and what failed."""

    target: str
    cases: int = 0
    kinds: Counter = field(default_factory=Counter)
    failures: list[str] = field(default_factory=list)
    counters: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0

    def fail(self, what: str) -> None:
        if len(self.failures) < 50:  # keep the first ones: they name the cases
            self.failures.append(what)

    def line(self) -> str:
        if len(self.kinds) > 30:  # e.g. every message type of the dialect
            counts = sorted(self.kinds.values())
            kinds = f"{len(self.kinds)} kinds, {counts[0]}..{counts[-1]} cases each"
        else:
            kinds = ", ".join(f"{k} {n}" for k, n in sorted(self.kinds.items()))
        return (f"{self.target}: {self.cases} cases in {self.seconds:.1f} s, "
                f"{len(self.failures)} failure(s) [{kinds}]")


class ErrorLogCatcher(logging.Handler):
    """Collects ERROR (and worse) records of the given loggers while installed."""

    def __init__(self, *names: str) -> None:
        super().__init__(logging.ERROR)
        self.names = names
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)

    def __enter__(self) -> ErrorLogCatcher:
        for name in self.names:
            logging.getLogger(name).addHandler(self)
        return self

    def __exit__(self, *exc: object) -> None:
        for name in self.names:
            logging.getLogger(name).removeHandler(self)

    def take(self) -> list[str]:
        out = [f"{r.name}: {r.getMessage()[:200]}"
               + (f" ({r.exc_info[0].__name__}: {r.exc_info[1]})" if r.exc_info and r.exc_info[1]
                  else "")
               for r in self.records]
        self.records.clear()
        return out


def _ints(obj: Any, prefix: str = "") -> dict[str, int]:
    """The integer counters of a counters dataclass (others, e.g. per-peer dicts, skipped)."""
    return {f"{prefix}{k}": v for k, v in vars(obj).items()
            if isinstance(v, int) and not isinstance(v, bool)}


# ----------------------------------------------------------------------------- messages


def _field_layout(cls: type) -> list[tuple[str, str, int]]:
    """(name, struct format char, array length) of each field, in wire order."""
    fmt = cls.native_format.decode() if isinstance(cls.native_format, bytes | bytearray) \
        else str(cls.native_format)
    chars = fmt.lstrip("<")
    return list(zip(cls.ordered_fieldnames, chars, cls.array_lengths))


def _random_float(rng: np.random.Generator, char: str) -> float:
    r = rng.random()
    if r < 0.3:
        return float(_SPECIAL[rng.integers(len(_SPECIAL))])
    if r < 0.6:
        return float(rng.normal(0.0, 100.0))
    if r < 0.8:
        return float(rng.uniform(-1.0, 1.0) * 10.0 ** rng.integers(-3, 12))
    if char == "d" and r < 0.9:
        return float(rng.choice([1e300, -1e300, 1e-300]))
    return float(rng.integers(-5, 1000))


def _random_int(rng: np.random.Generator, char: str) -> int:
    lo, hi = _INT_RANGES[char]
    r = rng.random()
    if r < 0.25:
        return int(rng.choice([lo, hi, 0, 1, min(hi, 2), max(lo, -1)]))
    if r < 0.6:
        return int(min(hi, max(lo, int(rng.integers(0, 20)))))
    # uniform over the range (numpy cannot draw 64-bit unsigned ranges in one call)
    span = hi - lo
    return lo + int.from_bytes(rng.bytes(8), "little") % (span + 1)


def _field_value(rng: np.random.Generator, name: str, char: str, length: int,
                 msgname: str, target: int | None) -> Any:
    if char == "c":
        n = int(rng.integers(0, length + 1)) if length else 1
        if msgname == "DEBUG_FLOAT_ARRAY" and name == "name" and rng.random() < 0.6:
            return b"HZFLEET"
        if rng.random() < 0.5:
            return bytes(rng.integers(32, 127, n, dtype=np.uint8))
        return rng.bytes(n)
    if length:
        if msgname == "DEBUG_FLOAT_ARRAY" and name == "data" and rng.random() < 0.5:
            data = [0.0] * length
            data[0] = 1.0  # a hazfleet reading layout with random fields
            for i in range(1, 9):
                data[i] = _random_float(rng, "f") if rng.random() < 0.5 else float(
                    rng.integers(0, 30))
            return data
        return [_one(rng, name, char, msgname, target) for _ in range(length)]
    return _one(rng, name, char, msgname, target)


def _one(rng: np.random.Generator, name: str, char: str, msgname: str,
         target: int | None) -> Any:
    if char in "fd":
        if char == "f":
            x = _random_float(rng, char)
            return x if not math.isfinite(x) or abs(x) <= _F32_MAX else math.copysign(_F32_MAX, x)
        return _random_float(rng, char)
    if target is not None and name == "target_system" and rng.random() < 0.75:
        return target
    if name == "target_component" and rng.random() < 0.6:
        return int(rng.choice([0, 1]))
    if name == "command" and msgname.startswith("COMMAND") and rng.random() < 0.85:
        return int(_CMD_IDS[rng.integers(len(_CMD_IDS))])
    if name == "mission_type" and rng.random() < 0.7:
        return 0
    if name in ("seq", "count", "start_index", "end_index") and rng.random() < 0.7:
        return int(rng.integers(0, 8))
    return _random_int(rng, char)


def random_message(rng: np.random.Generator, cls: type | None = None,
                   target: int | None = None, exclude: frozenset[int] = frozenset()) -> Any:
    """A message of ``cls`` (default: any common-dialect type) with random field values:
    edge integers, NaN/inf/huge floats, random strings; ``target`` biases
    ``target_system`` (and command ids, mission seqs) towards what a vehicle handles."""
    if cls is None:
        ids = [i for i in MESSAGE_CLASSES if i not in exclude]
        cls = MESSAGE_CLASSES[ids[rng.integers(len(ids))]]
    kwargs = {name: _field_value(rng, name, char, length, cls.msgname, target)
              for name, char, length in _field_layout(cls)}
    return cls(**{k: kwargs[k] for k in cls.fieldnames})


def raw_v2(msgid: int, payload: bytes, *, sysid: int = 1, compid: int = 1, seq: int = 0,
           crc_extra: int | None = None, incompat: int = 0, compat: int = 0,
           signature: bytes = b"") -> bytes:
    """A MAVLink 2 frame with a correct CRC (for ``crc_extra``: the message's, by default)."""
    if crc_extra is None:
        cls = MESSAGE_CLASSES.get(msgid)
        crc_extra = cls.crc_extra if cls is not None else 0
    header = struct.pack("<BBBBBBBHB", 253, len(payload), incompat, compat, seq & 255,
                         sysid & 255, compid & 255, msgid & 0xFFFF, (msgid >> 16) & 255)
    crc = m2.x25crc(header[1:] + payload)
    crc.accumulate(bytes([crc_extra & 255]))
    return header + payload + struct.pack("<H", crc.crc) + signature


def pack(msg: Any, sysid: int, compid: int = 1, seq: int = 0, *, v1: bool = False) -> bytes:
    enc = m2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    enc.seq = seq & 255
    return msg.pack(enc, force_mavlink1=v1)


def heartbeat(sysid: int, compid: int = 1, *, mav_type: int = 2, autopilot: int = 12,
              seq: int = 0) -> bytes:
    return pack(m2.MAVLink_heartbeat_message(mav_type, autopilot, 0, 0, 4, 3), sysid, compid,
                seq)


def position(sysid: int, seq: int = 0) -> bytes:
    return pack(m2.MAVLink_global_position_int_message(1000, 473977420, 85455940, 488000,
                                                       10000, 0, 0, 0, 0), sysid, 1, seq)


class JunkMaker:
    """Hostile datagrams: random, mutated, spliced, CRC-valid random payloads, huge, empty.

    ``next()`` returns ``(kind, data)``. ``exclude``: message ids never produced
    valid (the runtime fuzzer leaves out SETUP_SIGNING, which provisions a key on a
    vehicle that has none, by design: after it, unsigned junk is refused). The CRC-valid random payloads walk through
    every common-dialect message id in turn (each with a random payload length,
    0..255, and a random sysid), so a budget of a few hundred such cases covers
    every id. ``max_len`` caps the huge ones (UDP carries at most 65507 bytes).
    """

    KINDS = ("random", "random_magic", "bitflip", "truncate", "splice", "concat", "length",
             "header", "crc_valid_random_payload", "random_fields", "mavlink1", "signed_flag",
             "unknown_msgid", "huge", "zero_length", "many_valid", "reading")

    def __init__(self, rng: np.random.Generator, *, max_len: int = 1 << 20,
                 sysids: tuple[int, ...] = (1,), target: int | None = None,
                 exclude: frozenset[int] = frozenset()) -> None:
        self.rng = rng
        self.exclude = exclude
        self.max_flips = 8
        self.target = sysids[0] if target is None else target
        self.max_len = max_len
        self.sysids = sysids
        self._ids = [i for i in MESSAGE_CLASSES if i not in exclude]
        self._next_id = 0
        self._seq = 0
        weights = np.ones(len(self.KINDS))
        weights[self.KINDS.index("crc_valid_random_payload")] = 4.0
        weights[self.KINDS.index("random_fields")] = 3.0
        weights[self.KINDS.index("huge")] = 0.1
        weights[self.KINDS.index("many_valid")] = 0.3
        weights[self.KINDS.index("reading")] = 2.0
        self._weights = weights / weights.sum()

    def _sysid(self) -> int:
        r = self.rng.random()
        if r < 0.5:
            return int(self.sysids[self.rng.integers(len(self.sysids))])
        if r < 0.55:
            return 0
        return int(self.rng.integers(1, 256))

    def valid(self) -> bytes:
        """A valid packet of a random message with random fields (a packing failure --
        e.g. a value pymavlink cannot encode -- falls back to a heartbeat)."""
        self._seq += 1
        try:
            return pack(random_message(self.rng, target=self.target, exclude=self.exclude), self._sysid(),
                        int(self.rng.integers(0, 256)), self._seq)
        except Exception:
            return heartbeat(self._sysid(), seq=self._seq)

    def crc_valid_random_payload(self) -> bytes:
        msgid = self._ids[self._next_id % len(self._ids)]
        self._next_id += 1
        n = int(self.rng.choice([0, 1, int(self.rng.integers(0, 256)), 255,
                                 MESSAGE_CLASSES[msgid].unpacker.size]))
        n = min(n, 255)
        return raw_v2(msgid, self.rng.bytes(n), sysid=self._sysid(),
                      compid=int(self.rng.integers(0, 256)), seq=int(self.rng.integers(256)))

    def next(self, kinds: tuple[str, ...] | None = None) -> tuple[str, bytes]:
        """One junk datagram, of one of ``kinds`` (default: any)."""
        rng = self.rng
        if kinds is None:
            kind = self.KINDS[rng.choice(len(self.KINDS), p=self._weights)]
        else:
            kind = kinds[int(rng.integers(len(kinds)))]
        if kind == "random":
            data = rng.bytes(int(rng.integers(1, 600)))
        elif kind == "random_magic":
            buf = bytearray(rng.bytes(int(rng.integers(1, 400))))
            for i in rng.integers(0, len(buf), size=max(1, len(buf) // 20)):
                buf[i] = int(rng.choice([0xFD, 0xFE]))
            data = bytes(buf)
        elif kind == "bitflip":
            buf = bytearray(self.valid())
            for _ in range(int(rng.integers(1, self.max_flips + 1))):
                i = int(rng.integers(len(buf)))
                buf[i] ^= 1 << int(rng.integers(8))
            data = bytes(buf)
        elif kind == "truncate":
            good = self.valid()
            data = good[: int(rng.integers(1, len(good)))]
        elif kind == "splice":
            a, b = self.valid(), self.valid()
            data = a[: int(rng.integers(1, len(a) + 1))] + b[int(rng.integers(0, len(b))):]
        elif kind == "concat":
            parts = [self.valid() if rng.random() < 0.6 else rng.bytes(int(rng.integers(1, 40)))
                     for _ in range(int(rng.integers(2, 8)))]
            data = b"".join(parts)
        elif kind == "length":
            buf = bytearray(self.valid())
            buf[1] = int(rng.integers(256))
            data = bytes(buf)
        elif kind == "header":
            buf = bytearray(self.valid())
            i = int(rng.integers(1, min(10, len(buf))))
            buf[i] = int(rng.integers(256))
            data = bytes(buf)
        elif kind == "crc_valid_random_payload":
            data = self.crc_valid_random_payload()
        elif kind == "random_fields":
            data = self.valid()
        elif kind == "mavlink1":
            try:
                data = pack(random_message(rng, target=self.target, exclude=self.exclude), self._sysid(), 1,
                            v1=True)
            except Exception:
                data = pack(m2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3), 1, 1, v1=True)
            if rng.random() < 0.5:  # and with a random payload, its CRC right
                data = bytearray(data)
                data[1] = min(255, int(rng.integers(0, 256)))
                data = bytes(data[:6]) + rng.bytes(data[1])
                cls = MESSAGE_CLASSES.get(data[5])
                if data[5] in self.exclude:
                    cls, data = None, bytes(data[:5]) + b"\x00" + data[6:]
                crc = m2.x25crc(data[1:])
                crc.accumulate(bytes([cls.crc_extra if cls else 0]))
                data += struct.pack("<H", crc.crc)
        elif kind == "signed_flag":
            cls = MESSAGE_CLASSES[self._ids[int(rng.integers(len(self._ids)))]]
            data = raw_v2(cls.id, rng.bytes(int(rng.integers(0, 60))), sysid=self._sysid(),
                          incompat=int(rng.choice([1, 0xFF, 2])), signature=rng.bytes(13))
        elif kind == "unknown_msgid":
            msgid = int(rng.integers(0, 2**24))
            while msgid in MESSAGE_CLASSES:
                msgid = int(rng.integers(0, 2**24))
            data = raw_v2(msgid, rng.bytes(int(rng.integers(0, 100))), sysid=self._sysid(),
                          crc_extra=int(rng.integers(256)))
        elif kind == "huge":
            data = rng.bytes(int(rng.choice([MAX_UDP, self.max_len])))
        elif kind == "zero_length":
            data = b""
        elif kind == "reading":  # a hazfleet reading, fields random (NaN, negative, absurd)
            data = [0.0] * 58
            data[0] = float(rng.choice([1.0, 1.0, 1.0, 2.0, math.nan]))
            for i in range(1, 9):
                data[i] = float(rng.integers(0, 8)) if rng.random() < 0.6 else _random_float(
                    rng, "f")
            if rng.random() < 0.5:
                data[1] = 5.0  # the registered mission of the fuzzed link
            data[5] = _random_float(rng, "f") if rng.random() < 0.7 else float(
                rng.uniform(0, 300))
            data = [x if not math.isfinite(x) or abs(x) <= _F32_MAX else math.inf for x in data]
            msg = m2.MAVLink_debug_float_array_message(
                int(rng.integers(0, 2**40)), b"HZFLEET", int(rng.choice([1, 2, 3, 0])), data)
            data = pack(msg, self._sysid(), 1, int(rng.integers(256)))
        else:  # many_valid: a datagram packed with valid packets
            one = self.valid()
            data = one * max(1, min(self.max_len, MAX_UDP) // (len(one) * 8))
        return kind, data[: self.max_len]


# ----------------------------------------------------------------------------- the link


def _count_setup_signing(data: bytes) -> int:
    parser = m2.MAVLink(None)
    parser.robust_parsing = True
    try:
        msgs = parser.parse_buffer(bytes(data)) or []
    except Exception:
        return 0
    return sum(1 for m in msgs if m.get_type() != "BAD_DATA" and m.get_msgId() == 256)


VEHICLE = ("127.0.0.1", 14550)
SPOOFER = ("127.0.0.2", 14550)


def fuzz_link(budget: Budget, seed: int = 0) -> FuzzReport:
    """Junk into ``MavlinkLink.feed_datagram`` from the vehicle's own address, a spoofer
    and many random addresses (more than the link keeps parsers for)."""
    from fleet_link.client import VehicleClient
    from fleet_link.driver import attach_reading_collector
    from fleet_link.link import MavlinkLink
    from fleet_link.readings import ReadingCollector

    rng = np.random.default_rng([seed, 0x4C494E4B])
    report = FuzzReport("link")
    clock = [0.0]
    link = MavlinkLink("udpin:127.0.0.1:0", now=lambda: clock[0])
    collector = ReadingCollector()
    collector.register_mission(1, 5, {1: 0, 2: 1, 3: 2, 4: 3, 5: 4})
    attach_reading_collector(link, collector)
    loop = asyncio.new_event_loop()  # a VehicleClient wants a loop for its futures
    try:
        asyncio.set_event_loop(loop)
        client = VehicleClient(link, 1)
        routed_to_1: list[Any] = []
        link.subscribe(1, lambda msg, _peer: routed_to_1.append(msg.get_type()))
        link.feed_datagram(heartbeat(1), VEHICLE)
        assert link.registry.owner_peer(1) == VEHICLE
        junk = JunkMaker(rng, max_len=1 << 20, sysids=(1, 2))
        c, reg = link.counters, link.registry.counters
        started = time.monotonic()
        with ErrorLogCatcher("fleet_link") as errors:
            while budget.running(report.cases, started):
                kind, data = junk.next()
                r = rng.random()
                peer = VEHICLE if r < 0.4 else SPOOFER if r < 0.6 else (
                    f"10.{rng.integers(256)}.{rng.integers(256)}.{rng.integers(1, 255)}",
                    int(rng.integers(1, 65536)))
                report.cases += 1
                report.kinds[kind] += 1
                before = (c.datagrams_received, c.bytes_received, c.messages_received,
                          c.parse_errors, c.unknown_messages, c.callback_errors,
                          reg.unknown_source_dropped + reg.clash_messages_dropped
                          + reg.invalid_sysid_dropped)
                try:
                    routed = link.feed_datagram(data, peer)
                except Exception as error:  # the property under test
                    report.fail(f"case {report.cases} ({kind}, {len(data)} bytes from {peer}): "
                                f"feed_datagram raised {type(error).__name__}: {error}")
                    continue
                after = (c.datagrams_received, c.bytes_received, c.messages_received,
                         c.parse_errors, c.unknown_messages, c.callback_errors,
                         reg.unknown_source_dropped + reg.clash_messages_dropped
                         + reg.invalid_sysid_dropped)
                d = [a - b for a, b in zip(after, before)]
                where = f"case {report.cases} ({kind}, {len(data)} bytes)"
                if d[0] != 1 or d[1] != len(data):
                    report.fail(f"{where}: datagram/byte counters moved by {d[0]}/{d[1]}")
                if d[2] + d[3] + d[4] < 1:
                    report.fail(f"{where}: counted neither as a message nor as an error")
                # SETUP_SIGNING carries a key in the clear: the link takes it, never routes it
                keys = _count_setup_signing(data)
                if d[2] != len(routed) + d[6] + keys:
                    report.fail(f"{where}: {d[2]} message(s) decoded but {len(routed)} routed, "
                                f"{d[6]} dropped by the registry and {keys} SETUP_SIGNING")
                if d[5]:
                    report.fail(f"{where}: {d[5]} subscriber callback(s) failed")
                for line in errors.take():
                    report.fail(f"{where}: logged {line}")
                # a valid packet right after the junk, from the same peer, still decodes
                n1 = len(routed_to_1)
                msgs_before = c.messages_received
                probe = link.feed_datagram(position(1, report.cases), peer)
                if c.messages_received != msgs_before + 1:
                    report.fail(f"{where}: the valid packet after it did not decode")
                elif (peer == VEHICLE) != bool(probe) or (peer == VEHICLE) != (
                        len(routed_to_1) == n1 + 1):
                    report.fail(f"{where}: the valid packet after it from {peer} was "
                                f"{'routed' if probe else 'not routed'}")
                if report.cases % 50 == 0:  # the real vehicle keeps heartbeating
                    link.feed_datagram(heartbeat(1, seq=report.cases), VEHICLE)
        if link.registry.owner_peer(1) != VEHICLE:
            report.fail(f"sysid 1 is now owned by {link.registry.owner_peer(1)}")
        del client
    finally:
        asyncio.set_event_loop(None)
        loop.close()
    report.seconds = time.monotonic() - started
    report.counters = {**_ints(link.counters), **_ints(link.registry.counters, "registry_"),
                       **_ints(collector.counters, "readings_")}
    return report


# ----------------------------------------------------------------------------- the vehicle


def _finite_or_none(x: float | None) -> bool:
    return x is None or math.isfinite(x)


def fuzz_vehicle(budget: Budget, seed: int = 0) -> FuzzReport:
    """Random decodable messages of every type into ``SimVehicle.receive`` (4 vehicles:
    PX4 and ArduPilot copter and rover, with a world), timers run in between."""
    from fleet_link.firmware import VehicleKind
    from sitl_sim.config import VehicleConfig
    from sitl_sim.vehicle import SimVehicle
    from tests.sitl_sim.helpers import HOME, small_world

    rng = np.random.default_rng([seed, 0x56454843])
    report = FuzzReport("sim_vehicle")
    world = small_world()
    configs = [VehicleConfig(sysid=1, kind=VehicleKind.COPTER, flavor="px4", home=HOME),
               VehicleConfig(sysid=2, kind=VehicleKind.COPTER, flavor="ardupilot", home=HOME),
               VehicleConfig(sysid=3, kind=VehicleKind.ROVER, flavor="ardupilot", home=HOME,
                             tank_capacity=100.0),
               VehicleConfig(sysid=4, kind=VehicleKind.ROVER, flavor="px4", home=HOME,
                             tank_capacity=100.0)]
    vehicles = [SimVehicle(cfg, world) for cfg in configs]
    encoder = m2.MAVLink(None, srcSystem=1, srcComponent=1)
    decoder = m2.MAVLink(None)
    decoder.robust_parsing = True
    classes = list(MESSAGE_CLASSES.values())
    now = 0.0
    started = time.monotonic()
    with ErrorLogCatcher("sitl_sim", "fleet_link") as errors:
        while budget.running(report.cases, started):
            v = vehicles[report.cases % len(vehicles)]
            cls = classes[(report.cases // len(vehicles)) % len(classes)] \
                if rng.random() < 0.5 else None
            msg = random_message(rng, cls, target=v.system_id)
            try:  # as the vehicle would get it: packed by a ground station, decoded
                decoded = decoder.parse_buffer(pack(msg, 255, 190, report.cases)) or []
            except Exception:
                decoded = []
            decoded = [d for d in decoded if d.get_type() != "BAD_DATA"]
            if not decoded:
                continue  # not encodable/decodable as it stands: the link fuzzer's business
            msg = decoded[0]
            report.cases += 1
            report.kinds[msg.get_type()] += 1
            now += float(rng.choice([0.0, 0.01, 0.1, 1.0, 5.0]))
            where = f"case {report.cases} ({msg.get_type()} to sysid {v.system_id})"
            try:
                v.receive(msg, now)
                due = v.next_timer()
                if not _finite_or_none(due):
                    report.fail(f"{where}: next_timer() is {due!r}")
                elif due is not None and due <= now + 10.0:
                    v.handle_timer(max(now, due))
            except Exception as error:
                report.fail(f"{where}: raised {type(error).__name__}: {error}")
            for out in v.drain():
                try:
                    out.pack(encoder)
                except Exception as error:
                    report.fail(f"{where}: the vehicle sent an unpackable {out.get_type()}: "
                                f"{type(error).__name__}: {error}")
            if report.cases % 200 == 0:  # a sim second of timers: no storm of events
                steps, end = 0, now + 1.0
                while steps < 5000:
                    due = v.next_timer()
                    if due is None or not math.isfinite(due) or due > end:
                        break
                    v.handle_timer(max(due, now))
                    now = max(now, due)
                    v.drain()
                    steps += 1
                else:
                    report.fail(f"{where}: 5000 timer events within one sim second")
                now = end
            pos = getattr(v, "pos", (0.0, 0.0, 0.0))
            if not all(math.isfinite(x) for x in pos):
                report.fail(f"{where}: the vehicle's position became {pos!r}")
                v.pos = (0.0, 0.0, 0.0)  # report once, not on every later case
            for line in errors.take():
                report.fail(f"{where}: logged {line}: {msg}")
    report.seconds = time.monotonic() - started
    for v in vehicles:
        for k, n in getattr(v, "counters", {}).items():
            report.counters[f"sysid{v.system_id}_{k}"] = int(n)
    return report


# ----------------------------------------------------------------------------- the runtime


def _signing_drops(counters: Any) -> int:
    """Packets a signing node refused (counted by kind, not as parse errors)."""
    return sum(int(getattr(counters, k, 0)) for k in ("unsigned_dropped", "bad_signature",
                                                      "replayed"))


async def fuzz_sim_runtime(budget: Budget, seed: int = 0) -> FuzzReport:
    """Link junk over loopback UDP into a SimRuntime (VirtualClock) running one copter;
    every datagram must be counted, and the vehicle answers a command afterwards."""
    from sitl_sim.clock import VirtualClock
    from sitl_sim.runtime import SimRuntime
    from sitl_sim.vehicle import SimVehicle
    from tests.sitl_sim.helpers import command, copter

    rng = np.random.default_rng([seed, 0x52554E54])
    report = FuzzReport("sim_runtime")
    clock = VirtualClock()
    runtime = SimRuntime(clock)
    runtime.add(SimVehicle(copter()))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    started = time.monotonic()
    try:
        async with runtime:
            dest = runtime.address(1)
            counters = runtime.counters(1)
            junk = JunkMaker(rng, max_len=MAX_UDP, sysids=(255, 1), target=1,
                             exclude=frozenset({256}))
            with ErrorLogCatcher("sitl_sim") as errors:
                while budget.running(report.cases, started):
                    kind, data = junk.next()
                    before = (counters.datagrams_in, counters.messages_in, counters.parse_errors,
                              _signing_drops(counters))
                    try:
                        sock.sendto(data, dest)
                    except OSError as error:  # e.g. a datagram bigger than the socket takes
                        report.kinds[f"{kind}_not_sent"] += 1
                        del error
                        continue
                    report.cases += 1
                    report.kinds[kind] += 1
                    for _ in range(2000):  # until the runtime has taken it
                        if counters.datagrams_in > before[0]:
                            break
                        await asyncio.sleep(0)
                    where = f"case {report.cases} ({kind}, {len(data)} bytes)"
                    if counters.datagrams_in != before[0] + 1:
                        report.fail(f"{where}: datagrams_in moved by "
                                    f"{counters.datagrams_in - before[0]}")
                    elif (counters.messages_in - before[1]) + (
                            counters.parse_errors - before[2]) + (
                            _signing_drops(counters) - before[3]) < 1:
                        report.fail(f"{where}: counted neither as a message nor as an error")
                    if report.cases % 100 == 0:
                        clock.advance(1.0)  # let the vehicle's timers run
                    while True:  # drop what the vehicle sent back
                        try:
                            sock.recv(65535)
                        except (BlockingIOError, OSError):
                            break
                    for line in errors.take():
                        report.fail(f"{where}: logged {line}")
                # afterwards the vehicle still answers a ground station's command
                enc = m2.MAVLink(None, srcSystem=255, srcComponent=190)
                sock.sendto(command(1, 31337).pack(enc), dest)
                parser = m2.MAVLink(None)
                answered = False
                deadline = time.monotonic() + 5.0
                while not answered and time.monotonic() < deadline:
                    try:
                        data = sock.recv(65535)
                    except BlockingIOError:
                        await asyncio.sleep(0.002)
                        continue
                    for msg in parser.parse_buffer(data) or []:
                        if msg.get_type() == "COMMAND_ACK" and msg.command == 31337:
                            answered = True
                if not answered:
                    report.fail("after the junk the vehicle did not answer a command")
            report.counters = _ints(counters)
    finally:
        sock.close()
    report.seconds = time.monotonic() - started
    return report


# ----------------------------------------------------------------------------- the planner

#: junk a broken radio can put in a vehicle's own stream: none of it holds a valid packet
#: (x25's CRC catches every error of up to 3 bits; a strict prefix is never a packet)
RADIO_KINDS = ("random", "random_magic", "truncate", "zero_length", "huge", "bitflip")
#: junk an attacker's socket sends (huge datagrams left out: they would fill the socket
#: buffer and drop the vehicles' own packets, which is flooding, not junk)
ATTACK_KINDS = tuple(k for k in JunkMaker.KINDS if k not in ("huge", "many_valid"))


def _spoof(rng: np.random.Generator, sysid: int) -> bytes:
    """A valid packet in a fleet member's name: what would mislead the planner if the
    registry let it through (disarmed/armed heartbeats, progress, acks, readings, a
    failsafe warning)."""
    pick = int(rng.integers(7))
    if pick == 0:
        msg = m2.MAVLink_heartbeat_message(int(rng.choice([2, 10, 6])), 12,
                                           int(rng.choice([0, 128, 209])), 0, 4, 3)
    elif pick == 1:
        msg = m2.MAVLink_mission_item_reached_message(int(rng.integers(0, 30)))
    elif pick == 2:
        msg = m2.MAVLink_mission_ack_message(255, 190, int(rng.integers(0, 16)), 0)
    elif pick == 3:
        msg = m2.MAVLink_command_ack_message(int(rng.choice([400, 176, 300, 20, 31000])),
                                             int(rng.integers(0, 6)), 0, 0, 255, 190)
    elif pick == 4:
        msg = m2.MAVLink_mission_current_message(int(rng.integers(0, 30)), 30, 5)
    elif pick == 5:
        msg = m2.MAVLink_statustext_message(2, b"Failsafe: battery low, returning to launch")
    else:
        data = [0.0] * 58
        data[:7] = [1.0, float(rng.integers(1, 2**24)), float(rng.integers(0, 30)),
                    float(rng.integers(0, 20)), float(rng.integers(1, 3)),
                    float(rng.choice([0.0, 1.0, 1e6, -5.0, 150.0])), 0.0]
        msg = m2.MAVLink_debug_float_array_message(0, b"HZFLEET", int(rng.choice([1, 2])),
                                                   data)
    return pack(msg, sysid, 1, int(rng.integers(256)))


async def fuzz_planner(budget: Budget, seed: int = 0, *, rounds: int = 2,
                       mission_seed: int = 3, batch: int = 10) -> FuzzReport:
    """A rehearsal of scenario 1 (``rounds`` rounds, seed ``mission_seed``) with junk on
    every link of the planner while it runs; failures: any difference from the headless
    engine's rounds, a lost reading, a failed callback, an error logged."""
    from pathlib import Path

    from hazmodel.scenario import load_scenario
    from planner.experiment.headless import run_episode
    from planner.service.rehearsal import RehearsalOptions, rehearse

    root = Path(__file__).resolve().parents[1]
    sc = load_scenario(root / "missions" / "scenario1.toml").with_overrides(
        run={"max_rounds": rounds})
    ref = run_episode(sc, "bucb", mission_seed)
    rng = np.random.default_rng([seed, 0x504C414E])
    report = FuzzReport("planner")
    stop = asyncio.Event()
    links: list[Any] = []
    tasks: list[asyncio.Task] = []
    started = time.monotonic()

    async def attack(service: Any) -> None:
        links.extend(service.links)
        sysids = tuple(sorted({i.sysid for link in links for i in link.registry.vehicles()}
                              | {250}))
        attacker = JunkMaker(rng, max_len=MAX_UDP, sysids=sysids)
        radio = JunkMaker(rng, max_len=MAX_UDP, sysids=sysids)
        radio.max_flips = 3
        owners = [(link, link.registry.owner_peer(s)) for link in links for s in sysids
                  if link.registry.owner_peer(s) is not None]
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.setblocking(False)
        try:
            while not stop.is_set() and budget.running(report.cases, started):
                for _ in range(batch):
                    link = links[int(rng.integers(len(links)))]
                    r = rng.random()
                    if r < 0.2:  # a vehicle's or the world's sysid, spoofed from our socket
                        data = _spoof(rng, int(sysids[int(rng.integers(len(sysids)))]))
                        try:
                            sock.sendto(data, link.local_address)
                        except OSError:
                            continue
                        report.kinds["udp_spoofed_sysid"] += 1
                    elif r < 0.75 or not owners:
                        kind, data = attacker.next(ATTACK_KINDS)
                        try:
                            sock.sendto(data, link.local_address)
                        except OSError:
                            report.kinds[f"{kind}_not_sent"] += 1
                            continue
                        report.kinds[f"udp_{kind}"] += 1
                    else:
                        link, peer = owners[int(rng.integers(len(owners)))]
                        kind, data = radio.next(RADIO_KINDS)
                        link.feed_datagram(data, peer)
                        report.kinds[f"radio_{kind}"] += 1
                    report.cases += 1
                await asyncio.sleep(0.005)
        finally:
            sock.close()

    def on_start(service: Any, _fleet: Any, _bus_cfg: Any) -> None:
        tasks.append(asyncio.get_running_loop().create_task(attack(service)))

    with ErrorLogCatcher("fleet_link", "planner", "sitl_sim") as errors:
        try:
            result = await rehearse(sc, RehearsalOptions(seed=mission_seed, speedup=1000.0),
                                    on_start=on_start)
        finally:
            stop.set()
            await asyncio.gather(*tasks, return_exceptions=True)
        for line in errors.take():
            report.fail(f"logged {line}")
    report.seconds = time.monotonic() - started
    s = result.summary
    if s["termination_round"] != ref.metrics.termination_round:
        report.fail(f"termination round {s['termination_round']}, headless "
                    f"{ref.metrics.termination_round}")
    got = [(r["sensing_routes"], r["cleaning_routes"], r["hazard_start"]) for r in result.rows]
    want = [(r.sensing_routes, r.cleaning_routes, r.hazard_start) for r in ref.rounds]
    for i, (g, w) in enumerate(zip(got, want)):
        if g != w:
            report.fail(f"round {i + 1} differs from the headless engine: {g} != {w}")
    if len(got) != len(want):
        report.fail(f"{len(got)} rounds, headless {len(want)}")
    if abs(s["final_mae"] - ref.metrics.final_mae) > 1e-5:
        report.fail(f"final MAE {s['final_mae']} != headless {ref.metrics.final_mae}")
    for key in ("readings_lost", "reports_lost", "readings_out_of_range", "vehicles_lost",
                "vehicles_aborted", "vehicles_timed_out"):
        if s.get(key, 0):
            report.fail(f"summary {key} = {s[key]}")
    totals: Counter = Counter()
    for link in links:
        totals.update(_ints(link.counters))
        totals.update(_ints(link.registry.counters, "registry_"))
    if totals["callback_errors"]:
        report.fail(f"{totals['callback_errors']} link callback(s) failed")
    report.counters = {**dict(totals), "summary_retries": int(s.get("retries", 0)),
                       "rounds": len(got)}
    return report
