"""Ground-side mission transfers as pure state machines: their base, download and clear.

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

(:class:`~fleet_link.mission.upload.MissionUpload` is in its own module, on
:class:`GroundTransfer`, the base defined here.)

* ``receive(msg, now)`` takes a decoded pymavlink message. Messages from another
  (sysid, compid) than the target, of another mission_type, or (when
  ``gcs_system``/``gcs_component`` are given) addressed to somebody else, are
  ignored, as is everything after the machine is done.
* ``handle_timer(now)`` is a no-op unless ``now >= next_timer()``.
* ``drain()`` returns the pymavlink messages to send, in order; the link layer
  packs them with its own srcSystem/srcComponent.
* Neither ``receive`` nor ``handle_timer`` ever raises: a refusal or a timeout
  is ``result.ok is False`` with ``result.error`` naming the stage.

Protocol rules (MAVLink mission protocol, see ``docs/mavlink-conventions.md``):

* Upload (:mod:`fleet_link.mission.upload`, on the base here): MISSION_COUNT is
  resent on silence, items are sent only when requested, ACCEPTED counts only once
  every item went out, an error ACK after the last item is held for one item timeout.
* Download: MISSION_REQUEST_LIST is resent on silence; then each item is asked
  with MISSION_REQUEST_INT, re-asked every ``timeouts.item``; items for another
  seq and duplicate MISSION_COUNTs are ignored; the final MISSION_ACK ACCEPTED is
  sent once every item is in.
* Clear: MISSION_CLEAR_ALL is resent until a MISSION_ACK arrives.

The machines are state tables (see :mod:`fleet_link.mission.machine`): each has
a stage enum (:class:`UploadStage`, :class:`DownloadStage`, :class:`ClearStage`),
a ``TRANSITIONS`` table every stage change is checked against, and named
timers (``resend_at``, and ``hold_until`` for the upload's held error ACK) whose
minimum is ``next_timer()``. Messages that are not for the transfer are
counted in ``ignored`` by reason.

=========== ===========================================================
upload      IDLE -> COUNT -> ITEMS -> ACK -> DONE (ACK once every item has
            gone out; COUNT -> ACK for a one-item mission; COUNT -> DONE for
            an empty one); any live stage -> FAILED | CANCELLED
download    IDLE -> LIST -> ITEMS -> DONE (LIST -> DONE for an empty
            mission); any live stage -> FAILED | CANCELLED
clear       IDLE -> CLEAR -> DONE; CLEAR -> FAILED | CANCELLED
=========== ===========================================================

``result.stage`` is ``"done"`` on success, ``"cancelled"`` after ``cancel``,
and otherwise the stage the transfer failed in (``"count"``, ``"items"``,
``"ack"``, ``"list"``, ``"clear"``); the machine itself is then in FAILED.
"""

from __future__ import annotations

import enum
import logging
from typing import Any, ClassVar

from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.errors import InvalidMissionError
from fleet_link.mission.items import MissionItem, MissionResult, Timeouts, ack_name
from fleet_link.mission.machine import GroundMachine, check_table

__all__ = [
    "CLEAR_TRANSITIONS",
    "DOWNLOAD_TRANSITIONS",
    "ClearStage",
    "DownloadStage",
    "GroundTransfer",
    "MissionClear",
    "MissionDownload",
]

log = logging.getLogger(__name__)

_ACCEPTED = mavlink2.MAV_MISSION_ACCEPTED
_INVALID_SEQUENCE = mavlink2.MAV_MISSION_INVALID_SEQUENCE
_CANCELLED = mavlink2.MAV_MISSION_OPERATION_CANCELLED

_f = frozenset


# ------------------------------------------------------------------ tables
class DownloadStage(enum.StrEnum):
    """Stages of :class:`MissionDownload`."""

    IDLE = "idle"
    LIST = "list"  #: MISSION_REQUEST_LIST sent (and resent) until MISSION_COUNT
    ITEMS = "items"  #: requesting item after item
    DONE = "done"
    FAILED = "failed"
    CANCELLED = "cancelled"


_D = DownloadStage
DOWNLOAD_TRANSITIONS: dict[DownloadStage, frozenset[DownloadStage]] = {
    _D.IDLE: _f({_D.LIST}),
    _D.LIST: _f({_D.ITEMS, _D.DONE, _D.FAILED, _D.CANCELLED}),
    _D.ITEMS: _f({_D.ITEMS, _D.DONE, _D.FAILED, _D.CANCELLED}),
    _D.DONE: _f(),
    _D.FAILED: _f(),
    _D.CANCELLED: _f(),
}


