"""Mission files ground stations exchange: QGroundControl ``.plan`` and QGC WPL 110.

Both formats store the *user* mission: the items the vehicle should fly, in
order, plus a home position. Firmware details (ArduPilot's home item 0, PX4's
frame rule for DO items) are applied at upload time by the firmware flavour,
not stored here.

Inside fleet_link items are :class:`~fleet_link.mission.items.MissionItem`
(MISSION_ITEM_INT terms: integer degE7 x/y, ``_INT`` global frames). The files
use the legacy float convention -- degrees, and the non-``_INT`` global frame
numbers 0/3/10, which is what QGroundControl and Mission Planner write and
read. Reading converts to the ``_INT`` frames 5/6/11 and degE7 (rounded), writing
converts back, so ``read(write(m)) == m`` exactly for items whose global frames
are ``_INT`` ones.

* ``.plan`` (JSON): ``fileType "Plan"``, ``version 1``; ``mission`` with
  ``items`` (``SimpleItem``: ``command``, ``frame``, ``params[7]``,
  ``autoContinue``, ``doJumpId``), ``plannedHomePosition`` [lat, lon, alt],
  ``firmwareType``, ``vehicleType``, ``cruiseSpeed``, ``hoverSpeed``;
  ``geoFence`` and ``rallyPoints`` are kept verbatim. QGC writes NaN params as
  ``null``; they read back as NaN. ``ComplexItem`` (survey patterns) is
  rejected with a clear error -- expand it in QGroundControl first.
* ``.waypoints`` (QGC WPL 110): a header line, then one tab-separated line per
  item ``INDEX CURRENT FRAME COMMAND P1 P2 P3 P4 LAT LON ALT AUTOCONTINUE``;
  line index 0 is home; the mission items follow with index 1.. (seq 0..).

Malformed input raises :class:`~fleet_link.errors.MissionFileError` naming the
file and, for WPL, the 1-based line number.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fleet_link.errors import GeoError, MissionFileError
from fleet_link.geo import GeoPoint
from fleet_link.mission.items import GLOBAL_FRAMES, LOCAL_FRAMES, MissionItem

__all__ = [
    "MissionFile",
    "read_plan",
    "write_plan",
    "plan_to_dict",
    "plan_from_dict",
    "read_waypoints",
    "write_waypoints",
    "waypoints_to_text",
    "waypoints_from_text",
    "read_mission_file",
    "write_mission_file",
]

_TO_INT_FRAME = {0: 5, 3: 6, 10: 11}
_TO_LEGACY_FRAME = {v: k for k, v in _TO_INT_FRAME.items()}

MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_QUADROTOR = 2


def _empty_geofence() -> dict[str, Any]:
    return {"circles": [], "polygons": [], "version": 2}


def _empty_rally() -> dict[str, Any]:
    return {"points": [], "version": 2}


@dataclass(frozen=True)
class MissionFile:
    """A mission as stored in a file: items (seq 0..), home and metadata.

    ``geofence``/``rally_points`` are the ``.plan`` JSON objects, kept as-is.
    """

    items: tuple[MissionItem, ...]
    home: GeoPoint | None = None
    firmware_type: int = MAV_AUTOPILOT_PX4
    vehicle_type: int = MAV_TYPE_QUADROTOR
    cruise_speed: float = 15.0
    hover_speed: float = 5.0
    geofence: Mapping[str, Any] = field(default_factory=_empty_geofence)
    rally_points: Mapping[str, Any] = field(default_factory=_empty_rally)


# ---------------------------------------------------------------- conversions
def _to_file_xy(item: MissionItem) -> tuple[int, float, float]:
    """(frame, x, y) in file terms (legacy global frames, degrees / metres)."""
    frame = _TO_LEGACY_FRAME.get(item.frame, item.frame)
    if item.frame in GLOBAL_FRAMES:
        return frame, item.x / 1e7, item.y / 1e7
    if item.frame in LOCAL_FRAMES:
        return frame, item.x / 1e4, item.y / 1e4
    return frame, float(item.x), float(item.y)


def _from_file_xy(frame: int, fx: float, fy: float) -> tuple[int, int, int]:
    """(frame, x, y) in MISSION_ITEM_INT terms from file values."""
    int_frame = _TO_INT_FRAME.get(frame, frame)
    if not (math.isfinite(fx) and math.isfinite(fy)):
        if int_frame in GLOBAL_FRAMES or int_frame in LOCAL_FRAMES:
            raise ValueError("latitude/longitude (x/y) must be finite numbers")
        fx = 0.0 if not math.isfinite(fx) else fx
        fy = 0.0 if not math.isfinite(fy) else fy
    if int_frame in GLOBAL_FRAMES:
        if not -90.0 <= fx <= 90.0:
            raise ValueError(f"latitude {fx} is outside [-90, 90]")
        if not -180.0 <= fy <= 180.0:
            raise ValueError(f"longitude {fy} is outside [-180, 180]")
        return int_frame, int(round(fx * 1e7)), int(round(fy * 1e7))
    if int_frame in LOCAL_FRAMES:
        return int_frame, int(round(fx * 1e4)), int(round(fy * 1e4))
    return int_frame, int(round(fx)), int(round(fy))


def _num(value: Any, what: str) -> float:
    """A JSON number (``null`` -> NaN, as QGroundControl writes NaN)."""
    if value is None:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{what} must be a number, got {value!r}")
    return float(value)


def _json_num(value: float) -> float | int | None:
    if math.isnan(value):
        return None
    if math.isinf(value):
        raise MissionFileError(f"cannot write infinite value {value} to a .plan")
    return int(value) if float(value).is_integer() and abs(value) < 2**53 else float(value)


# ---------------------------------------------------------------------- .plan
def plan_to_dict(mission: MissionFile) -> dict[str, Any]:
    """The QGroundControl ``.plan`` JSON object for ``mission``."""
    items = []
    for i, item in enumerate(mission.items):
        frame, fx, fy = _to_file_xy(item)
        items.append(
            {
                "autoContinue": bool(item.autocontinue),
                "command": item.command,
                "doJumpId": i + 1,
                "frame": frame,
                "params": [
                    _json_num(item.param1),
                    _json_num(item.param2),
                    _json_num(item.param3),
                    _json_num(item.param4),
                    _json_num(fx),
                    _json_num(fy),
                    _json_num(item.z),
                ],
                "type": "SimpleItem",
            }
        )
    home = mission.home or _default_home(mission.items)
    return {
        "fileType": "Plan",
        "geoFence": dict(mission.geofence),
        "groundStation": "QGroundControl",
        "mission": {
            "cruiseSpeed": mission.cruise_speed,
            "firmwareType": mission.firmware_type,
            "hoverSpeed": mission.hover_speed,
            "items": items,
            "plannedHomePosition": [home.lat, home.lon, home.alt],
            "vehicleType": mission.vehicle_type,
            "version": 2,
        },
        "rallyPoints": dict(mission.rally_points),
        "version": 1,
    }


def _default_home(items: Sequence[MissionItem]) -> GeoPoint:
    for item in items:
        if item.frame in GLOBAL_FRAMES and (item.x or item.y):
            return GeoPoint(item.x / 1e7, item.y / 1e7, 0.0)
    return GeoPoint(0.0, 0.0, 0.0)


def plan_from_dict(data: Any, path: str | None = None) -> MissionFile:
    """Parse a ``.plan`` JSON object. Raises :class:`MissionFileError`."""

    def fail(message: str) -> MissionFileError:
        return MissionFileError(message, path=path)

    if not isinstance(data, dict):
        raise fail("a .plan must be a JSON object")
    if data.get("fileType") != "Plan":
        raise fail(f'fileType is {data.get("fileType")!r}, expected "Plan"')
    if data.get("version") != 1:
        raise fail(f"unsupported .plan version {data.get('version')!r} (expected 1)")
    mission = data.get("mission")
    if not isinstance(mission, dict):
        raise fail('missing "mission" object')
    raw_items = mission.get("items")
    if not isinstance(raw_items, list):
        raise fail('"mission.items" must be a list')
    items: list[MissionItem] = []
    for i, raw in enumerate(raw_items):
        where = f"mission.items[{i}]"
        if not isinstance(raw, dict):
            raise fail(f"{where} must be an object")
        kind = raw.get("type")
        if kind == "ComplexItem":
            raise fail(
                f"{where} is a ComplexItem ({raw.get('complexItemType', '?')}); "
                "only SimpleItem is supported -- expand it in QGroundControl first"
            )
        if kind != "SimpleItem":
            raise fail(f"{where} has type {kind!r}, expected SimpleItem")
        try:
            command = raw["command"]
            frame = raw["frame"]
            params = raw["params"]
        except KeyError as exc:
            raise fail(f"{where} lacks {exc.args[0]!r}") from None
        if isinstance(command, bool) or not isinstance(command, int) or not 0 <= command <= 65535:
            raise fail(f"{where}.command must be an integer 0..65535, got {command!r}")
        if isinstance(frame, bool) or not isinstance(frame, int) or not 0 <= frame <= 255:
            raise fail(f"{where}.frame must be an integer 0..255, got {frame!r}")
        if not isinstance(params, list) or len(params) != 7:
            raise fail(f"{where}.params must be a list of 7 numbers")
        try:
            p = [_num(v, f"{where}.params[{k}]") for k, v in enumerate(params)]
            int_frame, x, y = _from_file_xy(frame, p[4], p[5])
        except ValueError as exc:
            raise fail(f"{where}: {exc}") from None
        auto = raw.get("autoContinue", True)
        if not isinstance(auto, bool):
            raise fail(f"{where}.autoContinue must be true or false")
        items.append(
            MissionItem(
                seq=i,
                frame=int_frame,
                command=command,
                current=0,
                autocontinue=int(auto),
                param1=p[0],
                param2=p[1],
                param3=p[2],
                param4=p[3],
                x=x,
                y=y,
                z=0.0 if math.isnan(p[6]) else p[6],
                mission_type=0,
            )
        )
    home_raw = mission.get("plannedHomePosition")
    home = None
    if home_raw is not None:
        if not isinstance(home_raw, list) or len(home_raw) != 3:
            raise fail("mission.plannedHomePosition must be [lat, lon, alt]")
        try:
            lat, lon, alt = (_num(v, "plannedHomePosition") for v in home_raw)
            home = GeoPoint(lat, lon, 0.0 if math.isnan(alt) else alt)
        except (ValueError, GeoError) as exc:
            raise fail(f"mission.plannedHomePosition: {exc}") from None
    geofence = data.get("geoFence", _empty_geofence())
    rally = data.get("rallyPoints", _empty_rally())
    if not isinstance(geofence, dict) or not isinstance(rally, dict):
        raise fail("geoFence and rallyPoints must be objects")
    try:
        return MissionFile(
            items=tuple(items),
            home=home,
            firmware_type=int(mission.get("firmwareType", MAV_AUTOPILOT_PX4)),
            vehicle_type=int(mission.get("vehicleType", MAV_TYPE_QUADROTOR)),
            cruise_speed=float(mission.get("cruiseSpeed", 15.0)),
            hover_speed=float(mission.get("hoverSpeed", 5.0)),
            geofence=geofence,
            rally_points=rally,
        )
    except (TypeError, ValueError) as exc:
        raise fail(f"bad mission metadata: {exc}") from None


def write_plan(path: str | os.PathLike, mission: MissionFile) -> None:
    """Write ``mission`` as a QGroundControl ``.plan`` file."""
    text = json.dumps(plan_to_dict(mission), indent=4, sort_keys=True, allow_nan=False)
    Path(path).write_text(text + "\n", encoding="utf-8")


def read_plan(path: str | os.PathLike) -> MissionFile:
    """Read a QGroundControl ``.plan`` file. Raises :class:`MissionFileError`."""
    p = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionFileError(f"cannot read: {exc}", path=p) from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MissionFileError(f"not valid JSON: {exc.msg}", path=p, line=exc.lineno) from None
    return plan_from_dict(data, path=p)


# ------------------------------------------------------------------ WPL 110
WPL_HEADER = "QGC WPL 110"


def _fmt(value: float) -> str:
    if math.isnan(value):
        return "nan"
    if float(value).is_integer() and abs(value) < 1e15:
        return f"{value:.6f}"
    return repr(float(value))


def waypoints_to_text(mission: MissionFile) -> str:
    """``mission`` as QGC WPL 110 text (line index 0 is home)."""
    home = mission.home or _default_home(mission.items)
    lines = [WPL_HEADER]
    lines.append(
        "\t".join(
            ["0", "1", "0", "16", *(_fmt(0.0) for _ in range(4))]
            + [f"{home.lat:.8f}", f"{home.lon:.8f}", _fmt(home.alt), "1"]
        )
    )
    for i, item in enumerate(mission.items):
        frame, fx, fy = _to_file_xy(item)
        if item.frame in GLOBAL_FRAMES:
            xs, ys = f"{fx:.8f}", f"{fy:.8f}"
        else:
            xs, ys = _fmt(fx), _fmt(fy)
        fields = [
            str(i + 1),
            str(int(item.current)),
            str(frame),
            str(item.command),
            _fmt(item.param1),
            _fmt(item.param2),
            _fmt(item.param3),
            _fmt(item.param4),
            xs,
            ys,
            _fmt(item.z),
            str(int(item.autocontinue)),
        ]
        lines.append("\t".join(fields))
    return "\n".join(lines) + "\n"


def waypoints_from_text(text: str, path: str | None = None) -> MissionFile:
    """Parse QGC WPL 110 text. Raises :class:`MissionFileError` with the line number."""
    lines = text.splitlines()
    if not lines or not lines[0].strip().startswith(WPL_HEADER):
        raise MissionFileError(
            f"first line must be {WPL_HEADER!r} (QGC WPL 110 waypoint file)", path=path, line=1
        )
    home: GeoPoint | None = None
    items: list[MissionItem] = []
    expected_index = 0
    for lineno, line in enumerate(lines[1:], start=2):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        fields = stripped.split()
        if len(fields) != 12:
            raise MissionFileError(
                f"expected 12 tab-separated fields, found {len(fields)}", path=path, line=lineno
            )
        try:
            index, current, frame, command = (int(f) for f in fields[:4])
            values = [float(f) for f in fields[4:11]]
            autocontinue = int(fields[11])
        except ValueError as exc:
            raise MissionFileError(f"bad number: {exc}", path=path, line=lineno) from None
        if index != expected_index:
            raise MissionFileError(
                f"index {index} out of order (expected {expected_index})", path=path, line=lineno
            )
        if not 0 <= command <= 65535 or not 0 <= frame <= 255 or autocontinue not in (0, 1):
            raise MissionFileError(
                "command, frame or autocontinue out of range", path=path, line=lineno
            )
        if current not in (0, 1):
            raise MissionFileError(f"current must be 0 or 1, got {current}", path=path, line=lineno)
        expected_index += 1
        p1, p2, p3, p4, fx, fy, z = values
        if index == 0:
            try:
                home = GeoPoint(fx, fy, z if math.isfinite(z) else 0.0)
            except GeoError as exc:
                raise MissionFileError(f"home: {exc}", path=path, line=lineno) from None
            continue
        try:
            int_frame, x, y = _from_file_xy(frame, fx, fy)
        except ValueError as exc:
            raise MissionFileError(str(exc), path=path, line=lineno) from None
        if not math.isfinite(z):
            raise MissionFileError("altitude must be a finite number", path=path, line=lineno)
        items.append(
            MissionItem(
                seq=index - 1,
                frame=int_frame,
                command=command,
                current=current,
                autocontinue=autocontinue,
                param1=p1,
                param2=p2,
                param3=p3,
                param4=p4,
                x=x,
                y=y,
                z=z,
                mission_type=0,
            )
        )
    if home is None:
        raise MissionFileError("no home line (index 0)", path=path, line=len(lines) + 1)
    return MissionFile(items=tuple(items), home=home)


def write_waypoints(path: str | os.PathLike, mission: MissionFile) -> None:
    """Write ``mission`` as a QGC WPL 110 ``.waypoints`` file."""
    Path(path).write_text(waypoints_to_text(mission), encoding="utf-8")


def read_waypoints(path: str | os.PathLike) -> MissionFile:
    """Read a QGC WPL 110 file. Raises :class:`MissionFileError`."""
    p = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionFileError(f"cannot read: {exc}", path=p) from None
    return waypoints_from_text(text, path=p)


# ------------------------------------------------------------------ dispatch
_WPL_SUFFIXES = (".waypoints", ".txt", ".mission", ".wpl")


def read_mission_file(path: str | os.PathLike) -> MissionFile:
    """Read a ``.plan`` or a QGC WPL 110 file (by suffix; WPL also by its header)."""
    suffix = Path(path).suffix.lower()
    if suffix == ".plan":
        return read_plan(path)
    if suffix in _WPL_SUFFIXES:
        return read_waypoints(path)
    raise MissionFileError(
        f"unknown mission file type {suffix!r} (use .plan or .waypoints)", path=str(path)
    )


def write_mission_file(path: str | os.PathLike, mission: MissionFile) -> None:
    """Write a ``.plan`` or ``.waypoints`` file according to the suffix."""
    suffix = Path(path).suffix.lower()
    if suffix == ".plan":
        write_plan(path, mission)
    elif suffix in _WPL_SUFFIXES:
        write_waypoints(path, mission)
    else:
        raise MissionFileError(
            f"unknown mission file type {suffix!r} (use .plan or .waypoints)", path=str(path)
        )
