"""The operating area, the no-go zones and the rally points, as a QGroundControl ``.plan``.

``[area] plan = "PATH"`` in a scenario (relative to the scenario file) names a ``.plan``
whose ``geoFence`` and ``rallyPoints`` describe the team's ground:

* ``geoFence.polygons[]``: ``{"inclusion": true|false, "polygon": [[lat, lon], ...]}``,
  an inclusion polygon bounds the operating area (with several, the vehicle must stay
  inside every one, as MAVLink's ``MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION`` says of
  each), an exclusion polygon is a no-go zone;
* ``geoFence.circles[]``: ``{"inclusion": ..., "circle": {"center": [lat, lon],
  "radius": metres}}``, the same for circles;
* ``rallyPoints.points[]``: ``[lat, lon, alt]`` (alt in metres above home), where a
  vehicle that breaches the fence returns to (the nearest of them or home).

The mission items of the plan are not read (hazfleet plans the missions). The area is
kept in the scenario as :class:`AreaSpec` (degrees, exactly as the file gives them, so
the fence uploaded to the vehicles is the file's to the 1e-7 degree), and written back
by :func:`plan_dict` (``hazfleet area export``) as a ``.plan`` QGroundControl opens.
A malformed plan is one :class:`~hazmodel.errors.AreaFileError` line naming the file,
the entry and the problem.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field

from hazmodel.errors import AreaFileError

__all__ = ["MAX_PLAN_BYTES", "MAX_VERTICES", "AreaSpec", "FenceCircle", "FencePolygon",
           "RallyPoint", "area_from_plan", "plan_dict", "read_area_plan"]

#: the largest ``.plan`` read
MAX_PLAN_BYTES = 8 << 20
#: the most vertices of one fence polygon (a vehicle's fence store holds a few hundred items)
MAX_VERTICES = 200

Lat = Annotated[float, Field(ge=-90, le=90, allow_inf_nan=False)]
Lon = Annotated[float, Field(ge=-180, le=180, allow_inf_nan=False)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class FencePolygon(_Model):
    """A fence polygon: its vertices ``(lat, lon)`` in order; inclusion or no-go."""

    inclusion: bool
    points: Annotated[tuple[tuple[Lat, Lon], ...], Field(min_length=3, max_length=MAX_VERTICES)]


class FenceCircle(_Model):
    """A fence circle: centre and radius (metres); inclusion or no-go."""

    inclusion: bool
    lat: Lat
    lon: Lon
    radius_m: Annotated[float, Field(gt=0, le=100_000, allow_inf_nan=False)]


class RallyPoint(_Model):
    """A rally (safe) point; ``alt`` in metres above home, as QGroundControl writes it."""

    lat: Lat
    lon: Lon
    alt: Annotated[float, Field(ge=-1000, le=10_000, allow_inf_nan=False)] = 0.0


class AreaSpec(_Model):
    """The team's ground as a ``.plan`` gives it (see the module docstring)."""

    polygons: tuple[FencePolygon, ...] = ()
    circles: tuple[FenceCircle, ...] = ()
    rally: tuple[RallyPoint, ...] = ()

    @property
    def zone_names(self) -> tuple[str, ...]:
        """A name for every no-go zone, exclusion polygons first then circles, as the
        messages and the map call them (``zone 1``, ``zone 2``...)."""
        count = sum(not p.inclusion for p in self.polygons) + sum(
            not c.inclusion for c in self.circles)
        return tuple(f"zone {k + 1}" for k in range(count))


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{what} must be a finite number, got {value!r}")
    return float(value)


def _lat_lon(pair: Any, what: str) -> tuple[float, float]:
    if not isinstance(pair, list) or len(pair) < 2:
        raise ValueError(f"{what} must be [lat, lon], got {pair!r}")
    lat, lon = _number(pair[0], f"{what} latitude"), _number(pair[1], f"{what} longitude")
    if not -90 <= lat <= 90:
        raise ValueError(f"{what}: latitude {lat:g} is outside [-90, 90]")
    if not -180 <= lon <= 180:
        raise ValueError(f"{what}: longitude {lon:g} is outside [-180, 180]")
    return lat, lon


def _inclusion(entry: dict, what: str) -> bool:
    value = entry.get("inclusion", True)  # QGroundControl's default, as MAVSDK reads it
    if not isinstance(value, bool):
        raise ValueError(f"{what}.inclusion must be true or false, got {value!r}")
    return value


