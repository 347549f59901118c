"""What the web map draws, computed from a :class:`~planner.bus.state.MissionState`
(pure: no I/O, no clock).

Every position on the page is placed here, server-side, with the area's one projection
(:meth:`hazmodel.projection.AreaProjection.to_screen` on a ``CANVAS`` x ``CANVAS``
SVG view box), so the map, the terminal's character map
(:func:`planner.monitor.terminal.site_cells`, ``to_grid``) and the report's figures (``to_unit``)
place the sites the same way from the same data. The page's JavaScript only draws the
numbers it is given.

Beside the positions it works out what the page should say: the fleet grouped by kind
and naturally sorted (uav2 before uav10) with a summary per kind, which vehicles are at
home (collapsed into one count there), whether the mission ended (a planner that went
after its end "ended", a link closed after it "finished"), which round of the chart is
still in progress, the routes' colours and dash (:mod:`planner.report.route_style`, the
report's), the scale bars the page may pick from when zoomed, and the zoom at which site
numbers have room.

On the team's ground the area message also carries the operating area's outline, the
no-go zones and the rally points, drawn under the routes, and each route its path as
flown (with the detour corners around the zones) instead of straight legs; sites carry
the names of the team's file.

An optional basemap (``--tiles URL_TEMPLATE``, ``{z}/{x}/{y}`` web-mercator tiles of
the team's own tile server) is laid out here too: each tile's corners go from lat/lon
to km around home (:func:`fleet_link.geo.geodetic_to_enu_km`) and then through the
same projection.
"""

from __future__ import annotations

import math
import re
from typing import Any

from fleet_link.geo import GeoPoint, enu_km_to_geodetic, geodetic_to_enu_km
from hazmodel.projection import AreaProjection
from planner.bus.state import MissionState
from planner.report.route_style import ROUTE_STYLES, route_colour

__all__ = ["CANVAS", "fleet_order", "hazard_colour", "natural_key", "scale_bar", "scale_steps",
           "tile_layout", "view_model"]

#: the SVG view box is CANVAS x CANVAS pixels (the page scales it to fit)
CANVAS = 1000.0
#: a site's marker radius (view-box pixels), and the sigma ring's largest extra radius
#: (for the largest sigma seen, the prior's: the ring shrinks as the belief firms up)
SITE_R = 9.0
SIGMA_RING_MAX = 36.0
#: events the page lists
EVENTS_SHOWN = 12
#: a vehicle this close to home (view-box pixels) is at home: counted there, not labelled
HOME_RADIUS_PX = 14.0
#: site numbers show once sites are this far apart on the page (view-box pixels at zoom 1)
LABEL_SPACING_PX = 64.0
#: the map's route width (view-box pixels): the dash is in widths
ROUTE_WIDTH = 3.5
#: the order of the fleet's kinds on the page
KINDS = ("uav", "ugv")
#: tiles across the area a basemap aims at, at most (the zoom is chosen for it)
TILES_ACROSS = 4

_EARTH_M = 40_075_016.686  # the equator's length: web mercator's tile size at zoom 0

# a yellow-orange-red ramp (low to high believed hazard)
_RAMP = ((0.0, (255, 255, 204)), (0.25, (254, 217, 118)), (0.5, (253, 141, 60)),
         (0.75, (227, 26, 28)), (1.0, (128, 0, 38)))


def hazard_colour(mu: float, scale: float) -> str:
    """``#rrggbb`` of a believed mean on the map's ramp (0 to ``scale``)."""
    t = 0.0 if scale <= 0 else min(1.0, max(0.0, mu / scale))
    for (t0, c0), (t1, c1) in zip(_RAMP, _RAMP[1:]):
        if t <= t1:
            f = 0.0 if t1 == t0 else (t - t0) / (t1 - t0)
            rgb = (round(a + (b - a) * f) for a, b in zip(c0, c1))
            return "#{:02x}{:02x}{:02x}".format(*rgb)
    return "#{:02x}{:02x}{:02x}".format(*_RAMP[-1][1])


def scale_bar(projection: AreaProjection, size: float = CANVAS) -> dict[str, float]:
    """A round length (km) about a quarter of the area's width, and its pixels."""
    x_min, x_max, _, _ = projection.extent_km
    width_km = x_max - x_min
    target = width_km / 4.0
    steps = [m * 10.0 ** e for e in range(-3, 4) for m in (1.0, 2.0, 2.5, 5.0)]
    km = max((s for s in steps if s <= target), default=steps[0])
    return {"km": km, "px": km / width_km * size,
            "label": f"{km * 1000:g} m" if km < 1 else f"{km:g} km"}


