"""A scenario's own ground: its sites file and its area plan, loaded and checked together.

:func:`load_ground_files` reads ``[sites] file`` and ``[area] plan`` (paths relative to the
scenario file) into the scenario's data before it is validated: the points become
``sites.points`` (and ``sites.count``, which must agree when given), the plan's fence
and rally points ``area.fence``, and ``sites.half_width_km``, when not given, the
smallest square around home that holds every site, zone, edge and rally point (what the
map, the terminal and the report draw). A scenario so loaded carries its ground in
itself, so a journal or an experiment run replays it without the files.

:func:`check_ground` then checks the validated scenario, every failure one
:class:`~hazmodel.errors.ScenarioError` line naming the file, the site and the problem:
home and every site inside the operating area, out of every no-go zone and at least
``area.margin_m`` from both; rally points inside the area and out of the zones; every
site reachable from the depot and back within the UAVs' range (``fleet.uav_max_distance_km``)
by the shortest way around the zones (:class:`hazmodel.ground.Ground`). ``[area]``
needs ``[sites] file`` (a drawn layout would fall into the zones).
"""

from __future__ import annotations

import functools
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from pydantic import ValidationError

from hazmodel.area import AreaSpec, read_area_plan
from hazmodel.errors import AreaFileError, ScenarioError, SitesFileError
from hazmodel.geodesy import local_km
from hazmodel.ground import Ground, Network
from hazmodel.sites_file import SitePoint, read_sites_file

if TYPE_CHECKING:
    from hazmodel.scenario import HomeConfig, Scenario

__all__ = ["check_ground", "load_ground_files", "scenario_ground", "scenario_network",
           "site_points_km"]


def _home(data: dict[str, Any]) -> tuple[float, float, float]:
    from hazmodel.scenario import HomeConfig

    try:
        home = HomeConfig.model_validate(data.get("home", {}))
    except ValidationError:
        home = HomeConfig()  # the scenario's own validation names the bad key
    return home.lat, home.lon, home.alt


def _extent_km(points: tuple[SitePoint, ...], area: AreaSpec | None,
               home: tuple[float, float, float]) -> float:
    """Half the side of the smallest square around home holding every point of the
    ground, rounded up to 10 m."""
    lat = [p.lat for p in points]
    lon = [p.lon for p in points]
    reach = 0.0
    if area is not None:
        for poly in area.polygons:
            lat += [v[0] for v in poly.points]
            lon += [v[1] for v in poly.points]
        lat += [r.lat for r in area.rally]
        lon += [r.lon for r in area.rally]
        for c in area.circles:
            x, y = local_km(c.lat, c.lon, home)
            reach = max(reach, abs(x) + c.radius_m / 1000.0, abs(y) + c.radius_m / 1000.0)
    xy = local_km(lat, lon, home)
    reach = max(reach, float(np.abs(xy).max()) if len(xy) else 0.0, 0.01)
    return math.ceil(reach * 100.0 - 1e-9) / 100.0


def load_ground_files(data: dict[str, Any], base: Path, source: str) -> None:
    """Read the scenario's sites file and area plan into ``data`` (in place; see the
    module docstring). ``base``: the scenario file's folder; ``source``: its name."""
    sites = data.get("sites")
    area = data.get("area")
    for table, key, why in ((sites, "points", "sites.file"), (area, "fence", "area.plan")):
        if isinstance(table, dict) and key in table:
            section = "sites" if table is sites else "area"
            raise ScenarioError(f"{source}: {section}.{key}: not a key of a scenario file "
                                f"(it is what {why} names, loaded)")
    home = _home(data)
    points: tuple[SitePoint, ...] = ()
    fence = None
    if isinstance(area, dict) and isinstance(area.get("plan"), str):
        if not (isinstance(sites, dict) and isinstance(sites.get("file"), str)):
            raise ScenarioError(f"{source}: area.plan: needs sites.file (the team's sites): "
                                "sites drawn at random would fall into the no-go zones")
        fence = read_area_plan(base / area["plan"], where=f"{source}: area.plan "
                               f"{area['plan']}")
        area["fence"] = fence.model_dump()
    if isinstance(sites, dict) and isinstance(sites.get("file"), str):
        where = f"{source}: sites.file {sites['file']}"
        points = read_sites_file(base / sites["file"], home, where=where)
        count = sites.get("count")
        if count is not None and count != len(points):
            raise SitesFileError(f"{where}: holds {len(points)} points, sites.count says "
                                 f"{count!r}")
        sites["count"] = len(points)
        sites["points"] = [p.model_dump() for p in points]
        if "half_width_km" not in sites:
            sites["half_width_km"] = _extent_km(points, fence, home)