def area_from_plan(data: Any, where: str) -> AreaSpec:
    """The :class:`AreaSpec` of a parsed ``.plan`` (``where`` names it in errors)."""

    def fail(message: str) -> AreaFileError:
        return AreaFileError(f"{where}: {message}")

    if not isinstance(data, dict) or data.get("fileType") != "Plan":
        raise fail('not a QGroundControl plan (fileType "Plan" expected)')
    fence = data.get("geoFence", {})
    rally = data.get("rallyPoints", {})
    if not isinstance(fence, dict) or not isinstance(rally, dict):
        raise fail("geoFence and rallyPoints must be objects")
    polygons, circles, points = [], [], []
    try:
        raw_polygons = fence.get("polygons", [])
        if not isinstance(raw_polygons, list):
            raise ValueError("geoFence.polygons must be a list")
        for i, entry in enumerate(raw_polygons):
            what = f"geoFence.polygons[{i}]"
            if not isinstance(entry, dict) or not isinstance(entry.get("polygon"), list):
                raise ValueError(f"{what} must be an object with a polygon list")
            vertices = tuple(_lat_lon(p, f"{what}.polygon[{k}]")
                             for k, p in enumerate(entry["polygon"]))
            if not 3 <= len(vertices) <= MAX_VERTICES:
                raise ValueError(f"{what}: {len(vertices)} vertices (a fence polygon has 3 to "
                                 f"{MAX_VERTICES})")
            polygons.append(FencePolygon(inclusion=_inclusion(entry, what), points=vertices))
        raw_circles = fence.get("circles", [])
        if not isinstance(raw_circles, list):
            raise ValueError("geoFence.circles must be a list")
        for i, entry in enumerate(raw_circles):
            what = f"geoFence.circles[{i}]"
            circle = entry.get("circle") if isinstance(entry, dict) else None
            if not isinstance(circle, dict):
                raise ValueError(f"{what} must be an object with a circle")
            lat, lon = _lat_lon(circle.get("center"), f"{what}.circle.center")
            radius = _number(circle.get("radius"), f"{what}.circle.radius")
            if not 0 < radius <= 100_000:
                raise ValueError(f"{what}.circle.radius {radius:g} m is not in (0, 100000]")
            circles.append(FenceCircle(inclusion=_inclusion(entry, what), lat=lat, lon=lon,
                                       radius_m=radius))
        raw_points = rally.get("points", [])
        if not isinstance(raw_points, list):
            raise ValueError("rallyPoints.points must be a list")
        for i, entry in enumerate(raw_points):
            what = f"rallyPoints.points[{i}]"
            lat, lon = _lat_lon(entry, what)
            alt = _number(entry[2], f"{what} altitude") if len(entry) > 2 else 0.0
            if not -1000 <= alt <= 10_000:
                raise ValueError(f"{what}: altitude {alt:g} m is outside [-1000, 10000]")
            points.append(RallyPoint(lat=lat, lon=lon, alt=alt))
    except ValueError as error:
        raise fail(str(error)) from None
    if not polygons and not circles:
        raise fail("geoFence has no polygon and no circle: no operating area, no no-go zone")
    return AreaSpec(polygons=tuple(polygons), circles=tuple(circles), rally=tuple(points))


def read_area_plan(path: str | Path, where: str | None = None) -> AreaSpec:
    """The :class:`AreaSpec` of the ``.plan`` at ``path``; every failure one
    :class:`AreaFileError` line (``where``: how it names the file)."""
    path = Path(path)
    where = where or str(path)
    try:
        with path.open("rb") as stream:
            raw = stream.read(MAX_PLAN_BYTES + 1)
        text = raw.decode("utf-8-sig")
    except FileNotFoundError:
        raise AreaFileError(f"{where}: no such plan file") from None
    except IsADirectoryError:
        raise AreaFileError(f"{where}: is a directory, not a plan file") from None
    except (OSError, UnicodeDecodeError) as error:
        raise AreaFileError(f"{where}: cannot read the plan: {error}") from None
    if len(raw) > MAX_PLAN_BYTES:
        raise AreaFileError(f"{where}: larger than {MAX_PLAN_BYTES >> 20} MiB")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise AreaFileError(f"{where}: not valid JSON: {error.msg} (line {error.lineno})") \
            from None
    return area_from_plan(data, where)


def plan_dict(area: AreaSpec, home: tuple[float, float, float]) -> dict[str, Any]:
    """A QGroundControl ``.plan`` holding ``area`` (no mission items; the planned home is
    the scenario's depot), as :func:`read_area_plan` and QGroundControl read it."""
    return {
        "fileType": "Plan",
        "geoFence": {
            "circles": [{"circle": {"center": [c.lat, c.lon], "radius": c.radius_m},
                         "inclusion": c.inclusion, "version": 1} for c in area.circles],
            "polygons": [{"inclusion": p.inclusion, "polygon": [list(v) for v in p.points],
                          "version": 1} for p in area.polygons],
            "version": 2,
        },
        "groundStation": "QGroundControl",
        "mission": {"cruiseSpeed": 15, "firmwareType": 12, "hoverSpeed": 5, "items": [],
                    "plannedHomePosition": [home[0], home[1], home[2]], "vehicleType": 2,
                    "version": 2},
        "rallyPoints": {"points": [[r.lat, r.lon, r.alt] for r in area.rally], "version": 2},
        "version": 1,
    }