def scale_steps(projection: AreaProjection, size: float = CANVAS) -> list[dict[str, Any]]:
    """Round lengths from a 256th to half the area's width, with their pixels: the page
    shows, at each zoom (up to 32 times), the longest that fits in a quarter of what it
    shows."""
    x_min, x_max, _, _ = projection.extent_km
    width_km = x_max - x_min
    steps = [m * 10.0 ** e for e in range(-4, 4) for m in (1.0, 2.0, 2.5, 5.0)]
    return [{"km": km, "px": km / width_km * size,
             "label": f"{km * 1000:g} m" if km < 1 else f"{km:g} km"}
            for km in steps if width_km / 256.0 <= km <= width_km / 2.0]


def natural_key(name: str) -> tuple:
    """Sort key that puts uav2 before uav10 (digit runs compare as numbers)."""
    return tuple((0, int(part), "") if part.isdigit() else (1, 0, part)
                 for part in re.split(r"(\d+)", name) if part)


def fleet_order(state: MissionState) -> list[str]:
    """Every vehicle the state knows, by kind (UAVs, UGVs, then the rest) and then
    naturally by name."""
    names = set(state.vehicles) | set(state.routes) | set(state.links)

    def key(name: str) -> tuple:
        v = state.vehicles.get(name)
        kind = v.kind if v is not None else None
        return (KINDS.index(kind) if kind in KINDS else len(KINDS), natural_key(name))

    return sorted(names, key=key)


def _summary(kind: str | None, vehicles: list[dict[str, Any]]) -> dict[str, Any]:
    """One kind's row: how many, by status, at home, links up, battery range."""
    by_status: dict[str, int] = {}
    for v in vehicles:
        by_status[v["status"] or "unknown"] = by_status.get(v["status"] or "unknown", 0) + 1
    batteries = [v["battery"] for v in vehicles if v["battery"] is not None]
    return {"kind": kind, "count": len(vehicles), "by_status": by_status,
            "at_home": sum(1 for v in vehicles if v["at_home"]),
            "links_up": sum(1 for v in vehicles if v["link"] is True),
            "battery_min": min(batteries) if batteries else None,
            "battery_max": max(batteries) if batteries else None,
            "battery_mean": _r(sum(batteries) / len(batteries)) if batteries else None}


def _tile_lon(x: float, z: int) -> float:
    return x / 2.0 ** z * 360.0 - 180.0


def _tile_lat(y: float, z: int) -> float:
    return math.degrees(math.atan(math.sinh(math.pi * (1.0 - 2.0 * y / 2.0 ** z))))


def _tile_xy(lat: float, lon: float, z: int) -> tuple[float, float]:
    n = 2.0 ** z
    lat_r = math.radians(lat)
    return ((lon + 180.0) / 360.0 * n,
            (1.0 - math.asinh(math.tan(lat_r)) / math.pi) / 2.0 * n)


def tile_cover(template: str, home: GeoPoint,
               extent_km: tuple[float, float, float, float]) -> list[dict[str, Any]]:
    """The web-mercator tiles that cover ``extent_km`` (x_min, x_max, y_min, y_max, km
    around ``home``): ``{"url", "z", "x", "y", "west", "north", "east", "south"}``, the
    tile's edges in km east and north of home. The zoom puts about :data:`TILES_ACROSS`
    tiles across the extent."""
    x_min, x_max, y_min, y_max = extent_km
    width_m = (x_max - x_min) * 1000.0
    # a tile at zoom z spans EARTH * cos(lat) / 2^z metres
    z = int(min(20, max(0, math.floor(math.log2(
        TILES_ACROSS * _EARTH_M * math.cos(math.radians(home.lat)) / width_m)))))
    nw = enu_km_to_geodetic(x_min, y_max, home)
    se = enu_km_to_geodetic(x_max, y_min, home)
    x0, y0 = _tile_xy(nw.lat, nw.lon, z)
    x1, y1 = _tile_xy(se.lat, se.lon, z)
    tiles = []
    for tx in range(int(math.floor(x0)), int(math.floor(x1)) + 1):
        for ty in range(int(math.floor(y0)), int(math.floor(y1)) + 1):
            corners = []
            for cx, cy in ((tx, ty), (tx + 1, ty + 1)):
                e, n, _u = geodetic_to_enu_km(
                    GeoPoint(_tile_lat(cy, z), _tile_lon(cx, z), home.alt), home)
                corners.append((e, n))
            url = (template.replace("{z}", str(z)).replace("{x}", str(tx))
                   .replace("{y}", str(ty)))
            tiles.append({"url": url, "z": z, "x": tx, "y": ty,
                          "west": corners[0][0], "north": corners[0][1],
                          "east": corners[1][0], "south": corners[1][1]})
    return tiles


