"""The ground's geometry (hazmodel/ground.py): shortest paths around no-go zones inside the
operating area, against paths worked out by hand, and the legs they fly kept clear."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import LineString, Point, Polygon

from hazmodel.area import AreaSpec, FenceCircle, FencePolygon
from hazmodel.geodesy import geodetic_of
from hazmodel.ground import TEST_MARGIN, Ground

HOME = (47.397742, 8.545594, 488.0)
M = 10.0  # margin (m)


def _poly(points_km, inclusion=False) -> FencePolygon:
    lat, lon = geodetic_of([p[0] for p in points_km], [p[1] for p in points_km], HOME)
    return FencePolygon(inclusion=inclusion, points=tuple(zip(lat.tolist(), lon.tolist())))


def _circle(center_km, radius_m) -> FenceCircle:
    lat, lon = geodetic_of(center_km[0], center_km[1], HOME)
    return FenceCircle(inclusion=False, lat=float(lat), lon=float(lon), radius_m=radius_m)


SQUARE = [(-1, -1), (1, -1), (1, 1), (-1, 1)]
BOX = [(0.2, -0.1), (0.4, -0.1), (0.4, 0.1), (0.2, 0.1)]  # a 200 m x 200 m building


def _ground(zones=(), circles=(), area=SQUARE) -> Ground:
    polygons = ([_poly(area, inclusion=True)] if area else []) + [_poly(z) for z in zones]
    return Ground(AreaSpec(polygons=tuple(polygons), circles=tuple(circles)), HOME, M)


def _clear_of(ground: Ground, path, zones_km) -> None:
    """Every straight piece of ``path`` keeps TEST_MARGIN margins from each zone (km)."""
    for a, b in zip(path[:-1], path[1:]):
        line = LineString([a, b])
        for zone in zones_km:
            assert line.distance(zone) >= TEST_MARGIN * M / 1000.0 - 1e-9


def test_a_clear_leg_is_the_straight_line():
    g = _ground([BOX])
    net = g.network(np.array([[0.0, 0.5], [0.5, 0.5]]))
    assert net.km[1, 2] == pytest.approx(0.5)
    assert net.corners(1, 2) == ()
    assert net.km[0, 1] == pytest.approx(0.5)


def test_a_leg_through_a_building_goes_round_its_nearer_corners():
    """From (0.1, 0) to (0.5, 0) through the box: over its grown corners, 10 m out."""
    g = _ground([BOX])
    net = g.network(np.array([[0.1, 0.0], [0.5, 0.0]]))
    m = M / 1000.0
    c1, c2 = (0.2 - m, 0.1 + m), (0.4 + m, 0.1 + m)  # or the same below: equal length
    want = math.dist((0.1, 0.0), c1) + math.dist(c1, c2) + math.dist(c2, (0.5, 0.0))
    assert net.km[1, 2] == pytest.approx(want, rel=1e-9)
    corners = net.corners(1, 2)
    assert len(corners) == 2
    assert np.allclose(np.abs(np.array(corners)), np.abs(np.array([c1, c2])), atol=1e-9)
    _clear_of(g, [(0.1, 0.0), *corners, (0.5, 0.0)], [Polygon(BOX)])
    assert net.km[2, 1] == pytest.approx(net.km[1, 2])  # symmetric


def test_a_circle_is_routed_round_a_polygon_outside_it():
    g = _ground(circles=[_circle((0.3, 0.0), 50.0)])
    net = g.network(np.array([[0.1, 0.0], [0.5, 0.0]]))
    path = [(0.1, 0.0), *net.corners(1, 2), (0.5, 0.0)]
    r = 0.05 + M / 1000.0
    arc = 2 * math.sqrt(0.2 ** 2 - r ** 2) + 2 * r * math.asin(r / 0.2)  # tangents and arc
    assert 0.4 < arc <= net.km[1, 2] <= arc * 1.01
    _clear_of(g, path, [Point(0.3, 0.0).buffer(0.05, 128)])


def test_a_non_convex_area_is_kept_to():
    """An L-shaped area: from one arm to the other round its inner corner."""
    ell = [(-0.1, -0.1), (1.0, -0.1), (1.0, 0.2), (0.2, 0.2), (0.2, 1.0), (-0.1, 1.0)]
    g = _ground(area=ell)
    a, b = (0.8, 0.05), (0.05, 0.8)
    net = g.network(np.array([a, b]))
    corner = (0.2 - M / 1000.0, 0.2 - M / 1000.0)
    assert net.km[1, 2] == pytest.approx(math.dist(a, corner) + math.dist(corner, b), rel=1e-9)
    assert np.allclose(net.corners(1, 2), [corner], atol=1e-9)
    inside = Polygon(ell).buffer(-TEST_MARGIN * M / 1000.0, join_style="mitre")
    assert inside.covers(LineString([a, corner, b]))


def test_the_matrix_keeps_the_triangle_inequality_and_the_depot_row():
    rng = np.random.default_rng(4)
    g = _ground([BOX, [(-0.6, -0.5), (-0.3, -0.5), (-0.3, 0.4), (-0.6, 0.4)]],
                [_circle((0.2, 0.6), 80.0)])
    pts = rng.uniform(-0.9, 0.9, (60, 2))
    pts = np.array([p for p in pts if g.point_problem(p) is None])
    net = g.network(pts)
    km = net.km
    assert np.isfinite(km).all() and np.allclose(km, km.T)
    assert np.all(km + 1e-12 >= np.hypot(*(net.nodes[:, None] - net.nodes[None]).transpose(2,
                                                                                       0, 1)))
    via = (km[:, :, None] + km[None, :, :]).min(axis=1)
    assert np.all(km <= via + 1e-9)  # no shorter way through a third node
    assert np.allclose(g.depot_km(pts), km[0, 1:])
    zones = [Polygon(BOX), Polygon([(-0.6, -0.5), (-0.3, -0.5), (-0.3, 0.4), (-0.6, 0.4)]),
             Point(0.2, 0.6).buffer(0.08, 128)]
    for i in range(len(net.nodes)):
        for j in range(i + 1, len(net.nodes)):
            path = [tuple(net.nodes[i]), *net.corners(i, j), tuple(net.nodes[j])]
            assert sum(math.dist(a, b) for a, b in zip(path[:-1], path[1:])) == \
                pytest.approx(km[i, j], rel=1e-9)
            _clear_of(g, path, zones)


def test_point_problems():
    g = _ground([BOX])
    assert g.point_problem((0.0, 0.0)) is None
    assert g.point_problem((0.3, 0.0)) == "lies inside no-go zone 1"
    assert g.point_problem((0.405, 0.0)).startswith("lies 5.0 m from no-go zone 1")
    assert g.point_problem((0.405, 0.0), margin=False) is None
    assert g.point_problem((1.5, 0.0)) == "lies outside the operating area"
