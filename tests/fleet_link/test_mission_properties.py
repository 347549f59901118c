"""Both mission machines against arbitrary message sequences (hypothesis), in virtual time.

Hostile and broken input as attackers and bad radios send it: MISSION_COUNT,
MISSION_REQUEST(_INT), MISSION_ITEM(_INT), MISSION_ACK, MISSION_CLEAR_ALL,
MISSION_REQUEST_LIST, MISSION_SET_CURRENT and COMMAND_ACK with random seq,
count (65535 included), mission_type, target and source ids, legacy float
items with NaN coordinates, items in frames the firmware refuses, all
interleaved with timer firings at increasing ``now``. Every message is really
packed and parsed (real MAVLink 2 headers). Whatever the sequence:

* no exception escapes ``receive`` / ``handle_timer``, and none is swallowed
  either (no "internal error" result, no ``ignored["internal_error"]``);
* a machine is never stuck: not done means a timer is armed (ground), busy
  means a timer is armed (vehicle);
* ground upload: ok only if every item was requested by the vehicle before it
  was sent, was sent exactly as given, and the vehicle's ACCEPTED came after
  the last one; download: ok only with exactly the announced count of items,
  each one the vehicle sent for that seq; clear and commands: ok only on the
  vehicle's ACCEPTED;
* vehicle (PX4 and ArduPilot flavours): a MISSION_ACK ACCEPTED for an upload
  is sent only when the stored mission is exactly a complete mission one peer
  sent in one transfer (a MISSION_COUNT n, then items 0..n-1 in order); PX4's
  stored mission only ever changes to such a mission (or to empty on a clear),
  never to a partial or mixed one; ArduPilot's changes in place, but every
  stored item is one that was sent for that seq and type;
* end to end, a ground upload and a vehicle across a channel that loses,
  duplicates, delays and reorders packets as hypothesis decides: when the
  upload reports ok the vehicle holds exactly the uploaded items; PX4 never
  holds anything but the old or the new mission; ArduPilot only the documented
  in-place mix (new items up to some seq, the old ones after it); a download
  that reports ok returns exactly what the vehicle holds.

Derandomized (the same examples every run, no example database), sized for
well under a minute on a busy 2-core machine.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable
from typing import Any

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.commands import CommandTransaction
from fleet_link.firmware import ArduPilotFlavor, PX4Flavor
from fleet_link.mission.ground import MissionClear, MissionDownload
from fleet_link.mission.items import MissionItem, Timeouts, missions_equal
from fleet_link.mission.upload import MissionUpload
from fleet_link.mission.vehicle import VehicleMissionServer

M = mavlink2
VEH = (7, 1)  # the vehicle's ids
GCS = (255, 190)  # our ground station
OTHER_GCS = (254, 190)
HOME = (47.397742, 8.545594, 488.0)
FLAVORS = {"px4": PX4Flavor, "ardupilot": ArduPilotFlavor}

PROPERTY_SETTINGS = settings(
    max_examples=300,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

# ----------------------------------------------------------------- codec
_CODECS: dict[tuple[int, int], Any] = {}
_PARSER = mavlink2.MAVLink(None)


def wire(msg: Any, src: tuple[int, int]) -> Any:
    """``msg`` as sent by ``src`` over the air: packed with its ids and parsed back."""
    codec = _CODECS.get(src)
    if codec is None:
        codec = _CODECS[src] = mavlink2.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    (parsed,) = _PARSER.parse_buffer(bytes(msg.pack(codec)))
    return parsed


def item(seq: int, variant: int, mission_type: int = 0, frame: int = 6) -> MissionItem:
    """Item ``seq`` of mission ``variant``: every (seq, variant) pair is a distinct waypoint."""
    return MissionItem.waypoint(
        seq,
        47.39 + variant * 1e-3 + seq * 1e-5,
        8.54 + variant * 1e-3,
        10.0 + seq + variant,
        frame=frame,
        mission_type=mission_type,
    )


def mission(n: int, variant: int) -> tuple[MissionItem, ...]:
    return tuple(item(i, variant) for i in range(n))


def item_message(seq: int, variant: int, mtype: int, form: str, target: tuple[int, int]) -> Any:
    """A MISSION_ITEM(_INT) in ``form``: int, float (legacy), bad_frame (LOCAL_NED: refused by
    both flavours), nan (legacy, NaN latitude: undecodable)."""
    it = item(seq, variant, mtype, frame=1 if form == "bad_frame" else 6)
    if form in ("int", "bad_frame"):
        return it.to_int_message(*target)
    msg = it.to_float_message(*target, frame=3)
    if form == "nan":
        msg.x = math.nan
    return msg


# ------------------------------------------------------------ strategies
SRC = st.sampled_from([GCS, GCS, GCS, OTHER_GCS, VEH, (1, 1)])
# mostly for this vehicle; also broadcast, another vehicle, another component
VEH_TARGET = st.sampled_from([VEH] * 6 + [(7, 0), (7, 190), (0, 0), (8, 1), (7, 2)])
MTYPE = st.sampled_from([0] * 6 + [1, 2, 255, 9])
SEQ = st.one_of(st.integers(0, 5), st.sampled_from([65535, 499, 700]))
COUNT = st.one_of(st.integers(0, 5), st.sampled_from([65535, 500, 501, 700, 701]))
FORM = st.sampled_from(["int", "int", "int", "float", "bad_frame", "nan"])
ACK_TYPE = st.sampled_from(
    [
        M.MAV_MISSION_ACCEPTED,
        M.MAV_MISSION_ERROR,
        M.MAV_MISSION_INVALID_SEQUENCE,
        M.MAV_MISSION_OPERATION_CANCELLED,
        M.MAV_MISSION_NO_SPACE,
        M.MAV_MISSION_DENIED,
    ]
)
TICK = st.tuples(st.just("tick"), st.sampled_from([0.05, 0.3, 1.0, 3.0, 9.0]))

_NOISE = [
    st.tuples(st.just("count"), SRC, VEH_TARGET, MTYPE, COUNT),
    st.tuples(st.just("item"), SRC, VEH_TARGET, MTYPE, SEQ, st.integers(0, 3), FORM),
    st.tuples(st.just("ack"), SRC, VEH_TARGET, MTYPE, ACK_TYPE),
    st.tuples(st.just("clear"), SRC, VEH_TARGET, MTYPE),
    st.tuples(st.just("list"), SRC, VEH_TARGET, MTYPE),
    st.tuples(st.just("request"), SRC, VEH_TARGET, MTYPE, SEQ, st.booleans()),
    st.tuples(st.just("set_current"), SRC, VEH_TARGET, SEQ),
    TICK,
]
# a cooperative uploader answering the vehicle's latest request to it (possibly with
# another mission's item: a second uploader, or a confused one)
_REPLY = st.tuples(st.just("reply"), SRC, st.integers(0, 2), st.sampled_from(["int", "float"]))
_OUR_REPLY = st.tuples(st.just("reply"), st.just(GCS), st.just(0), st.just("int"))
# a complete honest upload (COUNT n, then every request answered), perhaps interrupted
_HONEST = st.tuples(
    st.just("honest"),
    SRC,
    st.integers(0, 4),
    st.integers(0, 2),
    MTYPE,
    st.one_of(st.just(99), st.integers(0, 5)),  # answer this many requests (99: all)
)
# an intruder answering a request meant for somebody else (or for another mission type)
_OVERHEARD = st.tuples(
    st.just("overheard_reply"), SRC, st.integers(0, 3), st.sampled_from([0, 0, 1, 2])
)
vehicle_ops = st.lists(
    st.one_of(st.one_of(*_NOISE), _REPLY, _OUR_REPLY, _OUR_REPLY, _HONEST, _OVERHEARD),
    max_size=50,
)


# ------------------------------------------------------------ vehicle side
class VehicleHarness:
    """Drive a VehicleMissionServer with ops; keep the log the oracles need."""

    def __init__(self, flavor_name: str) -> None:
        self.flavor = FLAVORS[flavor_name]()
        self.home_flavor = self.flavor.seq0_is_home
        self.v = VehicleMissionServer(*VEH, self.flavor, home=HOME)
        old = mission(4, 9)
        if self.home_flavor:
            old = (self.flavor.home_item(HOME), *old[1:])
        self.v.load(old)
        self.initial = {t: self.v.items(t) for t in (0, 1, 2)}
        self.now = 0.0
        #: every delivered message addressed to the vehicle: (index, msg)
        self.log: list[tuple[int, Any]] = []
        #: the latest MISSION_REQUEST the vehicle sent to each peer: (seq, mission_type, legacy)
        self.last_request: dict[tuple[int, int], tuple[int, int, bool]] = {}

    # ------------------------------------------------------------ driving
    def addressed(self, msg: Any) -> bool:
        ts = msg.target_system
        return (ts == VEH[0] or (ts == 0 and self.flavor.accepts_broadcast_system)) and (
            msg.target_component in (VEH[1], 0, 190)
        )

    def fire_timers(self, until: float) -> None:
        for _ in range(1000):
            due = self.v.next_timer()
            if due is None or due > until:
                break
            self.now = max(self.now, due)
            before = {t: self.v.items(t) for t in (0, 1, 2)}
            self.v.handle_timer(self.now)
            self.after(None)
            # a timer re-requests or abandons: it never changes a stored mission
            assert before == {t: self.v.items(t) for t in (0, 1, 2)}
        self.now = max(self.now, until)

    def deliver(self, msg: Any, src: tuple[int, int]) -> None:
        self.fire_timers(self.now)
        msg = wire(msg, src)
        before = {t: self.v.items(t) for t in (0, 1, 2)}
        self.rx_before = self.v._rx
        if self.addressed(msg):
            self.log.append((len(self.log), msg))
        self.v.receive(msg, self.now)
        self.after(msg, before)
        self.now += 0.01

    def after(self, msg: Any | None, before: dict[int, tuple] | None = None) -> None:
        out = self.v.drain()
        self.check_invariants()
        for m in out:
            if m.get_type() in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
                rx = self.v._rx
                assert rx is not None and m.seq == rx.next_seq < rx.count <= self.v.capacity
                self.last_request[(m.target_system, m.target_component)] = (
                    m.seq,
                    m.mission_type,
                    m.get_type() == "MISSION_REQUEST",
                )
                self.last_request[None] = self.last_request[(m.target_system, m.target_component)]
        if msg is None or before is None:
            return
        accepted = any(
            m.get_type() == "MISSION_ACK" and m.type == M.MAV_MISSION_ACCEPTED for m in out
        )
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = getattr(msg, "mission_type", 0)
        if msg.get_type() in ("MISSION_ITEM", "MISSION_ITEM_INT") and accepted:
            # the upload's ACCEPTED: the stored mission is one complete transfer from peer
            stored = self.v.items(mtype)
            assert self.complete_transfer(peer, mtype, stored), (peer, mtype, stored)
        if msg.get_type() == "MISSION_COUNT" and msg.count > self.v.capacity:
            # too big: refused (NO_SPACE, or busy / PX4's silence mid-upload); nothing allocated
            answers = {(m.get_type(), m.type) for m in out}
            assert answers <= {
                ("MISSION_ACK", M.MAV_MISSION_NO_SPACE),
                ("MISSION_ACK", self.flavor.busy_ack),
                ("MISSION_ACK", M.MAV_MISSION_UNSUPPORTED),
            }
            assert self.v._rx is None or self.v._rx is self.rx_before
            if self.addressed(msg) and self.rx_before is None and mtype in (0, 1, 2):
                assert answers == {("MISSION_ACK", M.MAV_MISSION_NO_SPACE)}
                assert self.v.ignored["no_space"] > 0
        for t in (0, 1, 2):
            new = self.v.items(t)
            if new != before[t]:
                assert msg is not None and self.addressed(msg)
                self.check_change(msg, t, before[t], new)

    def check_invariants(self) -> None:
        v = self.v
        assert v.ignored["internal_error"] == 0
        assert v.busy == (v.stage == "receiving") == (v._rx is not None)
        assert (v.next_timer() is not None) == v.busy
        if v.busy:
            assert v.next_timer() == min(t for t in v.timers().values() if t is not None)
            assert 0 < v._rx.count <= v.capacity and v._rx.next_seq < v._rx.count
            assert len(v._rx.buffer) == (v._rx.next_seq if self.flavor.atomic_upload else 0)
        for t in (0, 1, 2):
            stored = v.items(t)
            assert [it.seq for it in stored] == list(range(len(stored)))
            assert all(it.mission_type == t for it in stored)
            if self.home_flavor and t == 0:
                assert len(stored) >= 1

    # ------------------------------------------------------------- oracles
    def sent_items(self, peer, mtype, seq, after: int):
        """Decoded items ``peer`` sent us for (mtype, seq), after log index ``after``."""
        for index, msg in self.log[after + 1 :]:
            if (
                msg.get_type() in ("MISSION_ITEM", "MISSION_ITEM_INT")
                and (msg.get_srcSystem(), msg.get_srcComponent()) == peer
                and msg.mission_type == mtype
                and msg.seq == seq
            ):
                try:
                    yield index, MissionItem.from_message(msg)
                except Exception:
                    continue

    def complete_transfer(self, peer, mtype, stored) -> bool:
        """A MISSION_COUNT len(stored) from ``peer`` was followed by its items 0..n-1, in order,
        equal to ``stored`` (ArduPilot's seq 0, the vehicle's own home, any content)."""
        n = len(stored)
        counts = [
            index
            for index, msg in self.log
            if msg.get_type() == "MISSION_COUNT"
            and (msg.get_srcSystem(), msg.get_srcComponent()) == peer
            and msg.mission_type == mtype
            and msg.count == n
        ]
        for start in counts:
            at = start
            for seq in range(n):
                home = self.home_flavor and mtype == 0 and seq == 0
                match = next(
                    (
                        i
                        for i, it in self.sent_items(peer, mtype, seq, at)
                        if home or it == stored[seq]
                    ),
                    None,
                )
                if match is None:
                    break
                at = match
            else:
                return True
        return False

    def check_change(self, msg, t, old, new) -> None:
        kind = msg.get_type()
        cleared = (kind == "MISSION_CLEAR_ALL" and msg.mission_type in (t, 255)) or (
            kind == "MISSION_COUNT" and msg.count == 0 and msg.mission_type == t
        )
        empty = (self.flavor.home_item(HOME),) if self.home_flavor and t == 0 else ()
        if cleared:
            assert missions_equal(new, empty), new
            return
        if self.flavor.atomic_upload:
            # PX4: only ever a complete mission, committed by its last item
            peer = (msg.get_srcSystem(), msg.get_srcComponent())
            assert kind in ("MISSION_ITEM", "MISSION_ITEM_INT") and msg.seq == len(new) - 1, kind
            assert self.complete_transfer(peer, t, new), (peer, t, new)
            return
        # ArduPilot: truncation at a COUNT, or one item written in place
        first = 1 if self.home_flavor and t == 0 else 0
        if kind == "MISSION_COUNT":
            assert new == old[: len(new)] and len(new) == max(first, msg.count), (old, new)
            return
        assert kind in ("MISSION_ITEM", "MISSION_ITEM_INT"), kind
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        written = MissionItem.from_message(msg)
        assert new[msg.seq] == written and len(new) in (len(old), len(old) + 1)
        assert new[: msg.seq] == old[: msg.seq] and new[msg.seq + 1 :] == old[msg.seq + 1 :]
        assert self.v._rx is None or self.v._rx.partner == peer

    # ----------------------------------------------------------------- ops
    def reply(self, src, variant, form, overheard=False, mtype_shift=0) -> bool:
        """Answer the vehicle's latest request to ``src`` (``overheard``: its latest request
        to anybody, as an intruder who hears the radio would; ``mtype_shift``: for another
        mission type)."""
        req = self.last_request.get(None if overheard else src)
        if req is None:
            return False
        seq, mtype, legacy = req
        form = "float" if legacy and form == "int" else form
        mtype = (mtype + mtype_shift) % 3
        self.deliver(item_message(seq, variant, mtype, form, VEH), src)
        return True

    def run(self, op) -> None:
        kind = op[0]
        if kind == "tick":
            self.fire_timers(self.now + op[1])
        elif kind == "count":
            _, src, target, mtype, count = op
            self.deliver(M.MAVLink_mission_count_message(*target, count, mtype), src)
        elif kind == "item":
            _, src, target, mtype, seq, variant, form = op
            self.deliver(item_message(seq, variant, mtype, form, target), src)
        elif kind == "reply":
            self.reply(op[1], op[2], op[3])
        elif kind == "overheard_reply":
            _, src, variant, shift = op
            self.reply(src, variant, "int", overheard=True, mtype_shift=shift)
        elif kind == "honest":
            _, src, n, variant, mtype, stop = op
            mtype = mtype if mtype in (0, 1, 2) else 0
            self.last_request.pop(src, None)
            self.deliver(M.MAVLink_mission_count_message(*VEH, n, mtype), src)
            for _ in range(min(n, stop)):
                if not self.reply(src, variant, "int"):
                    break
        elif kind == "ack":
            _, src, target, mtype, result = op
            self.deliver(M.MAVLink_mission_ack_message(*target, result, mtype), src)
        elif kind == "clear":
            _, src, target, mtype = op
            self.deliver(M.MAVLink_mission_clear_all_message(*target, mtype), src)
        elif kind == "list":
            _, src, target, mtype = op
            self.deliver(M.MAVLink_mission_request_list_message(*target, mtype), src)
        elif kind == "request":
            _, src, target, mtype, seq, legacy = op
            cls = (
                M.MAVLink_mission_request_message
                if legacy
                else M.MAVLink_mission_request_int_message
            )
            self.deliver(cls(*target, seq, mtype), src)
        elif kind == "set_current":
            _, src, target, seq = op
            self.deliver(M.MAVLink_mission_set_current_message(*target, seq), src)


@pytest.mark.parametrize("flavor_name", ["px4", "ardupilot"])
@settings(PROPERTY_SETTINGS, max_examples=500)
@given(ops=vehicle_ops)
def test_vehicle_server_accepts_only_complete_missions_a_peer_sent(flavor_name, ops):
    """Arbitrary traffic at the vehicle: nothing escapes, the stored mission changes only as
    the firmware's rules allow, an ACCEPTED always means one peer's complete transfer."""
    h = VehicleHarness(flavor_name)
    for op in ops:
        h.run(op)
    h.fire_timers(h.now + 60.0)  # every upload in progress times out
    event(f"uploads completed: {min(3, [e[1] for e in h.v.events].count('upload_done'))}")
    assert not h.v.busy and h.v.next_timer() is None


# ------------------------------------------------------------- ground side
class GroundHarness:
    """Drive a ground machine with messages from the vehicle (and impostors) and timer firings.

    ``trace`` holds, in order, ``("in", msg)`` for every message from the true vehicle to us
    fed while the machine was running, and ``("out", msg)`` for every message it sent.
    """

    def __init__(self, machine: Any) -> None:
        self.m = machine
        self.now = 0.0
        self.trace: list[tuple[str, Any]] = []
        self.m.start(self.now)
        self.collect()

    def sent(self, kind: str | None = None) -> list[Any]:
        return [m for d, m in self.trace if d == "out" and kind in (None, m.get_type())]

    def received(self, *kinds: str) -> list[Any]:
        return [m for d, m in self.trace if d == "in" and m.get_type() in kinds]

    def for_us(self, msg: Any) -> bool:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        return (
            src == VEH
            and getattr(msg, "target_system", 0) in (0, GCS[0])
            and getattr(msg, "target_component", 0) in (0, GCS[1])
        )

    def collect(self) -> None:
        self.trace += [("out", m) for m in self.m.drain()]
        self.check()

    def check(self) -> None:
        m = self.m
        assert m.done == (m.result is not None)
        assert (m.next_timer() is None) == m.done  # never stuck
        if not m.done:
            armed = [t for t in m.timers().values() if t is not None]
            assert m.next_timer() == min(armed)
        else:
            assert "internal error" not in (m.result.error or ""), m.result
            assert m.stage in ("done", "failed", "cancelled")
            assert m.result.ok == (m.stage == "done")

    def fire_timers(self, until: float) -> None:
        for _ in range(1000):
            due = self.m.next_timer()
            if due is None or due > until:
                break
            self.now = max(self.now, due)
            self.m.handle_timer(self.now)
            self.collect()
        self.now = max(self.now, until)

    def deliver(self, msg: Any, src: tuple[int, int]) -> None:
        self.fire_timers(self.now)
        msg = wire(msg, src)
        if self.for_us(msg) and not self.m.done:
            self.trace.append(("in", msg))
        done_before, n_out = self.m.done, len(self.trace)
        self.m.receive(msg, self.now)
        self.collect()
        if done_before:  # a finished machine says nothing more
            assert len(self.trace) == n_out
        self.now += 0.01

    def finish(self) -> None:
        self.fire_timers(self.now + 1000.0)
        assert self.m.done, "a ground machine must end on its own timers"


GROUND_SRC = st.sampled_from([VEH] * 5 + [(8, 1), (7, 2), OTHER_GCS])
GCS_TARGET = st.sampled_from([GCS] * 5 + [(0, 0), (254, 190), (255, 1)])


def ground_ops(extra: list) -> st.SearchStrategy:
    """Messages from the vehicle and impostors, timer firings, and ``extra`` honest moves
    (each as likely as all the noise together)."""
    noise = st.one_of(
        st.tuples(st.just("ack"), GROUND_SRC, GCS_TARGET, MTYPE, ACK_TYPE),
        st.tuples(st.just("count"), GROUND_SRC, GCS_TARGET, MTYPE, COUNT),
        st.tuples(st.just("item"), GROUND_SRC, GCS_TARGET, MTYPE, SEQ, st.integers(0, 2), FORM),
        st.tuples(st.just("request"), GROUND_SRC, GCS_TARGET, MTYPE, SEQ, st.booleans()),
        TICK,
    )
    return st.lists(st.one_of(noise, *extra) if extra else noise, max_size=40)


def run_ground_op(h: GroundHarness, op) -> None:
    kind = op[0]
    if kind == "tick":
        h.fire_timers(h.now + op[1])
    elif kind == "ack":
        _, src, target, mtype, result = op
        h.deliver(M.MAVLink_mission_ack_message(*target, result, mtype), src)
    elif kind == "count":
        _, src, target, mtype, count = op
        h.deliver(M.MAVLink_mission_count_message(*target, count, mtype), src)
    elif kind == "item":
        _, src, target, mtype, seq, variant, form = op
        h.deliver(item_message(seq, variant, mtype, form, target), src)
    elif kind == "request":
        _, src, target, mtype, seq, legacy = op
        cls = M.MAVLink_mission_request_message if legacy else M.MAVLink_mission_request_int_message
        h.deliver(cls(*target, seq, mtype), src)
    elif kind == "req_next":  # the honest vehicle asks for the next item in order
        up = h.m
        seq = len({m.seq for m in h.sent("MISSION_ITEM_INT")})
        if isinstance(up, MissionUpload) and seq < len(up.items):
            h.deliver(M.MAVLink_mission_request_int_message(*GCS, seq, 0), VEH)
    elif kind == "serve":  # the honest vehicle requests every remaining item, then ACCEPTs
        up = h.m
        for seq in range(len({m.seq for m in h.sent("MISSION_ITEM_INT")}), len(up.items)):
            h.deliver(M.MAVLink_mission_request_int_message(*GCS, seq, 0), VEH)
        h.deliver(M.MAVLink_mission_ack_message(*GCS, M.MAV_MISSION_ACCEPTED, 0), VEH)
    elif kind == "item_next":  # the honest vehicle answers our latest request
        reqs = h.sent("MISSION_REQUEST_INT")
        if reqs:
            h.deliver(item_message(reqs[-1].seq, op[1], 0, "int", GCS), VEH)
    elif kind == "count_honest":
        h.deliver(M.MAVLink_mission_count_message(*GCS, op[1], 0), VEH)
    elif kind == "cmd_ack":
        _, src, target, command, result, progress = op
        h.deliver(M.MAVLink_command_ack_message(command, result, progress, 0, *target), src)


@PROPERTY_SETTINGS
@given(
    n=st.integers(0, 4),
    ops=ground_ops(
        [
            st.tuples(st.just("req_next")),
            st.tuples(st.just("req_next")),
            st.tuples(st.just("req_next")),
            st.tuples(st.just("serve")),
            st.tuples(
                st.just("ack"),
                st.just(VEH),
                st.just(GCS),
                st.just(0),
                st.sampled_from([M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_INVALID_SEQUENCE]),
            ),
            st.tuples(
                st.just("request"),
                st.just(VEH),
                st.just(GCS),
                st.just(0),
                st.integers(0, 4),
                st.booleans(),
            ),
        ]
    ),
    cancel_at=st.one_of(st.none(), st.integers(0, 40)),
)
def test_ground_upload_reports_ok_only_for_a_mission_fully_requested_and_accepted(
    n, ops, cancel_at
):
    """An upload under arbitrary replies: ok implies every item was requested by the vehicle,
    sent exactly as given, and ACCEPTED by the vehicle after the last one went out."""
    items = mission(n, 1)
    h = GroundHarness(MissionUpload(*VEH, items, gcs_system=GCS[0], gcs_component=GCS[1]))
    for i, op in enumerate(ops):
        if i == cancel_at:
            h.m.cancel(h.now)
            h.collect()
        run_ground_op(h, op)
    h.finish()
    event(f"upload ended in {h.m.result.stage}")
    # every item we sent answered a request for it from the vehicle, and is the item itself
    requested: set[int] = set()
    last_item_sent = False
    accepted_after_last = False
    for direction, m in h.trace:
        kind = m.get_type()
        if direction == "in" and kind in ("MISSION_REQUEST", "MISSION_REQUEST_INT"):
            if m.mission_type == 0:
                requested.add(m.seq)
        elif direction == "out" and kind == "MISSION_ITEM_INT":
            assert m.seq in requested
            assert MissionItem.from_message(m) == items[m.seq]
            last_item_sent = last_item_sent or m.seq == n - 1
        elif direction == "in" and kind == "MISSION_ACK" and m.type == M.MAV_MISSION_ACCEPTED:
            if m.mission_type == 0 and (n == 0 or last_item_sent):
                accepted_after_last = True
    res = h.m.result
    if res.ok:
        assert res.items == items and accepted_after_last
        assert {m.seq for m in h.sent("MISSION_ITEM_INT")} == set(range(n))
    else:
        assert res.items is None and res.error


@PROPERTY_SETTINGS
@given(
    ops=ground_ops(
        [
            st.tuples(st.just("count_honest"), st.integers(0, 4)),
            st.tuples(st.just("item_next"), st.integers(0, 2)),
            st.tuples(st.just("item_next"), st.integers(0, 2)),
        ]
    )
)
def test_ground_download_returns_only_what_the_vehicle_sent(ops):
    """A download under arbitrary replies: ok implies exactly the first announced count of
    items, item i one the vehicle sent for seq i after we asked for it; the final ACK
    ACCEPTED is sent only then."""
    h = GroundHarness(MissionDownload(*VEH, gcs_system=GCS[0], gcs_component=GCS[1]))
    for op in ops:
        run_ground_op(h, op)
    h.finish()
    res = h.m.result
    event(f"download ended in {res.stage}")
    counts = [m.count for m in h.received("MISSION_COUNT") if m.mission_type == 0]
    our_acks = [m.type for m in h.sent("MISSION_ACK")]
    if not res.ok:
        assert res.items is None and M.MAV_MISSION_ACCEPTED not in our_acks
        return
    assert counts and len(res.items) == counts[0]
    assert our_acks == [M.MAV_MISSION_ACCEPTED]
    for seq, got in enumerate(res.items):
        # one of the items the vehicle sent for this seq after we first asked for it
        asked = next(
            i
            for i, (d, m) in enumerate(h.trace)
            if d == "out" and m.get_type() == "MISSION_REQUEST_INT" and m.seq == seq
        )
        candidates = []
        for d, m in h.trace[asked:]:
            if d == "in" and m.get_type() in ("MISSION_ITEM", "MISSION_ITEM_INT") and m.seq == seq:
                try:
                    candidates.append(MissionItem.from_message(m))
                except Exception:
                    pass
        assert got in candidates and got.mission_type == 0


@PROPERTY_SETTINGS
@given(ops=ground_ops([]))
def test_ground_clear_is_ok_only_on_the_vehicles_accepted(ops):
    """A clear under arbitrary replies: ok implies the vehicle's MISSION_ACK ACCEPTED."""
    h = GroundHarness(MissionClear(*VEH, gcs_system=GCS[0], gcs_component=GCS[1]))
    for op in ops:
        run_ground_op(h, op)
    h.finish()
    acks = [m.type for m in h.received("MISSION_ACK") if m.mission_type == 0]
    assert h.m.result.ok == (bool(acks) and acks[0] == M.MAV_MISSION_ACCEPTED)