def tile_layout(template: str, home: GeoPoint, projection: AreaProjection,
                size: float = CANVAS) -> list[dict[str, Any]]:
    """The web-mercator tiles that cover the drawn area (:func:`tile_cover`): ``{"url",
    "x", "y", "w", "h", "z"}`` in view-box pixels (the page clips them to the area)."""
    tiles = []
    for t in tile_cover(template, home, projection.extent_km):
        (sx0, sy0), (sx1, sy1) = projection.to_screen(
            [(t["west"], t["north"]), (t["east"], t["south"])], size, size)
        tiles.append({"url": t["url"], "x": float(sx0), "y": float(sy0),
                      "w": float(sx1 - sx0), "h": float(sy1 - sy0), "z": t["z"]})
    return tiles


def _r(v: float) -> float:
    return round(float(v), 3)


def _outline(projection: AreaProjection, points, size: float) -> list[list[float]]:
    return [[_r(x), _r(y)] for x, y in projection.to_screen(list(points), size, size)]


def _ground(projection: AreaProjection, area: Any, size: float) -> dict[str, Any]:
    """The operating area's outline, the zones and the rally points in view-box pixels."""
    return {
        "boundary": None if area.boundary is None
        else _outline(projection, area.boundary, size),
        "zones": [{"name": z.name, "points": _outline(projection, z.outline, size)}
                  for z in area.zones],
        "rally": [{"x": p[0], "y": p[1]} for p in _outline(projection, area.rally, size)]
        if area.rally else [],
    }


def _estimates(r: Any) -> dict[str, Any] | None:
    """The side panel's table of a learning strategy's estimates of the world (None: the
    strategy learns none, the table is hidden): per parameter its configured value and the
    estimate with its standard deviation, after round ``round``."""
    if r is None or r.estimates is None or not r.estimates.parameters:
        return None
    return {"round": r.estimates.round,
            "rows": [{"name": p.name, "configured": p.prior, "mean": p.mean, "std": p.std}
                     for p in r.estimates.parameters]}


