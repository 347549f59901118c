"""The team's own ground in a scenario: sites from a GeoJSON or CSV file, the operating area
from a QGroundControl .plan, and one clear line for every bad file or misplaced site."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hazmodel.errors import AreaFileError, ScenarioError, SitesFileError
from hazmodel.geodesy import geodetic_of, local_km
from hazmodel.ground_files import site_points_km
from hazmodel.layout import scenario_positions
from hazmodel.scenario import load_scenario, scenario_from_stored
from hazmodel.world_params import world_params

EXAMPLE = Path(__file__).resolve().parents[2] / "missions" / "examples"
HOME = (47.397742, 8.545594, 488.0)


def _ll(e_km: float, n_km: float) -> tuple[float, float]:
    lat, lon = geodetic_of(e_km, n_km, HOME)
    return float(lat), float(lon)


def _geojson(path: Path, points, names=None) -> Path:
    feats = []
    for k, (e, n) in enumerate(points):
        lat, lon = _ll(e, n)
        props = {"name": names[k]} if names else {}
        feats.append({"type": "Feature", "geometry": {"type": "Point",
                                                      "coordinates": [lon, lat]},
                      "properties": props})
    path.write_text(json.dumps({"type": "FeatureCollection", "features": feats}))
    return path


def _plan(path: Path, area=None, zones=(), circles=(), rally=()) -> Path:
    polygons = []
    if area is not None:
        polygons.append({"inclusion": True, "polygon": [list(_ll(*p)) for p in area]})
    polygons += [{"inclusion": False, "polygon": [list(_ll(*p)) for p in z]} for z in zones]
    fence = {"polygons": polygons, "version": 2,
             "circles": [{"inclusion": False, "circle": {"center": list(_ll(*c)), "radius": r}}
                         for c, r in circles]}
    path.write_text(json.dumps({"fileType": "Plan", "geoFence": fence, "version": 1,
                                "rallyPoints": {"points": [[*_ll(*p), 10.0] for p in rally],
                                                "version": 2}}))
    return path


def _scenario(tmp_path: Path, sites: str = 'file = "sites.geojson"\n', area: str = "",
              extra: str = "") -> Path:
    path = tmp_path / "ground.toml"
    path.write_text(f'name = "ground"\n[sites]\n{sites}{area}{extra}')
    return path


SQUARE = [(-0.5, -0.5), (0.5, -0.5), (0.5, 0.5), (-0.5, 0.5)]
WALL = [(0.1, -0.3), (0.2, -0.3), (0.2, 0.3), (0.1, 0.3)]


def test_the_example_loads_with_its_names_area_zones_and_rally_points():
    sc = load_scenario(EXAMPLE / "plant.toml")
    assert sc.sites.count == 12 and sc.has_ground
    assert sc.site_names()[:2] == ("pump house", "east tank")
    fence = sc.area.fence
    assert (len(fence.polygons), len(fence.circles), len(fence.rally)) == (2, 1, 2)
    assert fence.zone_names == ("zone 1", "zone 2")
    xy = site_points_km(sc)
    assert np.abs(xy).max() <= sc.sites.half_width_km  # the map holds every site
    assert np.array_equal(scenario_positions(sc, 0), scenario_positions(sc, 7))  # fixed
    assert world_params(sc).site_positions_km == tuple(map(tuple, xy))


def test_the_csv_and_the_geojson_of_the_example_give_the_same_sites(tmp_path):
    a = load_scenario(EXAMPLE / "plant.toml")
    text = (EXAMPLE / "plant.toml").read_text().replace("plant_sites.geojson",
                                                         "plant_sites.csv")
    for name in ("plant_sites.csv", "plant_area.plan"):  # a copy: the repo stays untouched
        (tmp_path / name).write_bytes((EXAMPLE / name).read_bytes())
    (tmp_path / "plant_csv.toml").write_text(text)
    b = load_scenario(tmp_path / "plant_csv.toml")
    assert b.site_names() == a.site_names()
    assert np.allclose(site_points_km(a), site_points_km(b), atol=1e-6)


def test_a_stored_scenario_needs_no_files(tmp_path):
    """A journal or an experiment run stores the ground inside the scenario."""
    sc = load_scenario(EXAMPLE / "plant.toml")
    again = scenario_from_stored(json.loads(json.dumps(sc.model_dump(mode="json"))), "x")
    assert again == sc


def test_sites_without_an_area_plan_on_straight_legs(tmp_path):
    _geojson(tmp_path / "sites.geojson", [(0.1, 0.1), (-0.2, 0.3)])
    sc = load_scenario(_scenario(tmp_path))
    assert sc.sites.count == 2 and not sc.has_ground
    assert sc.sites.half_width_km == 0.3


@pytest.mark.parametrize("body, problem", [
    ("lat,lon\n", "sites.csv: no points"),
    ("", "sites.csv: no points (the file is empty)"),
    ("latitude,longitude\n47.3,8.5\n", "row 1: unknown column 'latitude'"),
    ("lat,name\n47.3,a\n", "row 1: no 'lon' column"),
    ("lat,lon\n47.3977,8.5456\nnorth,8.5\n", "row 3: latitude 'north' is not a number"),
    ("lat,lon\n47.3977,8.5456\n97.0,8.5\n", "row 3: latitude '97.0' is outside [-90, 90]"),
    ("lat,lon\n47.3977,8.5456\n47.3977,nan\n", "row 3: longitude 'nan' is outside"),
    ("lat,lon,name\n47.3977,8.5456,a\n47.3977,8.5456,b\n",
     "row 3: the same point as row 2"),
    ("lat,lon,name\n47.3977,8.5456,a\n47.3987,8.5456,a\n", "row 3: the name 'a' is already"),
    ("lat,lon\n47.3977,8.5456,9\n", "row 2: 3 fields, the header has 2"),
])
def test_a_bad_csv_is_one_line_naming_the_file_the_row_and_the_problem(tmp_path, body, problem):
    (tmp_path / "sites.csv").write_text(body)
    with pytest.raises(SitesFileError) as info:
        load_scenario(_scenario(tmp_path, 'file = "sites.csv"\n'))
    message = str(info.value)
    assert "\n" not in message and "ground.toml: sites.file sites.csv" in message
    assert problem in message


@pytest.mark.parametrize("data, problem", [
    ({"type": "Feature"}, "a FeatureCollection of Point features"),
    ({"type": "FeatureCollection", "features": []}, "no points"),
    ({"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": {"type": "LineString", "coordinates": []}}]},
     "feature 0: geometry is 'LineString', not a Point"),
    ({"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [8.5]}}]},
     "feature 0: coordinates must be [lon, lat]"),
    ({"type": "FeatureCollection", "features": [
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [8.5, 47.4]}},
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [200.0, 47.4]}}]},
     "feature 1: longitude 200.0 is outside [-180, 180]"),
])
def test_a_bad_geojson_is_one_line_naming_the_feature(tmp_path, data, problem):
    (tmp_path / "sites.geojson").write_text(json.dumps(data))
    with pytest.raises(SitesFileError) as info:
        load_scenario(_scenario(tmp_path))
    assert problem in str(info.value) and "\n" not in str(info.value)


def test_more_than_a_thousand_points_and_a_count_that_disagrees_are_refused(tmp_path):
    grid = [(0.01 * (i % 40), 0.01 * (i // 40)) for i in range(1001)]
    _geojson(tmp_path / "sites.geojson", grid)
    with pytest.raises(SitesFileError, match="1001 points, more than the 1000 sites"):
        load_scenario(_scenario(tmp_path))
    _geojson(tmp_path / "sites.geojson", grid[:5])
    with pytest.raises(SitesFileError, match=r"holds 5 points, sites\.count says 7"):
        load_scenario(_scenario(tmp_path, 'file = "sites.geojson"\ncount = 7\n'))
    with pytest.raises(SitesFileError, match="no such sites file"):
        load_scenario(_scenario(tmp_path, 'file = "none.geojson"\n'))
    with pytest.raises(ScenarioError, match="sites.points: not a key of a scenario file"):
        load_scenario(_scenario(tmp_path, 'points = []\n'))


@pytest.mark.parametrize("site, problem", [
    ((0.15, 0.2), "site 1 ('b') lies inside no-go zone 1"),
    ((0.205, 0.2), "site 1 ('b') lies 5.0 m from no-go zone 1 (keep area.margin_m = 10 m)"),
    ((0.7, 0.0), "site 1 ('b') lies outside the operating area"),
    ((0.495, 0.0), "site 1 ('b') lies 5.0 m from the operating area's edge"),
    ((0.3, -0.3), "site 1 ('b') lies inside no-go zone 2"),
])
def test_a_site_in_a_zone_or_outside_the_area_is_refused_at_load(tmp_path, site, problem):
    _geojson(tmp_path / "sites.geojson", [(-0.2, 0.0), site], ["a", "b"])
    _plan(tmp_path / "area.plan", SQUARE, [WALL], [((0.3, -0.3), 40.0)])
    with pytest.raises(ScenarioError) as info:
        load_scenario(_scenario(tmp_path, area='[area]\nplan = "area.plan"\n'))
    assert problem in str(info.value) and "\n" not in str(info.value)


def test_a_site_beyond_the_range_around_the_zones_is_refused_at_load(tmp_path):
    """Straight out and back it is in range; around the wall it is not."""
    _geojson(tmp_path / "sites.geojson", [(0.3, 0.0)], ["far"])
    wall = [(0.1, -0.45), (0.2, -0.45), (0.2, 0.45), (0.1, 0.45)]
    _plan(tmp_path / "area.plan", SQUARE, [wall])
    path = _scenario(tmp_path, area='[area]\nplan = "area.plan"\n',
                     extra="[fleet]\nuav_max_distance_km = 1.0\n")
    with pytest.raises(ScenarioError, match=r"site 0 \(.far.\) lies 1\.057 km from the depot "
                       "by the shortest way around the no-go zones, beyond the UAVs' reach"):
        load_scenario(path)
    _plan(tmp_path / "area.plan", SQUARE, [[(0.1, -0.1), (0.2, -0.1), (0.2, 0.1), (0.1, 0.1)]])
    assert load_scenario(path).sites.count == 1  # a short wall: in reach around it


def test_a_site_the_zones_cut_off_cannot_be_reached(tmp_path):
    _geojson(tmp_path / "sites.geojson", [(0.3, 0.0)])
    barrier = [(0.1, -0.6), (0.2, -0.6), (0.2, 0.6), (0.1, 0.6)]  # wall across the area
    _plan(tmp_path / "area.plan", SQUARE, [barrier])
    with pytest.raises(ScenarioError, match="site 0 cannot be reached from the depot"):
        load_scenario(_scenario(tmp_path, area='[area]\nplan = "area.plan"\n'))


@pytest.mark.parametrize("mutate, problem", [
    (lambda p: p.update(fileType="Mission"), 'not a QGroundControl plan'),
    (lambda p: p["geoFence"].update(polygons=[], circles=[]), "geoFence has no polygon"),
    (lambda p: p["geoFence"]["polygons"][0].update(polygon=[[47.39, 8.54], [47.4, 8.55]]),
     "geoFence.polygons[0]: 2 vertices"),
    (lambda p: p["geoFence"]["polygons"][0]["polygon"][1].__setitem__(0, "x"),
     "geoFence.polygons[0].polygon[1] latitude must be a finite number"),
    (lambda p: p["geoFence"]["circles"][0]["circle"].update(radius=-3),
     "geoFence.circles[0].circle.radius -3 m is not in (0, 100000]"),
    (lambda p: p["rallyPoints"]["points"].append([47.39]), "rallyPoints.points[1] must be"),
    (lambda p: p["geoFence"]["polygons"][0].update(polygon=[
        [47.396, 8.544], [47.399, 8.547], [47.396, 8.547], [47.399, 8.544]]),
     "geoFence.polygons[0] is not a simple polygon"),
])
def test_a_bad_plan_is_one_line_naming_the_entry(tmp_path, mutate, problem):
    _geojson(tmp_path / "sites.geojson", [(-0.2, 0.0)])
    path = _plan(tmp_path / "area.plan", SQUARE, [WALL], [((0.3, -0.3), 40.0)], [(-0.3, 0.3)])
    plan = json.loads(path.read_text())
    mutate(plan)
    path.write_text(json.dumps(plan))
    with pytest.raises((AreaFileError, ScenarioError)) as info:
        load_scenario(_scenario(tmp_path, area='[area]\nplan = "area.plan"\n'))
    assert problem in str(info.value) and "\n" not in str(info.value)
    assert "area.plan" in str(info.value)


def test_an_area_needs_the_teams_sites_and_a_rally_point_in_a_zone_is_refused(tmp_path):
    _plan(tmp_path / "area.plan", SQUARE, [WALL], rally=[(0.15, 0.0)])
    (tmp_path / "x.toml").write_text('name = "x"\n[area]\nplan = "area.plan"\n')
    with pytest.raises(ScenarioError, match="area.plan: needs sites.file"):
        load_scenario(tmp_path / "x.toml")
    _geojson(tmp_path / "sites.geojson", [(-0.2, 0.0)])
    with pytest.raises(ScenarioError, match=r"rallyPoints.points\[0\] lies inside no-go zone 1"):
        load_scenario(_scenario(tmp_path, area='[area]\nplan = "area.plan"\n'))


def test_home_inside_a_zone_is_refused(tmp_path):
    _geojson(tmp_path / "sites.geojson", [(-0.3, 0.0)])
    _plan(tmp_path / "area.plan", SQUARE, [[(-0.1, -0.1), (0.1, -0.1), (0.1, 0.1), (-0.1, 0.1)]])
    with pytest.raises(ScenarioError, match=r"home \(the depot, \[home\]\) lies inside no-go"):
        load_scenario(_scenario(tmp_path, area='[area]\nplan = "area.plan"\n'))


def test_the_geodesy_round_trips_to_well_under_a_millimetre():
    lat, lon = geodetic_of(np.array([0.4, -0.3]), np.array([-0.2, 0.5]), HOME)
    back = local_km(lat, lon, HOME)
    assert np.allclose(back, [[0.4, -0.2], [-0.3, 0.5]], atol=1e-9)