CMD = M.MAV_CMD_NAV_RETURN_TO_LAUNCH


@PROPERTY_SETTINGS
@given(
    ops=st.lists(
        st.one_of(
            st.tuples(
                st.just("cmd_ack"),
                GROUND_SRC,
                GCS_TARGET,
                st.sampled_from([CMD, CMD, M.MAV_CMD_COMPONENT_ARM_DISARM]),
                st.sampled_from(
                    [
                        M.MAV_RESULT_ACCEPTED,
                        M.MAV_RESULT_DENIED,
                        M.MAV_RESULT_IN_PROGRESS,
                        M.MAV_RESULT_FAILED,
                    ]
                ),
                st.sampled_from([0, 50, 255]),
            ),
            st.tuples(st.just("ack"), GROUND_SRC, GCS_TARGET, MTYPE, ACK_TYPE),
            TICK,
        ),
        max_size=30,
    )
)
def test_command_is_ok_only_on_its_accepted_ack(ops):
    """A COMMAND_LONG under arbitrary replies: ok implies the vehicle's COMMAND_ACK ACCEPTED
    for this command; the resends bump confirmation one by one within the budget."""
    tx = CommandTransaction(*VEH, CMD, gcs_system=GCS[0], gcs_component=GCS[1], retries=3)
    h = GroundHarness(tx)
    for op in ops:
        run_ground_op(h, op)
    h.finish()
    acks = [(m.command, m.result) for m in h.received("COMMAND_ACK")]
    final = [r for c, r in acks if c == CMD and r != M.MAV_RESULT_IN_PROGRESS]
    assert tx.result.ok == (bool(final) and final[0] == M.MAV_RESULT_ACCEPTED)
    confirmations = [m.confirmation for m in h.sent()]
    assert confirmations == list(range(len(confirmations))) and len(confirmations) <= 4