def _home_of(home: HomeConfig) -> tuple[float, float, float]:
    return home.lat, home.lon, home.alt


def site_points_km(scenario: Scenario) -> np.ndarray:
    """The file's sites in km east and north of home, (n, 2)."""
    pts = scenario.sites.points
    return local_km([p.lat for p in pts], [p.lon for p in pts], _home_of(scenario.home))


@functools.lru_cache(maxsize=8)
def _ground(fence: AreaSpec, home: tuple[float, float, float], margin_m: float,
            where: str) -> Ground:
    return Ground(fence, home, margin_m, where)


def scenario_ground(scenario: Scenario) -> Ground | None:
    """The scenario's :class:`Ground` (built once per area, home and margin), or None
    without an ``[area]``."""
    if scenario.area.fence is None:
        return None
    where = f"{scenario.name}: area.plan {scenario.area.plan or ''}".rstrip()
    return _ground(scenario.area.fence, _home_of(scenario.home), scenario.area.margin_m,
                   where)


_networks: dict[tuple[int, bytes], Network] = {}  # the last few layouts (they do not move)


def scenario_network(scenario: Scenario, positions_km: np.ndarray) -> Network | None:
    """The shortest paths between the depot and the sites ``positions_km`` on the
    scenario's ground (None without an ``[area]``), computed once per ground and layout
    and kept (an experiment's runs of one scenario share them)."""
    ground = scenario_ground(scenario)
    if ground is None:
        return None
    key = (id(ground), np.ascontiguousarray(positions_km, dtype=float).tobytes())
    found = _networks.get(key)
    if found is None or found.ground is not ground:
        while len(_networks) >= 4:
            _networks.pop(next(iter(_networks)))
        found = _networks[key] = ground.network(positions_km)
    return found


def _label(scenario: Scenario, site: int) -> str:
    name = scenario.sites.points[site].name
    return f"site {site} ({name!r})" if name else f"site {site}"


def check_ground(scenario: Scenario, source: str) -> None:
    """Check a file-sited scenario's sites against its area and range (module docstring)."""
    s = scenario.sites
    where = f"{source}: sites.file {s.file}" if s.file else f"{source}: sites.points"
    if len(s.points) != s.count:
        raise ScenarioError(f"{where}: {len(s.points)} points, sites.count says {s.count}")
    xy = site_points_km(scenario)
    outside = np.flatnonzero(np.abs(xy).max(axis=1) > s.half_width_km + 1e-9)
    if outside.size:
        i = int(outside[0])
        raise ScenarioError(f"{source}: sites.half_width_km: {_label(scenario, i)} lies "
                            f"{float(np.abs(xy[i]).max()):.3f} km from home, outside the "
                            f"map's {s.half_width_km:g} km (leave the key out to fit the map)")
    ground = None
    if scenario.area.fence is not None:
        try:
            ground = scenario_ground(scenario)
        except AreaFileError as error:
            raise AreaFileError(f"{source}: {str(error).split(': ', 1)[-1]}") from None
        assert ground is not None
        plan = f"{source}: area.plan {scenario.area.plan or ''}".rstrip()
        problem = ground.point_problem((0.0, 0.0))
        if problem:
            raise ScenarioError(f"{plan}: home (the depot, [home]) {problem}")
        for i, p in enumerate(xy):
            problem = ground.point_problem(p)
            if problem:
                raise ScenarioError(f"{where}: {_label(scenario, i)} {problem}")
        rally = scenario.area.fence.rally
        if rally:
            rxy = local_km([r.lat for r in rally], [r.lon for r in rally],
                           _home_of(scenario.home))
            for k, p in enumerate(rxy):
                problem = ground.point_problem(p, margin=False)
                if problem:
                    raise ScenarioError(f"{plan}: rallyPoints.points[{k}] {problem}")
    depot = ground.depot_km(xy) if ground is not None else np.hypot(xy[:, 0], xy[:, 1])
    range_km = scenario.fleet.uav_max_distance_km
    way = " by the shortest way around the no-go zones" if ground is not None else ""
    for i in np.flatnonzero(~np.isfinite(depot)):
        raise ScenarioError(f"{where}: {_label(scenario, int(i))} cannot be reached from the "
                            "depot inside the operating area")
    for i in np.flatnonzero(2.0 * depot > range_km * (1.0 + 1e-12)):
        raise ScenarioError(
            f"{where}: {_label(scenario, int(i))} lies {depot[i]:.4g} km from the depot{way}, "
            f"beyond the UAVs' reach of {range_km / 2.0:.4g} km out and back "
            f"(fleet.uav_max_distance_km = {range_km:g})")
