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
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.mission.items import MissionItem, ack_name

if TYPE_CHECKING:
    from fleet_link.firmware import Flavor

__all__ = ["VehicleMissionServer"]

log = logging.getLogger(__name__)

_M = mavlink2
_MISSION = _M.MAV_MISSION_TYPE_MISSION
_ALL_TYPES = _M.MAV_MISSION_TYPE_ALL
_TYPES = (_M.MAV_MISSION_TYPE_MISSION, _M.MAV_MISSION_TYPE_FENCE, _M.MAV_MISSION_TYPE_RALLY)


@dataclass
class _Receiving:
    """An upload in progress on the vehicle."""

    partner: tuple[int, int]
    mission_type: int
    count: int
    next_seq: int = 0
    last_rx: float = 0.0
    last_request: float = 0.0
    buffer: list[MissionItem] = field(default_factory=list)  # PX4's inactive slot


class VehicleMissionServer:
    """A vehicle's mission manager: stores missions and serves uploads, downloads, clears.

    Args:
        system_id, component_id: this vehicle's MAVLink ids.
        flavor: firmware behaviour (``PX4Flavor()``, ``ArduPilotFlavor()``).
        home: (lat deg, lon deg, alt m AMSL); ArduPilot reports it as seq 0.

    Attributes:
        changes: incremented whenever a stored mission changes (any type).
        on_mission_changed: optional callback ``f(mission_type)`` on every change.
        current: the current mission item (MISSION_SET_CURRENT / set_current).
        events: a log of ``(now, what, detail)`` tuples for tests and the simulator.
    """

    def __init__(
        self,
        system_id: int,
        component_id: int,
        flavor: Flavor,
        *,
        home: tuple[float, float, float] | None = None,
    ) -> None:
        self.system_id = system_id
        self.component_id = component_id
        self.flavor = flavor
        self.home = home if home is not None else (0.0, 0.0, 0.0)
        self.changes = 0
        self.on_mission_changed: Callable[[int], None] | None = None
        self.current = 0
        self.events: list[tuple[float, str, Any]] = []
        self._missions: dict[int, list[MissionItem]] = {t: [] for t in _TYPES}
        if flavor.seq0_is_home:
            self._missions[_MISSION] = [self._home_item()]
        self._rx: _Receiving | None = None
        self._last_done: tuple[tuple[int, int], int, int] | None = None  # partner, type, count
        self._outbox: list[Any] = []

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
        """True while an upload is in progress."""
        return self._rx is not None

    def receive(self, msg: Any, now: float) -> None:
        """Feed one decoded incoming message. Never raises."""
        try:
            if not self._addressed_to_us(msg):
                return
            handler = self._HANDLERS.get(msg.get_type())
            if handler is not None:
                handler(self, msg, now)
        except Exception:
            log.exception("vehicle %d: error handling %r", self.system_id, msg)

    def handle_timer(self, now: float) -> None:
        """Re-request the awaited item or abandon a stalled upload, when due."""
        rx = self._rx
        if rx is None:
            return
        if now >= rx.last_rx + self.flavor.upload_idle_timeout:
            self._event(now, "upload_timeout", rx.next_seq)
            if self.flavor.timeout_ack is not None:
                self._ack(rx.partner, self.flavor.timeout_ack, rx.mission_type)
            self._abort()
        elif now >= rx.last_request + self.flavor.rerequest_period:
            self._request(rx, now)

    def next_timer(self) -> float | None:
        """When ``handle_timer`` must next run (``None`` when idle)."""
        rx = self._rx
        if rx is None:
            return None
        return min(
            rx.last_rx + self.flavor.upload_idle_timeout,
            rx.last_request + self.flavor.rerequest_period,
        )

    def drain(self) -> list[Any]:
        """Outgoing pymavlink messages, in order."""
        out, self._outbox = self._outbox, []
        return out

    # ---------------------------------------------------------------- helpers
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

    def _changed(self, mission_type: int) -> None:
        self.changes += 1
        if self.on_mission_changed is not None:
            self.on_mission_changed(mission_type)

    def _ack(self, peer: tuple[int, int], result: int, mission_type: int) -> None:
        self._outbox.append(_M.MAVLink_mission_ack_message(peer[0], peer[1], result, mission_type))

    def _request(self, rx: _Receiving, now: float) -> None:
        cls = (
            _M.MAVLink_mission_request_message
            if self.flavor.legacy_requests
            else _M.MAVLink_mission_request_int_message
        )
        self._outbox.append(cls(rx.partner[0], rx.partner[1], rx.next_seq, rx.mission_type))
        rx.last_request = now

    def _abort(self) -> None:
        """End the upload in progress: PX4 keeps the old mission; ArduPilot keeps the
        half-replaced one it has been writing into."""
        self._rx = None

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
            self._ack(peer, _M.MAV_MISSION_UNSUPPORTED, mtype)
            return
        rx = self._rx
        if rx is not None:
            if peer != rx.partner or mtype != rx.mission_type:
                self._event(now, "busy", peer)
                self._ack(peer, self.flavor.busy_ack, mtype)
                return
            if self.flavor.atomic_upload:
                # PX4: "looks like our MISSION_REQUEST was lost, try again"
                rx.last_rx = now
                if rx.next_seq == 0 and count == rx.count:
                    self._request(rx, now)
                return
            # ArduPilot: the same uploader may restart (the count may have changed).
            self._rx = None
        if count > self.flavor.max_items:
            self._ack(peer, _M.MAV_MISSION_NO_SPACE, mtype)
            return
        if count == 0:
            self._event(now, "cleared_by_count", mtype)
            self._clear(mtype)
            self._ack(peer, _M.MAV_MISSION_ACCEPTED, mtype)
            return
        if not self.flavor.atomic_upload:
            self._truncate(mtype, count)
        self._rx = _Receiving(partner=peer, mission_type=mtype, count=count, last_rx=now)
        self._event(now, "upload_start", count)
        self._request(self._rx, now)

    def _on_item(self, msg: Any, now: float) -> None:
        peer, mtype = self._peer(msg), int(msg.mission_type)
        rx = self._rx
        if rx is None:
            last = self._last_done
            if (
                self.flavor.reack_last_item
                and last is not None
                and last[0] == peer
                and last[1] == mtype
                and int(msg.seq) == last[2] - 1
            ):
                self._ack(peer, _M.MAV_MISSION_ACCEPTED, mtype)  # PX4: our ACK was lost
            else:
                self._ack(peer, _M.MAV_MISSION_ERROR, mtype)  # no transfer in progress
            return
        if mtype != rx.mission_type:
            self._ack(peer, _M.MAV_MISSION_ERROR, mtype)
            return
        seq = int(msg.seq)
        if seq != rx.next_seq:
            if self.flavor.wrong_seq_ack is not None:
                self._ack(peer, self.flavor.wrong_seq_ack, mtype)
            return
        if peer != rx.partner:
            if self.flavor.wrong_seq_ack is not None:  # ArduPilot checks the source
                self._ack(peer, _M.MAV_MISSION_DENIED, mtype)
            return
        try:
            item = MissionItem.from_message(msg)
        except Exception:
            result = _M.MAV_MISSION_INVALID
        else:
            result = self.flavor.check_item(item)
        if result != _M.MAV_MISSION_ACCEPTED:
            self._event(now, "item_refused", (seq, ack_name(result)))
            self._ack(rx.partner, result, mtype)
            self._abort()
            return
        rx.last_rx = now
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
        self._rx = None
        self._last_done = (rx.partner, mtype, rx.count)
        self._event(now, "upload_done", rx.count)
        self._ack(rx.partner, _M.MAV_MISSION_ACCEPTED, mtype)

    def _store_in_place(self, mission_type: int, item: MissionItem) -> None:
        stored = self._missions[mission_type]
        if self.flavor.seq0_is_home and mission_type == _MISSION and item.seq == 0:
            return  # home is the vehicle's own; the placeholder is not written
        if item.seq < len(stored):
            stored[item.seq] = item
        else:
            stored.append(item)
        self._changed(mission_type)

    def _on_request_list(self, msg: Any, now: float) -> None:
        peer, mtype = self._peer(msg), int(msg.mission_type)
        if self._rx is not None:
            self._ack(peer, self.flavor.busy_ack, mtype)
            return
        if mtype not in self._missions:
            self._ack(peer, _M.MAV_MISSION_UNSUPPORTED, mtype)
            return
        self._outbox.append(
            _M.MAVLink_mission_count_message(peer[0], peer[1], len(self.items(mtype)), mtype)
        )

    def _on_request(self, msg: Any, now: float) -> None:
        peer, mtype, seq = self._peer(msg), int(msg.mission_type), int(msg.seq)
        if self._rx is not None:
            self._ack(peer, self.flavor.busy_ack, mtype)
            return
        items = self.items(mtype) if mtype in self._missions else ()
        if not 0 <= seq < len(items):
            self._ack(peer, _M.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return
        item = items[seq]
        item = item.replace(
            frame=self.flavor.report_frame(item.frame),
            current=int(mtype == _MISSION and seq == self.current),
            mission_type=mtype,
        )
        if msg.get_type() == "MISSION_REQUEST":
            self._outbox.append(item.to_float_message(peer[0], peer[1]))
        else:
            self._outbox.append(item.to_int_message(peer[0], peer[1]))

    def _on_clear(self, msg: Any, now: float) -> None:
        peer, mtype = self._peer(msg), int(msg.mission_type)
        if self._rx is not None:
            if self.flavor.atomic_upload:
                return  # PX4: "IGN CLEAR CMD: Busy", no answer
            self._ack(peer, _M.MAV_MISSION_ERROR, mtype)
            return
        types = _TYPES if mtype == _ALL_TYPES else (mtype,)
        if any(t not in self._missions for t in types):
            self._ack(peer, _M.MAV_MISSION_UNSUPPORTED, mtype)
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

    def _on_set_current(self, msg: Any, now: float) -> None:
        if self.set_current(int(msg.seq)):
            total = len(self._missions[_MISSION])
            self._outbox.append(_M.MAVLink_mission_current_message(self.current, total))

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
