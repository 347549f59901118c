"""Tests for fleet_link.geo: local tangent plane conversions."""

import math

import pymap3d
import pytest

from fleet_link.errors import FleetLinkError, GeoError
from fleet_link.geo import (
    GeoPoint,
    enu_km_to_geodetic,
    from_degE7,
    geodetic_to_enu_km,
    sites_from_local_km,
    to_degE7,
)

HOME = GeoPoint(47.397742, 8.545594, 488.0)


def _distance_m(a: GeoPoint, b: GeoPoint) -> float:
    e, n, u = pymap3d.geodetic2enu(a.lat, a.lon, a.alt, b.lat, b.lon, b.alt)
    return math.sqrt(e * e + n * n + u * u)


def test_one_km_north_matches_pymap3d_within_half_metre():
    """A site 1 km north of home lands within 0.5 m of pymap3d's enu2geodetic answer."""
    site = enu_km_to_geodetic(0.0, 1.0, HOME)
    lat, lon, alt = pymap3d.enu2geodetic(0.0, 1000.0, 0.0, HOME.lat, HOME.lon, HOME.alt)
    assert _distance_m(site, GeoPoint(lat, lon, alt)) < 0.5
    # and it really is ~1 km north: longitude unchanged, latitude larger by ~0.009 deg
    assert site.lon == pytest.approx(HOME.lon, abs=1e-9)
    assert 0.0088 < site.lat - HOME.lat < 0.0092


def test_one_km_north_is_not_a_flat_earth_guess_far_north():
    """At 70 deg N, 1 km east differs in longitude from 1 km north by the cos(lat) factor."""
    home = GeoPoint(70.0, 20.0, 0.0)
    east = enu_km_to_geodetic(1.0, 0.0, home)
    north = enu_km_to_geodetic(0.0, 1.0, home)
    ratio = (east.lon - home.lon) / (north.lat - home.lat)
    assert ratio == pytest.approx(1 / math.cos(math.radians(70.0)), rel=0.01)


def test_round_trip_enu_geodetic():
    """geodetic_to_enu_km inverts enu_km_to_geodetic to millimetres."""
    p = enu_km_to_geodetic(-3.2, 2.5, HOME, up_m=10.0)
    e, n, u = geodetic_to_enu_km(p, HOME)
    assert (e, n, u) == pytest.approx((-3.2, 2.5, 10.0), abs=1e-6)


def test_sites_from_local_km_keeps_ids():
    """sites_from_local_km returns one Site per id at the converted position."""
    sites = sites_from_local_km({4: (0.0, 0.0), 9: (1.0, 0.0)}, HOME)
    assert set(sites) == {4, 9}
    assert sites[4].lat == pytest.approx(HOME.lat)
    assert sites[9].site_id == 9 and sites[9].lon > HOME.lon


@pytest.mark.parametrize("lat,lon", [(91.0, 0.0), (-90.5, 0.0), (0.0, 180.1), (math.nan, 0.0)])
def test_geopoint_rejects_out_of_range(lat, lon):
    """GeoPoint refuses latitudes/longitudes out of range with a typed error."""
    with pytest.raises(GeoError) as info:
        GeoPoint(lat, lon)
    assert isinstance(info.value, FleetLinkError)


def test_degE7_rounds_not_truncates():
    """to_degE7 rounds to the nearest 1e-7 degree (truncation would be off by one here)."""
    assert to_degE7(47.39999999) == 474000000
    assert to_degE7(-0.00000006) == -1
    assert from_degE7(to_degE7(8.5455941)) == pytest.approx(8.5455941, abs=1e-9)
