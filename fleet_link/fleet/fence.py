"""A geofence and rally points as plain data, and as the mission items a vehicle stores.

:class:`Geofence` is what a mission uploads to every vehicle before its first round
(:class:`fleet_link.fleet.commands.UploadGeofence`): inclusion and exclusion polygons,
inclusion and exclusion circles, and rally points, in WGS-84 degrees. The MAVLink
mission protocol carries them as missions of their own (``mission_type`` FENCE = 1 and
RALLY = 2):

* a polygon is one item per vertex, ``MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION``
  (5001) or ``..._EXCLUSION`` (5002), ``param1`` = the polygon's vertex count on each;
* a circle is one item, ``MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION`` (5003) or
  ``..._EXCLUSION`` (5004), ``param1`` = the radius in metres;
* a rally point is one ``MAV_CMD_NAV_RALLY_POINT`` (5100), ``z`` its altitude above home.

Fence items use MAV_FRAME_GLOBAL_INT (x/y the position in 1e-7 degree), rally points
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, as MAVSDK imports a QGroundControl ``.plan``.
:func:`geofence_of_items` reads them back (a download), so a ground station can check
that a vehicle holds exactly the geometry it was given.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.mission.items import MissionItem, renumber

__all__ = ["FENCE", "RALLY", "FenceCircle", "FencePolygon", "Geofence", "fence_items",
           "geofence_of_items", "rally_items"]

_M = mavlink2
FENCE = _M.MAV_MISSION_TYPE_FENCE  # 1
RALLY = _M.MAV_MISSION_TYPE_RALLY  # 2
_INCLUDE, _EXCLUDE = (_M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                      _M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION)
_CIRCLE_IN, _CIRCLE_OUT = (_M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
                           _M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION)
_RALLY = _M.MAV_CMD_NAV_RALLY_POINT


@dataclass(frozen=True)
class FencePolygon:
    """A fence polygon: ``inclusion`` (stay inside) or not (stay out); vertices (lat, lon)."""

    inclusion: bool
    vertices: tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class FenceCircle:
    """A fence circle: ``inclusion`` or not; centre (lat, lon) and radius (m)."""

    inclusion: bool
    lat: float
    lon: float
    radius_m: float


@dataclass(frozen=True)
class Geofence:
    """A vehicle's fence and rally points (see the module docstring); rally points are
    (lat, lon, alt above home)."""

    polygons: tuple[FencePolygon, ...] = ()
    circles: tuple[FenceCircle, ...] = ()
    rally: tuple[tuple[float, float, float], ...] = ()


def _e7(deg: float) -> int:
    return int(round(deg * 1e7))


def fence_items(fence: Geofence) -> tuple[MissionItem, ...]:
    """The FENCE mission of ``fence``: every polygon's vertices, then the circles."""
    items = []
    for poly in fence.polygons:
        command = _INCLUDE if poly.inclusion else _EXCLUDE
        for lat, lon in poly.vertices:
            items.append(MissionItem(0, _M.MAV_FRAME_GLOBAL_INT, command,
                                     param1=float(len(poly.vertices)), x=_e7(lat), y=_e7(lon),
                                     mission_type=FENCE))
    for c in fence.circles:
        items.append(MissionItem(0, _M.MAV_FRAME_GLOBAL_INT,
                                 _CIRCLE_IN if c.inclusion else _CIRCLE_OUT,
                                 param1=float(c.radius_m), x=_e7(c.lat), y=_e7(c.lon),
                                 mission_type=FENCE))
    return renumber(items)


def rally_items(fence: Geofence) -> tuple[MissionItem, ...]:
    """The RALLY mission of ``fence``: one item per rally point."""
    return renumber(MissionItem(0, _M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, _RALLY,
                                x=_e7(lat), y=_e7(lon), z=float(alt), mission_type=RALLY)
                    for lat, lon, alt in fence.rally)


def geofence_of_items(fence: Sequence[MissionItem], rally: Sequence[MissionItem] = ()
                      ) -> Geofence:
    """The :class:`Geofence` a vehicle's FENCE and RALLY missions hold (positions to the
    1e-7 degree they are stored in). Raises ValueError for items that are no fence: an
    unknown command, or a polygon whose vertices do not add up to its count."""
    polygons: list[FencePolygon] = []
    circles: list[FenceCircle] = []
    items = list(fence)
    i = 0
    while i < len(items):
        item = items[i]
        if item.command in (_INCLUDE, _EXCLUDE):
            count = int(round(item.param1))
            run = items[i:i + count]
            if count < 3 or len(run) != count or any(
                    r.command != item.command or int(round(r.param1)) != count for r in run):
                raise ValueError(f"fence item {i}: a polygon of {count} vertices is not "
                                 f"{count} items of command {item.command}")
            polygons.append(FencePolygon(item.command == _INCLUDE,
                                         tuple((r.x / 1e7, r.y / 1e7) for r in run)))
            i += count
        elif item.command in (_CIRCLE_IN, _CIRCLE_OUT):
            circles.append(FenceCircle(item.command == _CIRCLE_IN, item.x / 1e7, item.y / 1e7,
                                       float(item.param1)))
            i += 1
        else:
            raise ValueError(f"fence item {i}: command {item.command} is not a fence vertex or "
                             "circle")
    points = []
    for k, item in enumerate(rally):
        if item.command != _RALLY:
            raise ValueError(f"rally item {k}: command {item.command} is not a rally point")
        points.append((item.x / 1e7, item.y / 1e7, float(item.z)))
    return Geofence(tuple(polygons), tuple(circles), tuple(points))
