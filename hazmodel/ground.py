"""The team's ground in kilometres: the operating area, its no-go zones, and the shortest
paths between any two points that keep inside the one and out of the others.

:class:`Ground` is the :class:`~hazmodel.area.AreaSpec` of a scenario projected to km
east and north of home (:mod:`hazmodel.geodesy`) as shapely geometry, with

* the **free space** the routes keep to: the operating area shrunk by the margin
  (``area.margin_m``) less every no-go zone grown by it (mitred, so a polygon keeps its
  corners; a circle is routed around as the regular polygon that circumscribes it);
* the **corners** of the free space where a shortest path can bend (its reflex
  vertices: the zones' grown corners and the area's inward corners), the classic
  visibility graph, and the shortest paths between corners (Floyd-Warshall);
* :meth:`Ground.network`: for a set of points (the depot and the sites) the matrix of
  shortest-path lengths between every pair (:attr:`Network.km`) and, for any leg, the
  corners a vehicle must fly through (:meth:`Network.corners`). A leg whose straight
  line stays in the free space is the straight line.

Visibility is tested against the free space of 0.9 times the margin, so legs along the
free space's own edges count as clear, and a vehicle flying a leg stays at least 0.9
margins from every zone and from the area's edge. :meth:`Ground.point_problem` says why
a point (a site, home, a rally point) may not be used: outside the area, inside a zone,
or nearer than the margin to either.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Point, Polygon
from shapely.geometry.polygon import orient
from shapely.ops import unary_union

from hazmodel.area import AreaSpec
from hazmodel.errors import AreaFileError
from hazmodel.geodesy import local_km

__all__ = ["CIRCLE_SIDES", "TEST_MARGIN", "Ground", "Network"]

#: sides of the regular polygon a no-go circle is routed around (it circumscribes the circle)
CIRCLE_SIDES = 32
#: the share of the margin that a leg must keep from zones and edges to count as clear
TEST_MARGIN = 0.9
_MITRE = {"join_style": "mitre", "mitre_limit": 10.0}


def _circle(center: np.ndarray, radius_km: float, outside: bool) -> Polygon:
    """A regular polygon around (``outside``: circumscribing) or inside a circle."""
    r = radius_km / math.cos(math.pi / CIRCLE_SIDES) if outside else radius_km
    angles = np.arange(CIRCLE_SIDES) * 2.0 * math.pi / CIRCLE_SIDES
    return Polygon(np.column_stack([center[0] + r * np.cos(angles),
                                    center[1] + r * np.sin(angles)]))


@dataclass(frozen=True)
class Zone:
    """A no-go zone: its name, the exact shape (a circle's true disc) and the polygon
    routes keep their margin from."""

    name: str
    exact: Polygon
    routed: Polygon
    center_km: tuple[float, float] | None = None  # circles: the exact test is by radius
    radius_km: float = 0.0

    def contains(self, xy: np.ndarray) -> bool:
        if self.center_km is not None:
            return math.hypot(xy[0] - self.center_km[0], xy[1] - self.center_km[1]) \
                < self.radius_km
        return bool(self.exact.contains(Point(xy)))


class Ground:
    """The area, the zones and the paths between them (see the module docstring).

    ``area``: the scenario's :class:`AreaSpec`; ``home``: (lat, lon, alt) of the depot;
    ``margin_m``: how far routes keep from zones and from the area's edge; ``where``:
    how errors name the plan file."""

    def __init__(self, area: AreaSpec, home: tuple[float, float, float], margin_m: float,
                 where: str = "area") -> None:
        self.spec = area
        self.home = home
        self.margin_km = margin_m / 1000.0
        self.where = where
        inclusions: list[Polygon] = []
        self.zones: list[Zone] = []
        names = iter(area.zone_names)
        for i, poly in enumerate(area.polygons):
            ring = local_km([p[0] for p in poly.points], [p[1] for p in poly.points], home)
            shape = Polygon(ring)
            if not shape.is_valid or shape.area <= 0:
                raise AreaFileError(f"{where}: geoFence.polygons[{i}] is not a simple polygon "
                                    f"({shapely.is_valid_reason(shape)})")
            if poly.inclusion:
                inclusions.append(shape)
            else:
                self.zones.append(Zone(next(names), shape, shape))
        for circle in area.circles:
            center = local_km(circle.lat, circle.lon, home)
            r = circle.radius_m / 1000.0
            if circle.inclusion:
                inclusions.append(_circle(center, r, outside=False))
            else:
                self.zones.append(Zone(next(names), Point(center).buffer(r, 64),
                                       _circle(center, r, outside=True),
                                       (float(center[0]), float(center[1])), r))
        self.area: Polygon | None = None
        if inclusions:
            area_km = inclusions[0]
            for other in inclusions[1:]:
                area_km = area_km.intersection(other)
            if area_km.is_empty or not isinstance(area_km, Polygon):
                raise AreaFileError(f"{where}: the inclusion polygons and circles do not "
                                    "overlap in one area")
            self.area = area_km
        m = self.margin_km
        self.free = self._space(m)
        self.test = self._space(TEST_MARGIN * m)
        self._obstacles = self._test_obstacles()
        self.corners = self._reflex_corners()
        self._corner_km, self._corner_next = self._corner_paths()

    # ------------------------------------------------------------------ geometry

    def _space(self, margin: float):
        """The area shrunk by ``margin`` less every zone grown by it."""
        blocked = unary_union([z.routed.buffer(margin, **_MITRE) for z in self.zones])
        if self.area is not None:
            inside = self.area.buffer(-margin, **_MITRE)
        else:  # no inclusion: a box well beyond every zone
            lo = np.array(blocked.bounds[:2]) - 1000.0 if self.zones else np.full(2, -1000.0)
            hi = np.array(blocked.bounds[2:]) + 1000.0 if self.zones else np.full(2, 1000.0)
            inside = shapely.box(lo[0], lo[1], hi[0], hi[1])
        return inside.difference(blocked) if self.zones else inside

    def _test_obstacles(self) -> shapely.STRtree:
        """What a clear leg may not touch: the grown zones and, outside the (shrunk) area,
        the rest of its convex hull (legs between points of the hull stay in it)."""
        m = TEST_MARGIN * self.margin_km
        parts = list(shapely.get_parts(unary_union(
            [z.routed.buffer(m, **_MITRE) for z in self.zones]))) if self.zones else []
        if self.area is not None:
            inside = self.area.buffer(-m, **_MITRE)
            outside = inside.convex_hull.difference(inside)
            if not outside.is_empty:
                parts += list(shapely.get_parts(outside))
        self._obstacle_parts = parts
        return shapely.STRtree(parts)

    def _reflex_corners(self) -> np.ndarray:
        """The free space's reflex vertices (where shortest paths bend), (K, 2) km."""
        out = []
        for poly in shapely.get_parts(self.free):
            poly = orient(poly, 1.0)  # exterior counter-clockwise, holes clockwise
            for ring in (poly.exterior, *poly.interiors):
                xy = np.asarray(ring.coords)[:-1]
                if len(xy) < 3:
                    continue
                before, after = np.roll(xy, 1, axis=0), np.roll(xy, -1, axis=0)
                a, b = xy - before, after - xy
                cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
                out.extend(xy[cross < -1e-12])
        return np.asarray(out, dtype=float).reshape(-1, 2)

    def clear(self, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """Whether each straight leg ``starts[k] -> ends[k]`` (km) keeps out of every
        obstacle (bool array)."""
        n = len(starts)
        ok = np.ones(n, dtype=bool)
        if n == 0 or not self._obstacle_parts:
            return ok
        lines = shapely.linestrings(np.stack([starts, ends], axis=1))
        hit, _ = self._obstacles.query(lines, predicate="intersects")
        ok[np.unique(hit)] = False
        return ok

    def _corner_paths(self) -> tuple[np.ndarray, np.ndarray]:
        """Shortest paths between corners: lengths (K, K) and the next corner on each."""
        c = self.corners
        k = len(c)
        dist = np.full((k, k), np.inf)
        nxt = np.tile(np.arange(k), (k, 1))
        if k:
            i, j = np.triu_indices(k, 1)
            vis = self.clear(c[i], c[j])
            d = np.hypot(*(c[j[vis]] - c[i[vis]]).T)
            dist[i[vis], j[vis]] = d
            dist[j[vis], i[vis]] = d
            np.fill_diagonal(dist, 0.0)
            for via in range(k):
                through = dist[:, via, None] + dist[None, via, :]
                better = through < dist
                dist = np.where(better, through, dist)
                nxt = np.where(better, nxt[:, via, None], nxt)
        return dist, nxt

    # ------------------------------------------------------------------ points

    def point_problem(self, xy_km, margin: bool = True) -> str | None:
        """Why the point ``xy_km`` cannot be a site or home (None: it can): outside the
        area, inside a zone, or (``margin``) nearer than the margin to either."""
        xy = np.asarray(xy_km, dtype=float)
        point = Point(xy)
        m_m = self.margin_km * 1000.0
        if self.area is not None:
            if not self.area.covers(point):
                return "lies outside the operating area"
            edge = self.area.exterior.distance(point) * 1000.0
            if margin and edge < m_m - 1e-6:
                return (f"lies {edge:.1f} m from the operating area's edge (keep "
                        f"area.margin_m = {m_m:g} m)")
        for zone in self.zones:
            if zone.contains(xy):
                return f"lies inside no-go {zone.name}"
            gap = zone.routed.distance(point) * 1000.0
            if margin and gap < m_m - 1e-6:
                return f"lies {gap:.1f} m from no-go {zone.name} (keep area.margin_m = {m_m:g} m)"
        return None

    def outlines(self) -> dict[str, object]:
        """The ground as the map and the figures draw it, plain data in km: ``boundary``
        (the operating area's outline, None without one), ``zones`` (each no-go zone's
        name and outline) and ``rally`` (the rally points)."""
        def ring(poly: Polygon) -> tuple[tuple[float, float], ...]:
            return tuple((float(x), float(y)) for x, y in np.asarray(poly.exterior.coords)[:-1])

        rally = local_km([r.lat for r in self.spec.rally], [r.lon for r in self.spec.rally],
                         self.home).reshape(-1, 2)
        return {"boundary": None if self.area is None else ring(self.area),
                "zones": tuple({"name": z.name, "outline": ring(z.exact)} for z in self.zones),
                "rally": tuple((float(x), float(y)) for x, y in rally)}

    def depot_km(self, points_km: np.ndarray) -> np.ndarray:
        """The shortest-path length from the depot (the origin) to each point (inf where
        none): the depot's row of :meth:`network`, without the rest of the matrix."""
        pts = np.asarray(points_km, dtype=float).reshape(-1, 2)
        home = np.zeros((1, 2))
        direct = np.hypot(pts[:, 0], pts[:, 1])
        out = np.where(self.clear(np.repeat(home, len(pts), axis=0), pts), direct, np.inf)
        c = self.corners
        if len(c) and not np.isfinite(out).all():
            from_home = np.where(self.clear(np.repeat(home, len(c), axis=0), c),
                                 np.hypot(c[:, 0], c[:, 1]), np.inf)
            to_corner = (from_home[:, None] + self._corner_km).min(axis=0)  # home -> corner
            for k, p in enumerate(pts):
                if np.isfinite(out[k]):
                    continue
                legs = np.where(self.clear(np.repeat(p[None], len(c), axis=0), c),
                                np.hypot(*(c - p).T), np.inf)
                out[k] = float((to_corner + legs).min())
        return out

    def network(self, points_km: np.ndarray) -> Network:
        """The shortest paths between the depot (node 0, the origin) and ``points_km``
        (node ``s + 1`` for row ``s``)."""
        return Network(self, np.vstack([np.zeros((1, 2)), np.asarray(points_km, dtype=float)]))


class Network:
    """Shortest paths between a set of nodes on a :class:`Ground`: :attr:`km` (N, N) and
    :meth:`corners` of any leg. Nodes outside the free space reach nothing (inf)."""

    #: rows of the (rows, corners, nodes) block reduced at once (memory, not speed)
    CHUNK = 64

    def __init__(self, ground: Ground, nodes: np.ndarray) -> None:
        self.ground = ground
        self.nodes = nodes
        n, c = len(nodes), ground.corners
        k = len(c)
        direct = np.hypot(nodes[:, None, 0] - nodes[None, :, 0],
                          nodes[:, None, 1] - nodes[None, :, 1])
        i, j = np.triu_indices(n, 1)
        vis = np.eye(n, dtype=bool)
        clear = ground.clear(nodes[i], nodes[j])
        vis[i, j] = clear
        vis[j, i] = clear
        # node -> corner legs (inf where not clear)
        to_corner = np.full((n, k), np.inf)
        if k:
            ni, ci = np.meshgrid(np.arange(n), np.arange(k), indexing="ij")
            ni, ci = ni.ravel(), ci.ravel()
            ok = ground.clear(nodes[ni], c[ci])
            to_corner[ni[ok], ci[ok]] = np.hypot(*(c[ci[ok]] - nodes[ni[ok]]).T)
        self.to_corner = to_corner
        km = np.where(vis, direct, np.inf)
        if k and not vis.all():
            # from corner a to node j: through the corners, min_b D[a, b] + leg(b, j)
            onward = np.full((k, n), np.inf)
            for start in range(0, n, self.CHUNK):
                block = ground._corner_km[:, :, None] + to_corner.T[None, :, start:start
                                                                    + self.CHUNK]
                onward[:, start:start + self.CHUNK] = block.min(axis=1)
            for start in range(0, n, self.CHUNK):
                rows = slice(start, start + self.CHUNK)
                via = (to_corner[rows, :, None] + onward[None, :, :]).min(axis=1)
                km[rows] = np.where(vis[rows], direct[rows], via)
        self.visible = vis
        self.km = km

    def corners(self, a: int, b: int) -> tuple[tuple[float, float], ...]:
        """The corners (km) a vehicle flies through on the leg from node ``a`` to node
        ``b``, in order: none when the straight line is clear (or nothing reaches)."""
        if self.visible[a, b] or not np.isfinite(self.km[a, b]):
            return ()
        g = self.ground
        total = (self.to_corner[a][:, None] + g._corner_km + self.to_corner[b][None, :])
        first, last = np.unravel_index(int(np.argmin(total)), total.shape)
        path = [int(first)]
        while path[-1] != last:
            path.append(int(g._corner_next[path[-1], last]))
        return tuple((float(g.corners[p, 0]), float(g.corners[p, 1])) for p in path)

    def route_corners(self, sites: tuple[int, ...]) -> tuple[tuple[tuple[float, float], ...],
                                                             ...]:
        """The corners of every leg of a route through ``sites`` (site ids) from the depot
        and back: ``len(sites) + 1`` tuples, the last the way home."""
        stops = [0, *(s + 1 for s in sites), 0]
        return tuple(self.corners(a, b) for a, b in zip(stops[:-1], stops[1:]))
