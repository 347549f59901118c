"""Mission items, timeouts and results: the plain data of the mission protocol.

:class:`MissionItem` is one item in MISSION_ITEM_INT terms (``x``/``y`` are
integers: degrees * 1e7 for global frames). It converts to and from pymavlink
messages, accepting the legacy float MISSION_ITEM too. Equality for the purpose
of verifying an upload is :meth:`MissionItem.same_as` / :func:`missions_equal`,
which tolerate what a round trip through an autopilot legitimately changes
(float32 params, ``_INT`` versus non-``_INT`` global frame numbers, the
``current`` flag).
"""

from __future__ import annotations

import dataclasses
import math
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.errors import InvalidMissionError

__all__ = [
    "GLOBAL_FRAMES",
    "LOCAL_FRAMES",
    "MISSION_RESULT_NAMES",
    "MissionItem",
    "MissionResult",
    "Timeouts",
    "ack_name",
    "missions_equal",
    "normalize_frame",
    "renumber",
]

#: Frames whose x/y are latitude/longitude (degE7 in the ``_INT`` message).
GLOBAL_FRAMES = frozenset(
    {
        mavlink2.MAV_FRAME_GLOBAL,  # 0
        mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT,  # 3
        mavlink2.MAV_FRAME_GLOBAL_INT,  # 5
        mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,  # 6
        mavlink2.MAV_FRAME_GLOBAL_TERRAIN_ALT,  # 10
        mavlink2.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,  # 11
    }
)

#: Frames whose x/y are metres (x 1e4 in the ``_INT`` message).
LOCAL_FRAMES = frozenset(
    {
        mavlink2.MAV_FRAME_LOCAL_NED,  # 1
        mavlink2.MAV_FRAME_LOCAL_ENU,  # 4
        mavlink2.MAV_FRAME_LOCAL_OFFSET_NED,  # 7
        mavlink2.MAV_FRAME_BODY_NED,  # 8
        mavlink2.MAV_FRAME_BODY_OFFSET_NED,  # 9
    }
)

