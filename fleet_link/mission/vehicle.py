"""The vehicle side of the mission protocol, behaving as PX4 or ArduPilot does.

:class:`VehicleMissionServer` is a pure state machine (same driving API as the
ground machines: ``receive(msg, now)``, ``handle_timer(now)``, ``next_timer()``,
``drain()``) holding a vehicle's stored missions. Its firmware behaviour comes
from a :class:`fleet_link.firmware.Flavor` (see the table there). It is used by
the in-memory protocol tests and by the in-repo SITL simulator.

It answers only messages addressed to its ``system_id`` (or to system 0, the
broadcast, when the flavour's ``accepts_broadcast_system`` says so, as
ArduPilot does) with target_component equal to its ``component_id``, 0
(broadcast) or 190 (MAV_COMP_ID_MISSIONPLANNER); replies go to the (sysid,
compid) found in the incoming message's header.

State table (:data:`VEHICLE_TRANSITIONS`, see :mod:`fleet_link.mission.machine`)::

    IDLE      -> RECEIVING   a MISSION_COUNT of 1..capacity items starts an upload
    RECEIVING -> IDLE        the last item stored (ACCEPTED), an item refused, the
                             uploader's OPERATION_CANCELLED, the idle timeout, or
                             (ArduPilot) the same uploader's new MISSION_COUNT

Downloads, clears and MISSION_SET_CURRENT are answered in IDLE without a stage
of their own (the vehicle keeps no per-download state, as both firmwares).
Timers: ``request_at`` (re-send the MISSION_REQUEST for the awaited item, every
``flavor.rerequest_period``) and ``abandon_at`` (give the upload up after
``flavor.upload_idle_timeout`` without an item); ``next_timer()`` is their minimum.

Hostile and broken input is refused or ignored, never raised, and counted in
``ignored`` by reason: a MISSION_COUNT beyond ``capacity`` (NO_SPACE; nothing
is allocated up front, items are stored as they arrive), an item with no
upload in progress (ERROR, no state change), an item of another mission type
(ERROR), an out-of-sequence item (PX4 ignores it, ArduPilot INVALID_SEQUENCE),
an item from a peer other than the uploader (PX4 ignores it, ArduPilot DENIED),
a request or list while busy (the flavour's busy ACK), an unsupported
mission type (UNSUPPORTED), and mission messages for another vehicle.
"""

from __future__ import annotations

import enum
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.mission.items import MissionItem, ack_name
from fleet_link.mission.machine import ProtocolMachine, check_table

if TYPE_CHECKING:
    from fleet_link.firmware import Flavor

__all__ = ["VEHICLE_TRANSITIONS", "VehicleMissionServer", "VehicleStage"]

log = logging.getLogger(__name__)

_M = mavlink2
_MISSION = _M.MAV_MISSION_TYPE_MISSION
_ALL_TYPES = _M.MAV_MISSION_TYPE_ALL
_TYPES = (_M.MAV_MISSION_TYPE_MISSION, _M.MAV_MISSION_TYPE_FENCE, _M.MAV_MISSION_TYPE_RALLY)


class VehicleStage(enum.StrEnum):
    """Stages of :class:`VehicleMissionServer`."""

    IDLE = "idle"  #: no upload in progress: downloads, clears and new uploads served
    RECEIVING = "receiving"  #: an upload in progress (``busy``)


_V = VehicleStage
VEHICLE_TRANSITIONS: dict[VehicleStage, frozenset[VehicleStage]] = {
    _V.IDLE: frozenset({_V.RECEIVING}),
    _V.RECEIVING: frozenset({_V.IDLE}),
}
check_table(VehicleStage, VEHICLE_TRANSITIONS, _V.IDLE)


@dataclass
class _Receiving:
    """An upload in progress on the vehicle (present exactly while RECEIVING)."""

    partner: tuple[int, int]
    mission_type: int
    count: int
    next_seq: int = 0
    buffer: list[MissionItem] = field(default_factory=list)  # PX4's inactive slot


