"""Ground-side mission transfers: upload, download and clear, as pure state machines.

Each machine is in the style of h11/aioquic: no clock, no sleeping, no I/O.
The caller (the asyncio adapter, or a test's virtual-time loop) drives it::

    up = MissionUpload(sysid, 1, items)
    up.start(now)
    send(up.drain())
    while not up.done:
        # wait for a message or until up.next_timer()
        up.receive(msg, now)  # or: up.handle_timer(now)
        send(up.drain())
    up.result  # MissionResult

* ``receive(msg, now)`` takes a decoded pymavlink message. Messages from another
  (sysid, compid) than the target, of another mission_type, or (when
  ``gcs_system``/``gcs_component`` are given) addressed to somebody else, are
  ignored, as is everything after the machine is done.
* ``handle_timer(now)`` is a no-op unless ``now >= next_timer()``.
* ``drain()`` returns the pymavlink messages to send, in order; the link layer
  packs them with its own srcSystem/srcComponent.
* Neither ``receive`` nor ``handle_timer`` ever raises: a refusal or a timeout
  is ``result.ok is False`` with ``result.error`` naming the stage.

Protocol rules (MAVLink mission protocol, see ``shared/notes/MAVLINK.md``):

* Upload: MISSION_COUNT is the only message resent on silence (every
  ``timeouts.message``, at most ``max_retries`` times). Items are sent only when
  requested, always as MISSION_ITEM_INT (legacy MISSION_REQUEST is answered with
  MISSION_ITEM_INT too: both PX4 and ArduPilot accept it and it keeps 1e-7 degree
  precision). Every request in range is answered, repeated or not. After the
  first request the machine waits silently, giving up after ``max_retries + 1``
  consecutive windows without hearing the vehicle. MISSION_ACK ACCEPTED ends it
  successfully only once the last item has been sent (an earlier ACCEPTED is a
  stale duplicate and ignored); INVALID_SEQUENCE (ArduPilot's reply to a
  duplicated item) is non-fatal; any other error ACK ends the transfer -- except
  that an error ACK arriving after the last item was sent is held for one
  ``timeouts.item`` in case the vehicle's ACCEPTED is just behind it (a
  duplicated last item makes ArduPilot answer ERROR right after ACCEPTED, and
  the two can swap in transit).
* Download: MISSION_REQUEST_LIST is resent on silence; then each item is asked
  with MISSION_REQUEST_INT, re-asked every ``timeouts.item``; items for another
  seq and duplicate MISSION_COUNTs are ignored; the final MISSION_ACK ACCEPTED is
  sent once every item is in.
* Clear: MISSION_CLEAR_ALL is resent until a MISSION_ACK arrives.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.errors import InvalidMissionError, ProtocolStateError
from fleet_link.mission.items import MissionItem, MissionResult, Timeouts, ack_name

__all__ = ["MissionClear", "MissionDownload", "MissionUpload"]

log = logging.getLogger(__name__)

_ACCEPTED = mavlink2.MAV_MISSION_ACCEPTED
_INVALID_SEQUENCE = mavlink2.MAV_MISSION_INVALID_SEQUENCE
_CANCELLED = mavlink2.MAV_MISSION_OPERATION_CANCELLED


class _GroundTransfer:
    """Common machinery: peer filtering, outbox, timer, retry accounting, results."""

    _kind = "transfer"

    def __init__(
        self,
        target_system: int,
        target_component: int,
        *,
        mission_type: int = 0,
        timeouts: Timeouts = Timeouts(),  # noqa: B008 - frozen, shared safely
        gcs_system: int | None = None,
        gcs_component: int | None = None,
    ) -> None:
        if not 1 <= target_system <= 255:
            raise InvalidMissionError(f"target_system must be 1..255, not {target_system}")
        self.target_system = target_system
        self.target_component = target_component
        self.mission_type = mission_type
        self.timeouts = timeouts
        self.gcs_system = gcs_system
        self.gcs_component = gcs_component
        #: True once the transfer has ended (either way).
        self.done = False
        #: The outcome, set when ``done`` becomes True.
        self.result: MissionResult | None = None
        self.stage = "idle"
        self._outbox: list[Any] = []
        self._timer: float | None = None
        self._stage_retries = 0
        self._retries = 0
        self._started_at: float | None = None

    # ------------------------------------------------------------- public API
    def start(self, now: float) -> None:
        """Begin the transfer at time ``now`` (queues the first message).

        Raises:
            ProtocolStateError: when called twice.
        """
        if self._started_at is not None:
            raise ProtocolStateError(f"{self._kind} already started")
        self._started_at = now
        self._start(now)

    def receive(self, msg: Any, now: float) -> None:
        """Feed one decoded incoming message. Never raises."""
        if self.done or self._started_at is None:
            return
        try:
            if not self._accepts(msg):
                return
            self._receive(msg, now)
        except Exception as exc:  # a malformed message must not escape
            log.exception("%s: error handling %r", self._kind, msg)
            self._finish(False, None, f"{self.stage}: internal error on {msg!r}: {exc}")

    def handle_timer(self, now: float) -> None:
        """Process the timer if it is due (``now >= next_timer()``). Never raises."""
        if self.done or self._timer is None or now < self._timer:
            return
        try:
            self._retries += 1
            self._on_timeout(now)
        except Exception as exc:
            log.exception("%s: error handling timer", self._kind)
            self._finish(False, None, f"{self.stage}: internal error on timer: {exc}")

    def next_timer(self) -> float | None:
        """When ``handle_timer`` must next be called, or ``None`` (done / not started)."""
        return None if self.done else self._timer

    def drain(self) -> list[Any]:
        """Outgoing pymavlink messages queued since the last call, in order."""
        out, self._outbox = self._outbox, []
        return out

    def cancel(self, now: float) -> None:
        """Abandon the transfer: tell the vehicle (ACK OPERATION_CANCELLED) and fail."""
        if self.done or self._started_at is None:
            return
        if self.stage in ("items", "ack"):
            self._send_ack(_CANCELLED)
        self._finish(False, None, f"{self.stage}: cancelled by the ground station", "cancelled")

    # ---------------------------------------------------------------- helpers
    def _accepts(self, msg: Any) -> bool:
        if msg.get_srcSystem() != self.target_system:
            return False
        if self.target_component != 0 and msg.get_srcComponent() != self.target_component:
            return False
        if getattr(msg, "mission_type", self.mission_type) != self.mission_type:
            return False
        if self.gcs_system is not None:
            ts = getattr(msg, "target_system", 0)
            if ts not in (0, self.gcs_system):
                return False
        if self.gcs_component is not None:
            tc = getattr(msg, "target_component", 0)
            if tc not in (0, self.gcs_component):
                return False
        return True

    def _send(self, msg: Any) -> None:
        self._outbox.append(msg)

    def _send_ack(self, result: int) -> None:
        self._send(
            mavlink2.MAVLink_mission_ack_message(
                self.target_system, self.target_component, result, self.mission_type
            )
        )

    def _finish(
        self,
        ok: bool,
        ack: int | None,
        error: str | None,
        stage: str | None = None,
        items: tuple[MissionItem, ...] | None = None,
    ) -> None:
        stage = stage or ("done" if ok else self.stage)
        self.done = True
        self._timer = None
        self.stage = stage
        self.result = MissionResult(
            ok=ok, ack=ack, error=error, retries=self._retries, items=items, stage=stage
        )
        if ok:
            log.info("%s to %d/%d done", self._kind, self.target_system, self.target_component)
        else:
            log.warning(
                "%s to %d/%d failed: %s",
                self._kind,
                self.target_system,
                self.target_component,
                error,
            )

    # ------------------------------------------------------------ subclass API
    def _start(self, now: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _receive(self, msg: Any, now: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _on_timeout(self, now: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError


class MissionUpload(_GroundTransfer):
    """Upload ``items`` (seq 0..n-1) to a vehicle; an empty list clears it.

    ``result.items`` is the uploaded tuple on success. A result with
    ``stage == "ack"`` means every item went out but no ACK came back: the
    vehicle may or may not hold the new mission, so verify by download.

    Shape the items for the firmware first (``flavor.prepare_upload``).

    Raises:
        InvalidMissionError: items are not numbered 0..n-1 in order.
    """

    _kind = "mission upload"

    def __init__(
        self,
        target_system: int,
        target_component: int,
        items: Sequence[MissionItem],
        *,
        mission_type: int = 0,
        timeouts: Timeouts = Timeouts(),  # noqa: B008
        gcs_system: int | None = None,
        gcs_component: int | None = None,
    ) -> None:
        super().__init__(
            target_system,
            target_component,
            mission_type=mission_type,
            timeouts=timeouts,
            gcs_system=gcs_system,
            gcs_component=gcs_component,
        )
        items = tuple(items)
        for i, item in enumerate(items):
            if item.seq != i:
                raise InvalidMissionError(f"item {i} has seq {item.seq}; renumber the mission")
        if len(items) > 65535:
            raise InvalidMissionError(f"{len(items)} items: MISSION_COUNT is a uint16")
        self.items = tuple(
            it if it.mission_type == mission_type else it.replace(mission_type=mission_type)
            for it in items
        )
        self._sent: set[int] = set()
        self._held_error: int | None = None

    def _start(self, now: float) -> None:
        self.stage = "count"
        self._send_count()
        self._timer = now + self.timeouts.message

    def _send_count(self) -> None:
        self._send(
            mavlink2.MAVLink_mission_count_message(
                self.target_system, self.target_component, len(self.items), self.mission_type
            )
        )

    @property
    def _last_sent(self) -> bool:
        return bool(self.items) and (len(self.items) - 1) in self._sent

    def _receive(self, msg: Any, now: float) -> None:
        mtype = msg.get_type()
        if mtype in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            seq = int(msg.seq)
            if not 0 <= seq < len(self.items):
                log.warning("upload: vehicle requested seq %d of %d; ignored", seq, len(self.items))
                return
            self._send(self.items[seq].to_int_message(self.target_system, self.target_component))
            self._sent.add(seq)
            self.stage = "ack" if self._last_sent else "items"
            self._stage_retries = 0
            self._timer = now + self.timeouts.message
        elif mtype == "MISSION_ACK":
            result = int(msg.type)
            if result == _ACCEPTED:
                if not self.items or self._last_sent:
                    self._finish(True, result, None, items=self.items)
                else:
                    log.debug("upload: ACCEPTED before the last item was sent: stale, ignored")
            elif result == _INVALID_SEQUENCE:
                # ArduPilot's answer to a duplicated item: the transfer goes on.
                log.debug("upload: INVALID_SEQUENCE (non-fatal)")
                if self.stage != "count":
                    self._stage_retries = 0
                    self._timer = now + self.timeouts.message
            elif self.stage == "ack":
                # Every item is out. An error now may be the vehicle complaining
                # about a duplicated copy of the last item after it completed
                # (ArduPilot answers MAV_MISSION_ERROR, "no transfer"), racing its
                # ACCEPTED: hold the verdict for one item timeout.
                if self._held_error is None:
                    log.debug("upload: %s after the last item; holding", ack_name(result))
                    self._held_error = result
                    self._timer = now + self.timeouts.item
            else:
                self._fail_ack(result)

    def _fail_ack(self, result: int) -> None:
        self._finish(
            False, result, f"{self.stage}: vehicle refused the upload with {ack_name(result)}"
        )

    def _on_timeout(self, now: float) -> None:
        if self._held_error is not None:
            self._fail_ack(self._held_error)
            return
        budget = self.timeouts.max_retries
        if self.stage == "ack":
            budget = min(budget, self.timeouts.final_ack_windows - 1)
        if self._stage_retries >= budget:
            if self.stage == "count":
                error = (
                    f"count: no MISSION_REQUEST after sending MISSION_COUNT "
                    f"{self.timeouts.max_retries + 1} times"
                )
            elif self.stage == "ack":
                error = (
                    "ack: all items sent but no MISSION_ACK; the vehicle may hold "
                    "the new mission (verify by download)"
                )
                self._send_ack(_CANCELLED)
            else:
                missing = min(set(range(len(self.items))) - self._sent, default=len(self.items))
                error = f"items: the vehicle stopped requesting items (next unsent seq {missing})"
                self._send_ack(_CANCELLED)
            self._finish(False, None, error)
            return
        self._stage_retries += 1
        if self.stage == "count":
            log.debug("upload: resending MISSION_COUNT (%d)", self._stage_retries)
            self._send_count()
        self._timer = now + self.timeouts.message


class MissionDownload(_GroundTransfer):
    """Download the vehicle's mission; ``result.items`` holds it on success.

    The items are as the vehicle reports them (ArduPilot's seq 0 is its home:
    ``flavor.strip_download`` removes it). The final MISSION_ACK is sent.
    """

    _kind = "mission download"

    def __init__(
        self,
        target_system: int,
        target_component: int,
        *,
        mission_type: int = 0,
        timeouts: Timeouts = Timeouts(),  # noqa: B008
        gcs_system: int | None = None,
        gcs_component: int | None = None,
    ) -> None:
        super().__init__(
            target_system,
            target_component,
            mission_type=mission_type,
            timeouts=timeouts,
            gcs_system=gcs_system,
            gcs_component=gcs_component,
        )
        self.count: int | None = None
        self._items: list[MissionItem] = []

    def _start(self, now: float) -> None:
        self.stage = "list"
        self._send_list()
        self._timer = now + self.timeouts.message

    def _send_list(self) -> None:
        self._send(
            mavlink2.MAVLink_mission_request_list_message(
                self.target_system, self.target_component, self.mission_type
            )
        )

    def _request(self, seq: int) -> None:
        self._send(
            mavlink2.MAVLink_mission_request_int_message(
                self.target_system, self.target_component, seq, self.mission_type
            )
        )

    def _receive(self, msg: Any, now: float) -> None:
        mtype = msg.get_type()
        if mtype == "MISSION_COUNT":
            if self.stage != "list":
                if int(msg.count) != self.count:
                    log.warning(
                        "download: second MISSION_COUNT %d (first %s); ignored",
                        msg.count,
                        self.count,
                    )
                return
            self.count = int(msg.count)
            self._stage_retries = 0
            if self.count == 0:
                self._send_ack(_ACCEPTED)
                self._finish(True, _ACCEPTED, None, items=())
                return
            self.stage = "items"
            self._request(0)
            self._timer = now + self.timeouts.item
        elif mtype in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            if self.stage != "items" or int(msg.seq) != len(self._items):
                return  # stale or duplicate
            self._items.append(MissionItem.from_message(msg))
            self._stage_retries = 0
            if len(self._items) == self.count:
                self._send_ack(_ACCEPTED)
                self._finish(True, _ACCEPTED, None, items=tuple(self._items))
                return
            self._request(len(self._items))
            self._timer = now + self.timeouts.item
        elif mtype == "MISSION_ACK":
            result = int(msg.type)
            if result != _ACCEPTED:
                self._finish(
                    False,
                    result,
                    f"{self.stage}: vehicle refused the download with {ack_name(result)}",
                )

    def _on_timeout(self, now: float) -> None:
        if self._stage_retries >= self.timeouts.max_retries:
            if self.stage == "list":
                error = (
                    f"list: no MISSION_COUNT after sending MISSION_REQUEST_LIST "
                    f"{self.timeouts.max_retries + 1} times"
                )
            else:
                error = (
                    f"items: no MISSION_ITEM for seq {len(self._items)} of {self.count} after "
                    f"{self.timeouts.max_retries + 1} requests"
                )
                self._send_ack(_CANCELLED)
            self._finish(False, None, error)
            return
        self._stage_retries += 1
        if self.stage == "list":
            self._send_list()
            self._timer = now + self.timeouts.message
        else:
            self._request(len(self._items))
            self._timer = now + self.timeouts.item


class MissionClear(_GroundTransfer):
    """Clear the vehicle's mission of ``mission_type`` (MISSION_CLEAR_ALL until ACKed)."""

    _kind = "mission clear"

    def _start(self, now: float) -> None:
        self.stage = "clear"
        self._send_clear()
        self._timer = now + self.timeouts.message

    def _send_clear(self) -> None:
        self._send(
            mavlink2.MAVLink_mission_clear_all_message(
                self.target_system, self.target_component, self.mission_type
            )
        )

    def _receive(self, msg: Any, now: float) -> None:
        if msg.get_type() != "MISSION_ACK":
            return
        result = int(msg.type)
        if result == _ACCEPTED:
            self._finish(True, result, None, items=())
        else:
            self._finish(False, result, f"clear: vehicle refused with {ack_name(result)}")

    def _on_timeout(self, now: float) -> None:
        if self._stage_retries >= self.timeouts.max_retries:
            self._finish(
                False,
                None,
                f"clear: no MISSION_ACK after sending MISSION_CLEAR_ALL "
                f"{self.timeouts.max_retries + 1} times",
            )
            return
        self._stage_retries += 1
        self._send_clear()
        self._timer = now + self.timeouts.message