# ----------------------------------------------------------- end to end
class Channel:
    """Two machines and a radio whose every packet's fate hypothesis decides.

    ``fates`` is consumed one per packet (either direction), cyclically: ``("ok", i)``
    delivers it after ``LATENCY[i]``, ``("drop",)`` loses it, ``("dup", i, j)`` delivers two
    copies. With no fates every packet arrives after the shortest latency. Different
    latencies reorder.
    """

    LATENCY = (0.005, 0.02, 0.1, 0.4, 1.3, 3.0)

    def __init__(
        self, ground: Any, vehicle: VehicleMissionServer, fates: list, intruder: list = ()
    ) -> None:
        self.ground, self.vehicle = ground, vehicle
        self.fates = list(fates)
        self.sent = 0
        self.now = 0.0
        self.queue: list[tuple[float, int, str, bytes]] = []
        self.n = 0
        self.codecs = {
            "ground": mavlink2.MAVLink(None, srcSystem=GCS[0], srcComponent=GCS[1]),
            "vehicle": mavlink2.MAVLink(None, srcSystem=VEH[0], srcComponent=VEH[1]),
        }
        self.parser = mavlink2.MAVLink(None)
        codec = mavlink2.MAVLink(None, srcSystem=OTHER_GCS[0], srcComponent=OTHER_GCS[1])
        for at, msg in intruder:  # another station's packets, straight to the vehicle
            self.n += 1
            heapq.heappush(self.queue, (at, self.n, "vehicle", bytes(msg.pack(codec))))

    def flush(self) -> None:
        for name, machine, dest in (
            ("ground", self.ground, "vehicle"),
            ("vehicle", self.vehicle, "ground"),
        ):
            for msg in machine.drain():
                data = bytes(msg.pack(self.codecs[name]))
                fate = self.fates[self.sent % len(self.fates)] if self.fates else ("ok", 0)
                self.sent += 1
                delays = {"ok": fate[1:], "drop": (), "dup": fate[1:]}[fate[0]]
                for d in delays:
                    self.n += 1
                    heapq.heappush(self.queue, (self.now + self.LATENCY[d], self.n, dest, data))

    def run(self, until: Callable[[], bool], check: Callable[[], None], max_time: float) -> None:
        for _ in range(20_000):
            self.flush()
            check()
            if until():
                return
            best = self.queue[0][0] if self.queue else None
            timers = [
                t for t in (self.ground.next_timer(), self.vehicle.next_timer()) if t is not None
            ]
            if timers and (best is None or min(timers) < best):
                best = min(timers)
            if best is None or best > max_time:
                return
            self.now = max(self.now, best)
            if self.queue and self.queue[0][0] <= self.now:
                _, _, dest, data = heapq.heappop(self.queue)
                (msg,) = self.parser.parse_buffer(data)
                (self.vehicle if dest == "vehicle" else self.ground).receive(msg, self.now)
            else:
                self.ground.handle_timer(self.now)
                self.vehicle.handle_timer(self.now)
        raise AssertionError("channel did not settle")