class VehicleMissionServer(ProtocolMachine):
    """A vehicle's mission manager: stores missions and serves uploads, downloads, clears.

    Args:
        system_id, component_id: this vehicle's MAVLink ids.
        flavor: firmware behaviour (``PX4Flavor()``, ``ArduPilotFlavor()``).
        home: (lat deg, lon deg, alt m AMSL); ArduPilot reports it as seq 0.
        capacity: the largest MISSION_COUNT accepted (beyond it: NO_SPACE);
            ``flavor.max_items`` unless given.

    Attributes:
        changes: incremented whenever a stored mission changes (any type).
        on_mission_changed: optional callback ``f(mission_type)`` on every change.
        current: the current mission item (MISSION_SET_CURRENT / set_current).
        events: a log of ``(now, what, detail)`` tuples for tests and the simulator.
        ignored: a Counter of the messages ignored or refused, by reason.
        stage: :class:`VehicleStage` (IDLE or RECEIVING).
    """

    kind = "vehicle mission server"
    INITIAL = VehicleStage.IDLE
    TRANSITIONS = VEHICLE_TRANSITIONS
    TIMERS = ("request_at", "abandon_at")

    def __init__(
        self,
        system_id: int,
        component_id: int,
        flavor: Flavor,
        *,
        home: tuple[float, float, float] | None = None,
        capacity: int | None = None,
    ) -> None:
        super().__init__()
        self.system_id = system_id
        self.component_id = component_id
        self.flavor = flavor
        self.home = home if home is not None else (0.0, 0.0, 0.0)
        self.capacity = flavor.max_items if capacity is None else int(capacity)
        if not 0 <= self.capacity <= 65535:
            raise ValueError(f"capacity must be 0..65535, not {capacity}")
        self.changes = 0
        self.on_mission_changed: Callable[[int], None] | None = None
        self.current = 0
        self.events: list[tuple[float, str, Any]] = []
        #: RECEIVING: when to re-send the MISSION_REQUEST for the awaited item.
        self.request_at: float | None = None
        #: RECEIVING: when to abandon the upload (no item for the idle timeout).
        self.abandon_at: float | None = None
        self._missions: dict[int, list[MissionItem]] = {t: [] for t in _TYPES}
        if flavor.seq0_is_home:
            self._missions[_MISSION] = [self._home_item()]
        self._rx: _Receiving | None = None
        # the last completed upload (partner, type, count), while its mission is unchanged
        self._last_done: tuple[tuple[int, int], int, int] | None = None

    # ------------------------------------------------------------- public API
    def items(self, mission_type: int = 0) -> tuple[MissionItem, ...]:
        """The stored (active) mission of ``mission_type``, as a download would see it.

        For ArduPilot's mission, seq 0 is the home position.
        """
        items = list(self._missions[mission_type])
        if self.flavor.seq0_is_home and mission_type == _MISSION and items:
            items[0] = self._home_item()
        return tuple(items)

    def load(
        self, items: tuple[MissionItem, ...] | list[MissionItem], mission_type: int = 0
    ) -> None:
        """Replace a stored mission directly (simulator set-up, tests). Renumbers nothing."""
        self._missions[mission_type] = list(items)
        self._changed(mission_type)

    def set_home(self, lat: float, lon: float, alt: float) -> None:
        """Set the home position (reported as ArduPilot's seq 0)."""
        self.home = (lat, lon, alt)

    def set_current(self, seq: int) -> bool:
        """Make ``seq`` the current item; False when out of range."""
        if not 0 <= seq < max(1, len(self._missions[_MISSION])):
            return False
        self.current = seq
        return True

    @property
    def busy(self) -> bool:
        """True while an upload is in progress (stage RECEIVING)."""
        return self._stage is _V.RECEIVING

    def receive(self, msg: Any, now: float) -> None:
        """Feed one decoded incoming message. Never raises."""
        try:
            handler = self._HANDLERS.get(msg.get_type())
            if handler is None:
                return
            if not self._addressed_to_us(msg):
                self.ignored["not_for_us"] += 1
                return
            handler(self, msg, now)
        except Exception:
            log.exception("vehicle %d: error handling %r", self.system_id, msg)
            self._crashed(now)

    def handle_timer(self, now: float) -> None:
        """Re-request the awaited item or abandon a stalled upload, when due. Never raises."""
        try:
            rx = self._rx
            if rx is None:
                return
            if self._due("abandon_at", now):
                self._event(now, "upload_timeout", rx.next_seq)
                if self.flavor.timeout_ack is not None:
                    self._ack(rx.partner, self.flavor.timeout_ack, rx.mission_type)
                self._abort()
            elif self._due("request_at", now):
                self._request(rx, now)
        except Exception:
            log.exception("vehicle %d: error handling timer", self.system_id)
            self._crashed(now)

    # ---------------------------------------------------------------- helpers
    def _crashed(self, now: float) -> None:
        """An exception escaped a handler: count it, abandon any upload (never raises)."""
        self.ignored["internal_error"] += 1
        try:
            if self._rx is not None:
                self._event(now, "upload_aborted", self._rx.next_seq)
                self._abort()
        except Exception:  # pragma: no cover - nothing may escape
            log.exception("vehicle %d: error while aborting", self.system_id)

    def _home_item(self) -> MissionItem:
        lat, lon, alt = self.home
        return MissionItem.waypoint(0, lat, lon, alt, frame=_M.MAV_FRAME_GLOBAL)

    def _addressed_to_us(self, msg: Any) -> bool:
        target = getattr(msg, "target_system", None)
        if target != self.system_id and not (target == 0 and self.flavor.accepts_broadcast_system):
            return False
        return getattr(msg, "target_component", 0) in (
            self.component_id,
            0,
            _M.MAV_COMP_ID_MISSIONPLANNER,
        )

    @staticmethod
    def _peer(msg: Any) -> tuple[int, int]:
        return (msg.get_srcSystem(), msg.get_srcComponent())

    def _event(self, now: float, what: str, detail: Any = None) -> None:
        self.events.append((now, what, detail))
        log.debug("vehicle %d: %s %s", self.system_id, what, detail)

    def _refuse(self, reason: str, peer: tuple[int, int], result: int | None, mtype: int) -> None:
        """Count a refused/ignored message; answer it with ``result`` unless None."""
        self.ignored[reason] += 1
        if result is not None:
            self._ack(peer, result, mtype)

    def _changed(self, mission_type: int) -> None:
        self._last_done = None  # a re-ACK may only confirm the mission still stored
        self.changes += 1
        if self.on_mission_changed is not None:
            self.on_mission_changed(mission_type)

    def _ack(self, peer: tuple[int, int], result: int, mission_type: int) -> None:
        self._send(_M.MAVLink_mission_ack_message(peer[0], peer[1], result, mission_type))

    def _request(self, rx: _Receiving, now: float) -> None:
        cls = (
            _M.MAVLink_mission_request_message
            if self.flavor.legacy_requests
            else _M.MAVLink_mission_request_int_message
        )
        self._send(cls(rx.partner[0], rx.partner[1], rx.next_seq, rx.mission_type))
        self.request_at = now + self.flavor.rerequest_period

    def _heard(self, now: float) -> None:
        """The uploader made progress: the idle timeout starts again."""
        self.abandon_at = now + self.flavor.upload_idle_timeout

    def _begin(self, rx: _Receiving, now: float) -> None:
        self._move(_V.RECEIVING)
        self._rx = rx
        self._last_done = None
        self._heard(now)
        self._request(rx, now)

    def _abort(self) -> None:
        """End the upload in progress: PX4 keeps the old mission; ArduPilot keeps the
        half-replaced one it has been writing into."""
        self._move(_V.IDLE)
        self._rx = None
        self._stop_timers()

    def _truncate(self, mission_type: int, count: int) -> None:
        """ArduPilot: at MISSION_COUNT, cut the stored mission to ``count`` items."""
        stored = self._missions[mission_type]
        keep = count
        if self.flavor.seq0_is_home and mission_type == _MISSION:
            keep = max(1, count)  # the home item survives
        if len(stored) > keep:
            del stored[keep:]
            self._changed(mission_type)

    def _clear(self, mission_type: int) -> None:
        if self.flavor.seq0_is_home and mission_type == _MISSION:
            self._missions[mission_type] = [self._home_item()]
        else:
            self._missions[mission_type] = []
        if mission_type == _MISSION:
            self.current = 0
        self._changed(mission_type)

    # --------------------------------------------------------------- handlers
    def _on_count(self, msg: Any, now: float) -> None:
        peer, mtype, count = self._peer(msg), int(msg.mission_type), int(msg.count)
        if mtype not in self._missions:
            self._refuse("unsupported_mission_type", peer, _M.MAV_MISSION_UNSUPPORTED, mtype)
            return
        rx = self._rx
        if rx is not None:
            if peer != rx.partner or mtype != rx.mission_type:
                self._event(now, "busy", peer)
                self._refuse("busy", peer, self.flavor.busy_ack, mtype)
                return
            if self.flavor.atomic_upload:
                # PX4: "looks like our MISSION_REQUEST was lost, try again"
                self._heard(now)
                if rx.next_seq == 0 and count == rx.count:
                    self._request(rx, now)
                else:
                    self.ignored["repeated_count"] += 1
                return
            # ArduPilot: the same uploader may restart (the count may have changed).
            self._event(now, "upload_restart", count)
            self._abort()
        if not 0 <= count <= self.capacity:
            self._event(now, "no_space", count)
            self._refuse("no_space", peer, _M.MAV_MISSION_NO_SPACE, mtype)
            return
        if count == 0:
            self._event(now, "cleared_by_count", mtype)
            self._clear(mtype)
            self._ack(peer, _M.MAV_MISSION_ACCEPTED, mtype)
            return
        if not self.flavor.atomic_upload:
            self._truncate(mtype, count)
        self._event(now, "upload_start", count)
        self._begin(_Receiving(partner=peer, mission_type=mtype, count=count), now)

    def _on_item(self, msg: Any, now: float) -> None:
        peer, mtype, seq = self._peer(msg), int(msg.mission_type), int(msg.seq)
        rx = self._rx
        if rx is None:
            last = self._last_done
            if (
                self.flavor.reack_last_item
                and last is not None
                and last[0] == peer
                and last[1] == mtype
                and seq == last[2] - 1
            ):
                self.ignored["repeated_last_item"] += 1
                self._ack(peer, _M.MAV_MISSION_ACCEPTED, mtype)  # PX4: our ACK was lost
            else:  # no transfer in progress: refused, nothing changes
                self._refuse("item_without_upload", peer, _M.MAV_MISSION_ERROR, mtype)
            return
        if mtype != rx.mission_type:
            self._refuse("wrong_mission_type", peer, _M.MAV_MISSION_ERROR, mtype)
            return
        if seq != rx.next_seq:
            self._refuse("wrong_seq", peer, self.flavor.wrong_seq_ack, mtype)
            return
        if peer != rx.partner:
            # ArduPilot checks the source and says so; PX4 drops it silently
            denied = _M.MAV_MISSION_DENIED if self.flavor.wrong_seq_ack is not None else None
            self._refuse("not_the_uploader", peer, denied, mtype)
            return
        try:
            item = MissionItem.from_message(msg)
        except Exception:
            result = _M.MAV_MISSION_INVALID
        else:
            result = self.flavor.check_item(item)
        if result != _M.MAV_MISSION_ACCEPTED:
            self._event(now, "item_refused", (seq, ack_name(result)))
            self._refuse("item_refused", rx.partner, result, mtype)
            self._abort()
            return
        self._heard(now)
        if self.flavor.atomic_upload:
            rx.buffer.append(item)
        else:
            self._store_in_place(mtype, item)
        rx.next_seq += 1
        if rx.next_seq < rx.count:
            self._request(rx, now)
            return
        # complete
        if self.flavor.atomic_upload:
            self._missions[mtype] = rx.buffer
            self._changed(mtype)
        if mtype == _MISSION:
            self.current = 0
        self._abort()
        self._last_done = (rx.partner, mtype, rx.count)
        self._event(now, "upload_done", rx.count)
        self._ack(rx.partner, _M.MAV_MISSION_ACCEPTED, mtype)

    def _store_in_place(self, mission_type: int, item: MissionItem) -> None:
        stored = self._missions[mission_type]
        if self.flavor.seq0_is_home and mission_type == _MISSION:
            if not stored:
                stored.append(self._home_item())  # after load([]): seq 0 is still home
            if item.seq == 0:
                return  # home is the vehicle's own; the placeholder is not written
        if item.seq < len(stored):
            stored[item.seq] = item
        else:
            stored.append(item)
        self._changed(mission_type)

    def _on_request_list(self, msg: Any, now: float) -> None:
        peer, mtype = self._peer(msg), int(msg.mission_type)
        if self._rx is not None:
            self._refuse("busy", peer, self.flavor.busy_ack, mtype)
            return
        if mtype not in self._missions:
            self._refuse("unsupported_mission_type", peer, _M.MAV_MISSION_UNSUPPORTED, mtype)
            return
        self._send(
            _M.MAVLink_mission_count_message(peer[0], peer[1], len(self.items(mtype)), mtype)
        )

    def _on_request(self, msg: Any, now: float) -> None:
        peer, mtype, seq = self._peer(msg), int(msg.mission_type), int(msg.seq)
        if self._rx is not None:
            self._refuse("busy", peer, self.flavor.busy_ack, mtype)
            return
        items = self.items(mtype) if mtype in self._missions else ()
        if not 0 <= seq < len(items):
            self._refuse("request_out_of_range", peer, _M.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return
        item = items[seq]
        item = item.replace(
            frame=self.flavor.report_frame(item.frame),
            current=int(mtype == _MISSION and seq == self.current),
            mission_type=mtype,
        )
        if msg.get_type() == "MISSION_REQUEST":
            self._send(item.to_float_message(peer[0], peer[1]))
        else:
            self._send(item.to_int_message(peer[0], peer[1]))

    def _on_clear(self, msg: Any, now: float) -> None:
        peer, mtype = self._peer(msg), int(msg.mission_type)
        if self._rx is not None:
            # PX4: "IGN CLEAR CMD: Busy", no answer; ArduPilot: ERROR
            self._refuse(
                "busy", peer, None if self.flavor.atomic_upload else _M.MAV_MISSION_ERROR, mtype
            )
            return
        types = _TYPES if mtype == _ALL_TYPES else (mtype,)
        if any(t not in self._missions for t in types):
            self._refuse("unsupported_mission_type", peer, _M.MAV_MISSION_UNSUPPORTED, mtype)
            return
        for t in types:
            self._clear(t)
        self._event(now, "cleared", mtype)
        self._ack(peer, _M.MAV_MISSION_ACCEPTED, mtype)

    def _on_ack(self, msg: Any, now: float) -> None:
        rx = self._rx
        if (
            rx is not None
            and self._peer(msg) == rx.partner
            and int(msg.type) == _M.MAV_MISSION_OPERATION_CANCELLED
        ):
            self._event(now, "upload_cancelled", rx.next_seq)
            self._abort()
        else:
            self.ignored["stray_ack"] += 1

    def _on_set_current(self, msg: Any, now: float) -> None:
        if self.set_current(int(msg.seq)):
            total = len(self._missions[_MISSION])
            self._send(_M.MAVLink_mission_current_message(self.current, total))
        else:
            self.ignored["set_current_out_of_range"] += 1

    _HANDLERS: dict[str, Callable[[VehicleMissionServer, Any, float], None]] = {
        "MISSION_COUNT": _on_count,
        "MISSION_ITEM": _on_item,
        "MISSION_ITEM_INT": _on_item,
        "MISSION_REQUEST_LIST": _on_request_list,
        "MISSION_REQUEST": _on_request,
        "MISSION_REQUEST_INT": _on_request,
        "MISSION_CLEAR_ALL": _on_clear,
        "MISSION_ACK": _on_ack,
        "MISSION_SET_CURRENT": _on_set_current,
    }
