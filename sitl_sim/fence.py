"""The geofence a simulated vehicle enforces, and where its RTL goes.

:class:`FenceGuard` reads the FENCE and RALLY missions the vehicle's
:class:`~fleet_link.mission.vehicle.VehicleMissionServer` holds (uploaded by a ground
station, as the firmware's flavour stores them) into its home's east/north metres
(shapely): the allowed region is inside every inclusion polygon and circle and outside
every exclusion polygon and circle. Motion is exact straight segments
(:mod:`sitl_sim.kinematics`), so the guard answers, for a segment about to be flown,
the fraction of it at which the vehicle first leaves the allowed region
(:meth:`FenceGuard.first_exit`): the vehicle's breach is an event at that exact sim
time, never a sample that could miss a corner. :meth:`FenceGuard.return_point` is where
RTL goes: the nearest of the rally points and home, as both firmwares' RTL does with
rally points (PX4's default RTL_TYPE, ArduPilot's rally library).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import shapely
from pymavlink.dialects.v20 import common as mavlink2
from shapely.geometry import LineString, Point, Polygon

from fleet_link.mission.items import MissionItem

__all__ = ["FenceGuard"]

_M = mavlink2
_CIRCLE_SEGMENTS = 32  # per quarter circle


class FenceGuard:
    """A vehicle's fence and rally points in ENU metres (see the module docstring).

    ``to_enu(lat, lon) -> (east, north)``: the vehicle's own conversion around home."""

    def __init__(self, to_enu: Callable[[float, float], tuple[float, float]]) -> None:
        self.to_enu = to_enu
        self.allowed = None  # None: no fence held
        self.rally: list[tuple[float, float, float]] = []  # (east, north, alt) m

    @property
    def active(self) -> bool:
        return self.allowed is not None

    def load(self, fence: Sequence[MissionItem], rally: Sequence[MissionItem]) -> None:
        """Take the vehicle's stored FENCE and RALLY missions (malformed polygons, e.g. a
        partial upload, are skipped as a firmware would refuse to enable them)."""
        inclusions, exclusions = [], []
        items = list(fence)
        i = 0
        while i < len(items):
            item = items[i]
            if item.command in (_M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                                _M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION):
                count = max(1, int(round(item.param1)))
                run = items[i:i + count]
                if len(run) == count >= 3 and all(r.command == item.command for r in run):
                    shape = Polygon([self.to_enu(r.x / 1e7, r.y / 1e7) for r in run])
                    if shape.is_valid:
                        (inclusions if item.command ==
                         _M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION else exclusions
                         ).append(shape)
                i += count
                continue
            if item.command in (_M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
                                _M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION) and item.param1 > 0:
                disc = Point(self.to_enu(item.x / 1e7, item.y / 1e7)).buffer(
                    float(item.param1), quad_segs=_CIRCLE_SEGMENTS)
                (inclusions if item.command == _M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
                 else exclusions).append(disc)
            i += 1
        if not inclusions and not exclusions:
            self.allowed = None
        else:
            region = inclusions[0] if inclusions else Point(0, 0).buffer(1e7)
            for other in inclusions[1:]:
                region = region.intersection(other)
            for zone in exclusions:
                region = region.difference(zone)
            shapely.prepare(region)
            self.allowed = region
        self.rally = [(*self.to_enu(r.x / 1e7, r.y / 1e7), float(r.z)) for r in rally
                      if r.command == _M.MAV_CMD_NAV_RALLY_POINT]

    def outside(self, east: float, north: float) -> bool:
        """Whether the point is outside the allowed region (False without a fence)."""
        return self.allowed is not None and not self.allowed.covers(Point(east, north))

    def first_exit(self, p0: Sequence[float], p1: Sequence[float]) -> float | None:
        """The fraction (0..1) of the segment ``p0 -> p1`` (ENU m) at which it first leaves
        the allowed region, or None if it never does."""
        if self.allowed is None:
            return None
        if self.outside(p0[0], p0[1]):
            return 0.0
        length = math.hypot(p1[0] - p0[0], p1[1] - p0[1])
        if length == 0.0:
            return None
        line = LineString([(p0[0], p0[1]), (p1[0], p1[1])])
        out = line.difference(self.allowed)
        if out.is_empty:
            return None
        coords = shapely.get_coordinates(out)
        return float(min(line.project(Point(c)) for c in coords)) / length

    def return_point(self, east: float, north: float) -> tuple[float, float] | None:
        """The nearest rally point (east, north) if it is nearer than home, else None."""
        best, best_d = None, math.hypot(east, north)
        for r in self.rally:
            d = math.hypot(r[0] - east, r[1] - north)
            if d < best_d:
                best, best_d = (r[0], r[1]), d
        return best