class ClearStage(enum.StrEnum):
    """Stages of :class:`MissionClear`."""

    IDLE = "idle"
    CLEAR = "clear"  #: MISSION_CLEAR_ALL sent (and resent) until a MISSION_ACK
    DONE = "done"
    FAILED = "failed"
    CANCELLED = "cancelled"


_C = ClearStage
CLEAR_TRANSITIONS: dict[ClearStage, frozenset[ClearStage]] = {
    _C.IDLE: _f({_C.CLEAR}),
    _C.CLEAR: _f({_C.DONE, _C.FAILED, _C.CANCELLED}),
    _C.DONE: _f(),
    _C.FAILED: _f(),
    _C.CANCELLED: _f(),
}

for _stages, _table in (
    (DownloadStage, DOWNLOAD_TRANSITIONS),
    (ClearStage, CLEAR_TRANSITIONS),
):
    check_table(
        _stages,
        _table,
        _stages.IDLE,
        _f({_stages.DONE, _stages.FAILED, _stages.CANCELLED}),
        always=_f({_stages.FAILED, _stages.CANCELLED}),
    )


# -------------------------------------------------------------------- base
class GroundTransfer(GroundMachine):
    """What the three mission transfers share on top of :class:`GroundMachine`:
    the mission_type filter, ACK sending, the MissionResult and retry accounting."""

    kind = "transfer"
    TIMERS: ClassVar[tuple[str, ...]] = ("resend_at",)
    #: Stages in which a cancel tells the vehicle (ACK OPERATION_CANCELLED).
    _CANCEL_TELLS: ClassVar[frozenset[str]] = frozenset()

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
        super().__init__(
            target_system, target_component, gcs_system=gcs_system, gcs_component=gcs_component
        )
        self.mission_type = mission_type
        self.timeouts = timeouts
        #: Deadline of the current message window (resend / re-request / give up).
        self.resend_at: float | None = None
        self.result: MissionResult | None = None
        self._stage_retries = 0  # consecutive windows without progress in this stage
        self._retries = 0  # timer expiries over the whole transfer

    # ---------------------------------------------------------------- helpers
    def _ignore_reason(self, msg: Any) -> str | None:
        reason = super()._ignore_reason(msg)
        if reason is None and getattr(msg, "mission_type", self.mission_type) != self.mission_type:
            return "other_mission_type"
        return reason

    def _send_ack(self, result: int) -> None:
        self._send(
            mavlink2.MAVLink_mission_ack_message(
                self.target_system, self.target_component, result, self.mission_type
            )
        )

    def _on_timer(self, now: float) -> None:
        self._retries += 1
        self._on_timeout(now)

    def _succeed(self, ack: int | None, items: tuple[MissionItem, ...]) -> None:
        self._end(
            type(self._stage).DONE,
            MissionResult(
                ok=True, ack=ack, error=None, retries=self._retries, items=items, stage="done"
            ),
        )
        log.info("%s to %d/%d done", self.kind, self.target_system, self.target_component)

    def _fail(self, error: str, ack: int | None = None) -> None:
        """End failed in the current stage (``result.stage`` names it)."""
        where = str(self._stage)
        self._end(
            type(self._stage).FAILED,
            MissionResult(
                ok=False, ack=ack, error=error, retries=self._retries, items=None, stage=where
            ),
        )
        log.warning(
            "%s to %d/%d failed: %s", self.kind, self.target_system, self.target_component, error
        )

    def _on_cancel(self, now: float) -> None:
        where = str(self._stage)
        if where in self._CANCEL_TELLS:
            self._send_ack(_CANCELLED)
        error = f"{where}: cancelled by the ground station"
        self._end(
            type(self._stage).CANCELLED,
            MissionResult(
                ok=False,
                ack=None,
                error=error,
                retries=self._retries,
                items=None,
                stage="cancelled",
            ),
        )
        log.warning(
            "%s to %d/%d failed: %s", self.kind, self.target_system, self.target_component, error
        )

    def _on_timeout(self, now: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError


# ---------------------------------------------------------------- download
class MissionDownload(GroundTransfer):
    """Download the vehicle's mission; ``result.items`` holds it on success.

    The items are as the vehicle reports them (ArduPilot's seq 0 is its home:
    ``flavor.strip_download`` removes it). The final MISSION_ACK is sent.
    Timer: ``resend_at`` (LIST: resend MISSION_REQUEST_LIST; ITEMS: re-request
    the awaited item). An item that does not decode (non-finite coordinates)
    is ignored and counted (``ignored["bad_item"]``) and asked again.
    """

    kind = "mission download"
    INITIAL = DownloadStage.IDLE
    TRANSITIONS = DOWNLOAD_TRANSITIONS
    TERMINAL = _f({_D.DONE, _D.FAILED, _D.CANCELLED})
    _CANCEL_TELLS = _f({"items"})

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
        self._move(_D.LIST)
        self._send_list()
        self.resend_at = now + self.timeouts.message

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

    def _complete(self) -> None:
        self._send_ack(_ACCEPTED)
        self._succeed(_ACCEPTED, tuple(self._items))

    def _receive(self, msg: Any, now: float) -> None:
        mtype = msg.get_type()
        if mtype == "MISSION_COUNT":
            if self._stage is not _D.LIST:
                if int(msg.count) != self.count:
                    log.warning(
                        "download: second MISSION_COUNT %d (first %s); ignored",
                        msg.count,
                        self.count,
                    )
                self.ignored["repeated_count"] += 1
                return
            self.count = int(msg.count)
            self._stage_retries = 0
            if self.count == 0:
                self._complete()
                return
            self._move(_D.ITEMS)
            self._request(0)
            self.resend_at = now + self.timeouts.item
        elif mtype in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            if self._stage is not _D.ITEMS or int(msg.seq) != len(self._items):
                self.ignored["stale_item"] += 1
                return  # stale or duplicate
            try:
                item = MissionItem.from_message(msg)
            except InvalidMissionError as exc:
                log.warning("download: %s; asking again", exc)
                self.ignored["bad_item"] += 1
                return
            self._items.append(item)
            self._stage_retries = 0
            if len(self._items) == self.count:
                self._complete()
                return
            self._move(_D.ITEMS)
            self._request(len(self._items))
            self.resend_at = now + self.timeouts.item
        elif mtype == "MISSION_ACK":
            result = int(msg.type)
            if result != _ACCEPTED:
                self._fail(
                    f"{self._stage}: vehicle refused the download with {ack_name(result)}", result
                )
            else:
                self.ignored["stray_accepted"] += 1
        else:
            self.ignored["unexpected_" + mtype.lower()] += 1

    def _on_timeout(self, now: float) -> None:
        if self._stage_retries >= self.timeouts.max_retries:
            if self._stage is _D.LIST:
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
            self._fail(error)
            return
        self._stage_retries += 1
        if self._stage is _D.LIST:
            self._send_list()
            self.resend_at = now + self.timeouts.message
        else:
            self._request(len(self._items))
            self.resend_at = now + self.timeouts.item


# ------------------------------------------------------------------- clear
class MissionClear(GroundTransfer):
    """Clear the vehicle's mission of ``mission_type`` (MISSION_CLEAR_ALL until ACKed).

    Timer: ``resend_at`` (resend MISSION_CLEAR_ALL, or give up).
    """

    kind = "mission clear"
    INITIAL = ClearStage.IDLE
    TRANSITIONS = CLEAR_TRANSITIONS
    TERMINAL = _f({_C.DONE, _C.FAILED, _C.CANCELLED})

    def _start(self, now: float) -> None:
        self._move(_C.CLEAR)
        self._send_clear()
        self.resend_at = now + self.timeouts.message

    def _send_clear(self) -> None:
        self._send(
            mavlink2.MAVLink_mission_clear_all_message(
                self.target_system, self.target_component, self.mission_type
            )
        )

    def _receive(self, msg: Any, now: float) -> None:
        if msg.get_type() != "MISSION_ACK":
            self.ignored["unexpected_" + msg.get_type().lower()] += 1
            return
        result = int(msg.type)
        if result == _ACCEPTED:
            self._succeed(result, ())
        else:
            self._fail(f"clear: vehicle refused with {ack_name(result)}", result)

    def _on_timeout(self, now: float) -> None:
        if self._stage_retries >= self.timeouts.max_retries:
            self._fail(
                f"clear: no MISSION_ACK after sending MISSION_CLEAR_ALL "
                f"{self.timeouts.max_retries + 1} times"
            )
            return
        self._stage_retries += 1
        self._send_clear()
        self.resend_at = now + self.timeouts.message
