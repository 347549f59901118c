"""The mission upload, ground side, as a pure state machine (see :mod:`fleet_link.mission.ground`).

MISSION_COUNT is the only message resent on silence (every ``timeouts.message``, at
most ``max_retries`` times). Items are sent only when requested, always as
MISSION_ITEM_INT (legacy MISSION_REQUEST is answered with MISSION_ITEM_INT too: both
PX4 and ArduPilot accept it and it keeps 1e-7 degree precision). Every request in range
is answered, repeated or not. After the first request the machine waits silently,
giving up after ``max_retries + 1`` consecutive windows without hearing the vehicle.
MISSION_ACK ACCEPTED ends it successfully only once every item has been sent (an
earlier ACCEPTED is a stale duplicate, or a vehicle that skipped items, and is ignored:
sending the last item is not enough); INVALID_SEQUENCE (ArduPilot's reply to a
duplicated item) is non-fatal; any other error ACK ends the transfer -- except that an
error ACK arriving once every item was sent is held for one ``timeouts.item`` in case
the vehicle's ACCEPTED is just behind it (a duplicated last item makes ArduPilot answer
ERROR right after ACCEPTED, and the two can swap in transit).

Stages: IDLE -> COUNT -> ITEMS -> ACK -> DONE (ACK once every item has gone out;
COUNT -> ACK for a one-item mission; COUNT -> DONE for an empty one); any live stage
-> FAILED | CANCELLED (:data:`UPLOAD_TRANSITIONS`, checked at import).
"""

from __future__ import annotations

import enum
import logging
from collections.abc import Sequence
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.errors import InvalidMissionError
from fleet_link.mission.ground import GroundTransfer
from fleet_link.mission.items import MissionItem, Timeouts, ack_name
from fleet_link.mission.machine import check_table

__all__ = ["UPLOAD_TRANSITIONS", "MissionUpload", "UploadStage"]

log = logging.getLogger(__name__)

_ACCEPTED = mavlink2.MAV_MISSION_ACCEPTED
_INVALID_SEQUENCE = mavlink2.MAV_MISSION_INVALID_SEQUENCE
_CANCELLED = mavlink2.MAV_MISSION_OPERATION_CANCELLED

_f = frozenset


class UploadStage(enum.StrEnum):
    """Stages of :class:`MissionUpload`."""

    IDLE = "idle"  #: not started
    COUNT = "count"  #: MISSION_COUNT sent (and resent) until the first request
    ITEMS = "items"  #: answering requests; some item not sent yet
    ACK = "ack"  #: every item sent at least once; waiting for the vehicle's MISSION_ACK
    DONE = "done"
    FAILED = "failed"
    CANCELLED = "cancelled"


_U = UploadStage
UPLOAD_TRANSITIONS: dict[UploadStage, frozenset[UploadStage]] = {
    _U.IDLE: _f({_U.COUNT}),
    _U.COUNT: _f({_U.ITEMS, _U.ACK, _U.DONE, _U.FAILED, _U.CANCELLED}),
    _U.ITEMS: _f({_U.ITEMS, _U.ACK, _U.FAILED, _U.CANCELLED}),
    _U.ACK: _f({_U.ACK, _U.DONE, _U.FAILED, _U.CANCELLED}),
    _U.DONE: _f(),
    _U.FAILED: _f(),
    _U.CANCELLED: _f(),
}

check_table(UploadStage, UPLOAD_TRANSITIONS, _U.IDLE, _f({_U.DONE, _U.FAILED, _U.CANCELLED}),
            always=_f({_U.FAILED, _U.CANCELLED}))