def view_model(state: MissionState, *, tiles: str | None = None,
               size: float = CANVAS) -> dict[str, Any]:
    """Everything the page shows, as JSON-ready data (see the module docstring)."""
    r = state.round
    ended = r is not None and r.phase == "finished"
    planner = {True: "alive", False: "ended" if ended else "gone"}.get(
        state.planner_alive, "unknown")  # type: ignore[arg-type]
    view: dict[str, Any] = {
        "mission": state.mission, "run": state.run, "seq": state.seq,
        "planner_alive": state.planner_alive, "planner_label": planner, "ended": ended,
        "mu_scale": state.mu_scale,
        "round": None if r is None else {"round": r.round, "phase": r.phase,
                                         "total_rounds": r.total_rounds},
        "remaining": None if state.belief is None else state.belief.remaining,
        "history": [[k, v] for k, v in sorted(state.remaining_by_round.items())],
        # the chart's last point is provisional while its round runs
        "history_open": r.round if r is not None and r.phase in ("sensing", "cleaning")
        else None,
        "route_styles": {phase: {"label": st.label, "colour": st.shades[0],
                                 "dasharray": st.dasharray(ROUTE_WIDTH)}
                         for phase, st in ROUTE_STYLES.items()},
        "canvas": size, "area": None, "sites": [], "vehicles": [], "routes": [],
        "fleet": [], "home_cluster": {"count": 0, "names": []}, "label_zoom": 1.0,
        "events": [{"time": e.time, "round": e.round, "level": e.level, "kind": e.kind,
                    "vehicle": e.vehicle, "message": e.message}
                   for e in state.events[-EVENTS_SHOWN:]],
        "estimates": _estimates(r),
    }
    beliefs = {s.id: s for s in state.belief.sites} if state.belief is not None else {}
    scale = state.mu_scale
    projection = state.projection()
    screen: dict[int, tuple[float, float]] = {}
    home_xy = (size / 2.0, size / 2.0)
    if projection is not None and state.area is not None:
        positions = state.site_positions_km()
        ids = list(positions)
        if ids:
            pts = projection.to_screen([positions[i] for i in ids], size, size)
            screen = {i: (float(p[0]), float(p[1])) for i, p in zip(ids, pts)}
        hx, hy = projection.to_screen((0.0, 0.0), size, size)
        home_xy = (float(hx), float(hy))
        x0, y0 = projection.to_screen((-state.area.half_width_km, state.area.half_width_km),
                                      size, size)
        x1, y1 = projection.to_screen((state.area.half_width_km, -state.area.half_width_km),
                                      size, size)
        home = state.home()
        view["area"] = {
            "half_width_km": state.area.half_width_km,
            "projection": projection.to_dict(),
            "home": {"lat": state.area.home.lat, "lon": state.area.home.lon,
                     "x": _r(home_xy[0]), "y": _r(home_xy[1])},
            "square": {"x": _r(x0), "y": _r(y0), "w": _r(x1 - x0), "h": _r(y1 - y0)},
            "scale": scale_bar(projection, size),
            "scale_steps": scale_steps(projection, size),
            "tiles": tile_layout(tiles, home, projection, size)
            if tiles and home is not None else [],
            **_ground(projection, state.area, size),
        }
        # markers and rings keep clear of each other at fleet scale: the rings' largest
        # size follows the sites' typical spacing (at most SIGMA_RING_MAX)
        spacing = (x1 - x0) / math.sqrt(len(ids)) if ids else size
        ring_max = max(0.0, min(SIGMA_RING_MAX, 0.5 * spacing - SITE_R))
        view["label_zoom"] = _r(max(1.0, LABEL_SPACING_PX / spacing)) if ids else 1.0
        names = {s.id: s.name for s in state.area.sites}
        for i in ids:
            b = beliefs.get(i)
            sx, sy = screen[i]
            site: dict[str, Any] = {"id": i, "x_km": positions[i][0], "y_km": positions[i][1],
                                    "x": _r(sx), "y": _r(sy), "r": SITE_R,
                                    "name": names.get(i, "")}
            if b is not None:
                ring = 0.0 if state.sigma_scale <= 0 else \
                    min(1.0, b.sigma / state.sigma_scale) * ring_max
                site.update(mu=b.mu, sigma=b.sigma, resolved=b.resolved,
                            colour=hazard_colour(b.mu, scale), ring=_r(SITE_R + ring))
            else:
                site.update(mu=None, sigma=None, resolved=False, colour="#cccccc",
                            ring=SITE_R)
            view["sites"].append(site)
    for name in fleet_order(state):
        v = state.vehicles.get(name)
        xy = state.vehicle_position_km(name)
        link = state.links.get(name)
        entry: dict[str, Any] = {
            "name": name, "kind": None if v is None else v.kind,
            "status": None if v is None else v.status, "task": "" if v is None else v.task,
            "progress": None if v is None else v.progress,
            "reached": 0 if v is None else v.reached, "total": 0 if v is None else v.total,
            "battery": None if v is None else v.battery, "link": link,
            "link_label": "-" if link is None else "up" if link else
            "finished" if ended else "lost",
            "heading": state.vehicle_heading_deg(name), "x": None, "y": None,
            "at_home": True, "pack": "" if v is None else v.pack}
        if xy is not None and projection is not None:
            sx, sy = projection.to_screen(xy, size, size)
            entry.update(x=_r(sx), y=_r(sy), x_km=xy[0], y_km=xy[1],
                         at_home=math.hypot(sx - home_xy[0], sy - home_xy[1])
                         <= HOME_RADIUS_PX)
        view["vehicles"].append(entry)
        route = state.routes.get(name)
        if route is not None:
            if route.path is not None and projection is not None:  # as flown, around zones
                points = [tuple(p) for p in projection.to_screen(list(route.path), size, size)]
            else:
                points = [home_xy, *(screen[s] for s in route.sites if s in screen), home_xy]
            view["routes"].append({
                "vehicle": name, "phase": route.phase, "round": route.round,
                "current": r is not None and route.round == r.round,
                "sites": list(route.sites), "distance_km": route.distance_km,
                "detour": route.path is not None and len(route.path) > len(route.sites) + 2,
                "colour": route_colour(route.phase, name),
                "dasharray": ROUTE_STYLES[route.phase].dasharray(ROUTE_WIDTH),
                "points": [[_r(x), _r(y)] for x, y in points] if screen else []})
    home = [v for v in view["vehicles"] if v["at_home"]]
    view["home_cluster"] = {"count": len(home), "names": [v["name"] for v in home],
                            "by_kind": {k: sum(1 for v in home if v["kind"] == k)
                                        for k in KINDS}}
    kinds = [*KINDS, *sorted({v["kind"] for v in view["vehicles"] if v["kind"] not in KINDS}
                             - {None}), None]
    view["fleet"] = [_summary(k, members) for k in kinds
                     if (members := [v for v in view["vehicles"] if v["kind"] == k])]
    return view