# The legacy (float) global frame numbers and their _INT twins.
_INT_TWIN = {
    mavlink2.MAV_FRAME_GLOBAL: mavlink2.MAV_FRAME_GLOBAL_INT,
    mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT: mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink2.MAV_FRAME_GLOBAL_TERRAIN_ALT: mavlink2.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
_LEGACY_TWIN = {v: k for k, v in _INT_TWIN.items()}

#: MAV_MISSION_RESULT value -> name, e.g. 13 -> "MAV_MISSION_INVALID_SEQUENCE".
MISSION_RESULT_NAMES: dict[int, str] = {
    value: entry.name for value, entry in mavlink2.enums["MAV_MISSION_RESULT"].items()
}


def ack_name(result: int | None) -> str:
    """The MAV_MISSION_RESULT name of ``result`` (``"none"`` for ``None``)."""
    if result is None:
        return "none"
    return MISSION_RESULT_NAMES.get(result, f"MAV_MISSION_RESULT({result})")


def normalize_frame(frame: int) -> int:
    """Map the legacy global frames 0/3/10 to their ``_INT`` twins 5/6/11.

    Both numbers mean the same altitude reference; autopilots answer a
    MISSION_REQUEST_INT with either (ArduPilot reports 3 for an item uploaded in 6).
    """
    return _INT_TWIN.get(frame, frame)


def _f32(value: float) -> float:
    """``value`` rounded to float32, as it travels in a MAVLink float field."""
    return struct.unpack("<f", struct.pack("<f", value))[0]


def _f32_equal(a: float, b: float) -> bool:
    fa, fb = _f32(a), _f32(b)
    if math.isnan(fa) and math.isnan(fb):
        return True
    return fa == fb


@dataclass(frozen=True)
class MissionItem:
    """One mission item, in MISSION_ITEM_INT terms.

    ``x``/``y`` are integers: latitude/longitude * 1e7 for the global frames
    (:data:`GLOBAL_FRAMES`), metres * 1e4 for local frames, and the raw
    param5/param6 for MAV_FRAME_MISSION (2). ``z`` is altitude in metres (or param7).
    """

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    mission_type: int = 0

    # ----------------------------------------------------------------- builders
    @classmethod
    def waypoint(
        cls,
        seq: int,
        lat: float,
        lon: float,
        alt: float,
        *,
        hold: float = 0.0,
        frame: int = mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        command: int = mavlink2.MAV_CMD_NAV_WAYPOINT,
        mission_type: int = 0,
    ) -> MissionItem:
        """A NAV_WAYPOINT (or another positional ``command``) at lat/lon (degrees), alt (m)."""
        return cls(
            seq=seq,
            frame=frame,
            command=command,
            param1=hold,
            x=int(round(lat * 1e7)),
            y=int(round(lon * 1e7)),
            z=float(alt),
            mission_type=mission_type,
        )

    # --------------------------------------------------------------- accessors
    @property
    def is_global(self) -> bool:
        """True when x/y are latitude/longitude."""
        return self.frame in GLOBAL_FRAMES

    @property
    def lat(self) -> float:
        """Latitude in degrees (meaningful for global frames only)."""
        return self.x / 1e7

    @property
    def lon(self) -> float:
        """Longitude in degrees (meaningful for global frames only)."""
        return self.y / 1e7

    def replace(self, **changes: Any) -> MissionItem:
        """A copy with ``changes`` applied (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)

    # -------------------------------------------------------------- conversion
    def to_int_message(
        self, target_system: int, target_component: int
    ) -> mavlink2.MAVLink_mission_item_int_message:
        """This item as a MISSION_ITEM_INT addressed to ``target_system/component``."""
        return mavlink2.MAVLink_mission_item_int_message(
            target_system,
            target_component,
            self.seq,
            self.frame,
            self.command,
            self.current,
            self.autocontinue,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x,
            self.y,
            self.z,
            self.mission_type,
        )

    def to_float_message(
        self, target_system: int, target_component: int, *, frame: int | None = None
    ) -> mavlink2.MAVLink_mission_item_message:
        """This item as a legacy (float x/y) MISSION_ITEM.

        Global x/y become degrees, local x/y metres. ``frame`` overrides the frame
        number written (e.g. to send 3 instead of 6, as MAVProxy does).
        """
        fx, fy = self._float_xy()
        return mavlink2.MAVLink_mission_item_message(
            target_system,
            target_component,
            self.seq,
            self.frame if frame is None else frame,
            self.command,
            self.current,
            self.autocontinue,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            fx,
            fy,
            self.z,
            self.mission_type,
        )

    def _float_xy(self) -> tuple[float, float]:
        if self.frame in GLOBAL_FRAMES:
            return self.x / 1e7, self.y / 1e7
        if self.frame in LOCAL_FRAMES:
            return self.x / 1e4, self.y / 1e4
        return float(self.x), float(self.y)

    @classmethod
    def from_message(cls, msg: Any) -> MissionItem:
        """Build an item from a MISSION_ITEM_INT or a legacy MISSION_ITEM.

        A legacy item's float x/y are converted to the integer convention
        (degrees -> degE7 for global frames, metres -> 1e4 for local frames,
        rounded otherwise). The frame number is kept as given: compare with
        :meth:`same_as`, which treats 0/5, 3/6 and 10/11 as one frame.

        Raises:
            InvalidMissionError: ``msg`` is not a mission item, or holds
                non-finite coordinates.
        """
        mtype = msg.get_type()
        frame = int(msg.frame)
        if mtype == "MISSION_ITEM_INT":
            x, y = int(msg.x), int(msg.y)
        elif mtype == "MISSION_ITEM":
            fx, fy = float(msg.x), float(msg.y)
            if not (math.isfinite(fx) and math.isfinite(fy)):
                if frame in GLOBAL_FRAMES or frame in LOCAL_FRAMES:
                    raise InvalidMissionError(f"non-finite x/y in MISSION_ITEM seq {msg.seq}")
                fx = 0.0 if not math.isfinite(fx) else fx
                fy = 0.0 if not math.isfinite(fy) else fy
            scale = 1e7 if frame in GLOBAL_FRAMES else 1e4 if frame in LOCAL_FRAMES else 1.0
            x, y = int(round(fx * scale)), int(round(fy * scale))
        else:
            raise InvalidMissionError(f"not a mission item: {mtype}")
        return cls(
            seq=int(msg.seq),
            frame=frame,
            command=int(msg.command),
            current=int(msg.current),
            autocontinue=int(msg.autocontinue),
            param1=float(msg.param1),
            param2=float(msg.param2),
            param3=float(msg.param3),
            param4=float(msg.param4),
            x=x,
            y=y,
            z=float(msg.z),
            mission_type=int(getattr(msg, "mission_type", 0) or 0),
        )

    # ---------------------------------------------------------------- equality
    def same_as(self, other: MissionItem, *, position_tolerance: int = 1) -> bool:
        """True when ``other`` is this item as an autopilot would store and report it.

        Compares seq, command, frame (0~5, 3~6, 10~11), autocontinue, params and
        z as float32 (NaN equals NaN), and x/y to within ``position_tolerance``
        units (1 = 1e-7 degree, about 1 cm, for global frames). ``current`` and
        ``mission_type`` are not compared: the vehicle owns the current item.
        """
        if (
            self.seq != other.seq
            or self.command != other.command
            or normalize_frame(self.frame) != normalize_frame(other.frame)
            or int(self.autocontinue) != int(other.autocontinue)
        ):
            return False
        for a, b in (
            (self.param1, other.param1),
            (self.param2, other.param2),
            (self.param3, other.param3),
            (self.param4, other.param4),
            (self.z, other.z),
        ):
            if not _f32_equal(a, b):
                return False
        return (
            abs(self.x - other.x) <= position_tolerance
            and abs(self.y - other.y) <= position_tolerance
        )


def missions_equal(
    a: Sequence[MissionItem], b: Sequence[MissionItem], *, position_tolerance: int = 1
) -> bool:
    """True when two missions hold the same items in the same order (see ``same_as``).

    This is the check behind "verify an upload by downloading and comparing":
    ``missions_equal(flavor.prepare_upload(items), downloaded)`` or, in user terms,
    ``missions_equal(items, flavor.strip_download(downloaded))``.
    """
    return len(a) == len(b) and all(
        x.same_as(y, position_tolerance=position_tolerance) for x, y in zip(a, b, strict=True)
    )


def renumber(items: Iterable[MissionItem], *, start: int = 0) -> tuple[MissionItem, ...]:
    """The items with ``seq`` rewritten to ``start, start+1, ...``."""
    return tuple(item.replace(seq=start + i) for i, item in enumerate(items))


@dataclass(frozen=True)
class Timeouts:
    """Timeouts and retry budget of the ground-side mission machines.

    Defaults are the MAVLink mission protocol's: 1500 ms for a reply, 250 ms for
    an item during download, at most 5 retries.

    Attributes:
        message: seconds to wait for the reply to MISSION_COUNT,
            MISSION_REQUEST_LIST or MISSION_CLEAR_ALL before resending it; and,
            during an upload, the length of one silent window while waiting for
            the vehicle's next MISSION_REQUEST or its MISSION_ACK (the ground
            never resends items on its own: it gives up after
            ``max_retries + 1`` consecutive silent windows).
        item: seconds to wait for a MISSION_ITEM(_INT) after a
            MISSION_REQUEST_INT during a download before re-requesting it.
        max_retries: resends (or silent windows) allowed per stage; the
            counter resets whenever the peer makes progress.
        final_ack_windows: silent windows to wait for the MISSION_ACK once the
            last item is out. The vehicle re-requests a lost last item well
            within one window (PX4 250 ms, ArduPilot 1 s), so a longer silence
            almost always means the ACK itself was lost: the upload then ends
            with ``stage == "ack"`` and the caller verifies by download instead
            of waiting out the whole stage budget (9 s per lossy upload).
    """

    message: float = 1.5
    item: float = 0.25
    max_retries: int = 5
    final_ack_windows: int = 2

    def __post_init__(self) -> None:
        if self.message <= 0 or self.item <= 0 or self.max_retries < 0 or (
            self.final_ack_windows < 1
        ):
            raise ValueError(f"invalid timeouts: {self}")

    @property
    def stage_budget(self) -> float:
        """Longest a message-timed stage can wait without progress: (retries+1) x message."""
        return (self.max_retries + 1) * self.message


@dataclass(frozen=True)
class MissionResult:
    """Outcome of an upload, download or clear.

    Attributes:
        ok: the transfer completed and the vehicle accepted it.
        ack: the MAV_MISSION_RESULT that ended it (the vehicle's MISSION_ACK for
            upload/clear or a refusal; for a download, the ACK we sent), or
            ``None`` when it ended on a timeout.
        error: ``None`` on success, else a one-line reason naming the stage.
        retries: timer expiries over the whole transfer (resends + silent windows).
        items: uploaded items (upload), downloaded items (download), ``()`` for a
            clear; ``None`` when the transfer failed.
        stage: where it ended: ``"count"``, ``"items"``, ``"ack"`` (upload: all
            items sent but no ACK heard, so the vehicle *may* hold the new
            mission -- verify by download), ``"list"`` (download), ``"clear"``,
            ``"cancelled"``, or ``"done"`` on success.
    """

    ok: bool
    ack: int | None
    error: str | None
    retries: int
    items: tuple[MissionItem, ...] | None
    stage: str = "done"

    @property
    def ack_name(self) -> str:
        """``ack`` as a MAV_MISSION_RESULT name."""
        return ack_name(self.ack)