class MissionUpload(GroundTransfer):
    """Upload ``items`` (seq 0..n-1) to a vehicle; an empty list clears it.

    ``result.items`` is the uploaded tuple on success. A result with
    ``stage == "ack"`` means every item went out but no ACK came back: the
    vehicle may or may not hold the new mission, so verify by download.

    Shape the items for the firmware first (``flavor.prepare_upload``).

    Timers: ``resend_at`` (COUNT: resend it; ITEMS/ACK: the end of a silent
    window) and ``hold_until`` (an error ACK once every item is out, held for one
    ``timeouts.item`` in case the vehicle's ACCEPTED is right behind it; the
    window timer is suspended meanwhile).

    Raises:
        InvalidMissionError: items are not numbered 0..n-1 in order.
    """

    kind = "mission upload"
    INITIAL = UploadStage.IDLE
    TRANSITIONS = UPLOAD_TRANSITIONS
    TERMINAL = _f({_U.DONE, _U.FAILED, _U.CANCELLED})
    TIMERS = ("resend_at", "hold_until")
    _CANCEL_TELLS = _f({"items", "ack"})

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
        #: Deadline of the held error ACK's verdict (see the class docstring).
        self.hold_until: float | None = None
        self._sent: set[int] = set()
        self._held_error: int | None = None

    def _start(self, now: float) -> None:
        self._move(_U.COUNT)
        self._send_count()
        self.resend_at = now + self.timeouts.message

    def _send_count(self) -> None:
        self._send(
            mavlink2.MAVLink_mission_count_message(
                self.target_system, self.target_component, len(self.items), self.mission_type
            )
        )

    @property
    def _all_sent(self) -> bool:
        """Every item has gone out at least once (only then can the vehicle hold the mission)."""
        return bool(self.items) and len(self._sent) == len(self.items)

    def _open_window(self, now: float) -> None:
        """Start a new silent window (progress was made); suspended while an error is held."""
        self._stage_retries = 0
        if self._held_error is None:
            self.resend_at = now + self.timeouts.message

    def _receive(self, msg: Any, now: float) -> None:
        mtype = msg.get_type()
        if mtype in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            seq = int(msg.seq)
            if not 0 <= seq < len(self.items):
                log.warning("upload: vehicle requested seq %d of %d; ignored", seq, len(self.items))
                self.ignored["request_out_of_range"] += 1
                return
            self._send(self.items[seq].to_int_message(self.target_system, self.target_component))
            self._sent.add(seq)
            self._move(_U.ACK if self._all_sent else _U.ITEMS)
            self._open_window(now)
        elif mtype == "MISSION_ACK":
            self._on_ack(int(msg.type), now)
        else:
            self.ignored["unexpected_" + mtype.lower()] += 1

    def _on_ack(self, result: int, now: float) -> None:
        if result == _ACCEPTED:
            if not self.items or self._all_sent:
                self._succeed(result, self.items)
            else:
                # stale (a previous upload's), or a vehicle that skipped items: either way
                # it cannot hold this mission yet
                log.debug("upload: ACCEPTED before every item was sent: stale, ignored")
                self.ignored["stale_accepted"] += 1
        elif result == _INVALID_SEQUENCE:
            # ArduPilot's answer to a duplicated item: the transfer goes on.
            log.debug("upload: INVALID_SEQUENCE (non-fatal)")
            if self._stage is not _U.COUNT:
                self._open_window(now)
        elif self._stage is _U.ACK:
            # Every item is out. An error now may be the vehicle complaining about a
            # duplicated copy of the last item after it completed (ArduPilot answers
            # MAV_MISSION_ERROR, "no transfer"), racing its ACCEPTED: hold the verdict
            # for one item timeout.
            if self._held_error is None:
                log.debug("upload: %s after the last item; holding", ack_name(result))
                self._held_error = result
                self.hold_until = now + self.timeouts.item
                self.resend_at = None
        else:
            self._refused(result)

    def _refused(self, result: int) -> None:
        self._fail(f"{self._stage}: vehicle refused the upload with {ack_name(result)}", result)

    def _on_timeout(self, now: float) -> None:
        if self._held_error is not None and self._due("hold_until", now):
            self._refused(self._held_error)
            return
        budget = self.timeouts.max_retries
        if self._stage is _U.ACK:
            budget = min(budget, self.timeouts.final_ack_windows - 1)
        if self._stage_retries >= budget:
            if self._stage is _U.COUNT:
                error = (
                    f"count: no MISSION_REQUEST after sending MISSION_COUNT "
                    f"{self.timeouts.max_retries + 1} times"
                )
            elif self._stage is _U.ACK:
                error = (
                    "ack: all items sent but no MISSION_ACK; the vehicle may hold "
                    "the new mission (verify by download)"
                )
                self._send_ack(_CANCELLED)
            else:
                missing = min(set(range(len(self.items))) - self._sent, default=len(self.items))
                error = f"items: the vehicle stopped requesting items (next unsent seq {missing})"
                self._send_ack(_CANCELLED)
            self._fail(error)
            return
        self._stage_retries += 1
        if self._stage is _U.COUNT:
            log.debug("upload: resending MISSION_COUNT (%d)", self._stage_retries)
            self._send_count()
        self.resend_at = now + self.timeouts.message