# what another ground station sends meanwhile: none of it may change the mission or the
# transfer (a COUNT too big for the vehicle, items nobody announced or for another
# mission type, a cancel that is not the uploader's, downloads)
INTRUSION = st.tuples(
    st.floats(0.0, 20.0),
    st.sampled_from(["count_huge", "item", "item_fence", "cancel", "list", "request"]),
    st.integers(0, 5),
)


def intrusion_message(kind: str, seq: int) -> Any:
    return {
        "count_huge": lambda: M.MAVLink_mission_count_message(*VEH, 65535, 0),
        "item": lambda: item(seq, 7).to_int_message(*VEH),
        "item_fence": lambda: item(seq, 7, mission_type=1).to_int_message(*VEH),
        "cancel": lambda: M.MAVLink_mission_ack_message(*VEH, M.MAV_MISSION_OPERATION_CANCELLED, 0),
        "list": lambda: M.MAVLink_mission_request_list_message(*VEH, 0),
        "request": lambda: M.MAVLink_mission_request_int_message(*VEH, seq, 0),
    }[kind]()


FATE = st.one_of(
    st.tuples(st.just("ok"), st.integers(0, 5)),
    st.tuples(st.just("ok"), st.just(0)),
    st.tuples(st.just("drop")),
    st.tuples(st.just("dup"), st.integers(0, 5), st.integers(0, 5)),
)


@pytest.mark.parametrize("flavor_name", ["px4", "ardupilot"])
@settings(PROPERTY_SETTINGS, max_examples=300)
@given(
    n_old=st.integers(0, 5),
    n_new=st.integers(0, 5),
    fates=st.lists(FATE, max_size=30),
    intrusions=st.lists(INTRUSION, max_size=6),
)
def test_upload_through_a_hostile_channel_is_exact_or_old_never_mixed(
    flavor_name, n_old, n_new, fates, intrusions
):
    """Ground upload <-> vehicle over a lossy, duplicating, reordering channel: ok means the
    vehicle holds exactly the upload; PX4 only ever holds the old or the new mission;
    ArduPilot only the in-place mix; a following download that is ok is what the vehicle holds."""
    flavor = FLAVORS[flavor_name]()
    vehicle = VehicleMissionServer(*VEH, flavor, home=HOME)
    user_old = tuple(item(i, 5) for i in range(n_old))
    user_new = tuple(item(i, 6) for i in range(n_new))
    old = flavor.prepare_upload(user_old, HOME)
    new = flavor.prepare_upload(user_new, HOME)
    vehicle.load(old)
    timeouts = Timeouts()
    up = MissionUpload(*VEH, new, timeouts=timeouts, gcs_system=GCS[0], gcs_component=GCS[1])
    chan = Channel(
        up, vehicle, fates, [(at, intrusion_message(kind, seq)) for at, kind, seq in intrusions]
    )
    first = 1 if flavor.seq0_is_home else 0
    empty = flavor.prepare_upload((), HOME)

    def holds(mission) -> bool:
        return missions_equal(
            flavor.strip_download(vehicle.items()), flavor.strip_download(mission)
        )

    def check() -> None:
        assert vehicle.ignored["internal_error"] == 0
        if flavor.atomic_upload:
            assert holds(old) or holds(new) or holds(empty)
            return
        stored = vehicle.items()[first:]
        o, w = old[first:], new[first:]
        # new[:k] + old[k:limit] for some k, where limit is the count the vehicle cut to
        ok = any(
            missions_equal(stored, w[:k] + o[k:limit])
            for limit in {len(o), min(len(o), len(w))}
            for k in range(len(stored) + 1)
        )
        assert ok or holds(empty), (stored, o, w)

    up.start(0.0)
    chan.run(lambda: up.done, check, max_time=200.0)
    assert up.done, "the upload must end on its own timers"
    assert "internal error" not in (up.result.error or "")
    event(f"upload ended in {up.result.stage}")
    if up.result.ok:
        assert holds(new), (vehicle.items(), new)
    # settle: every timer on both sides plays out
    chan.run(lambda: False, check, max_time=chan.now + 60.0)
    assert not vehicle.busy
    if [e for e in vehicle.events if e[1] == "upload_done"]:
        assert holds(new)
    down = MissionDownload(*VEH, timeouts=timeouts, gcs_system=GCS[0], gcs_component=GCS[1])
    chan.ground = down
    down.start(chan.now)
    chan.run(lambda: down.done, check, max_time=chan.now + 200.0)
    assert down.done and "internal error" not in (down.result.error or "")
    if down.result.ok:
        assert missions_equal(
            flavor.strip_download(down.result.items), flavor.strip_download(vehicle.items())
        )
