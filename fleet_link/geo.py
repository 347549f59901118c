"""Geodesy for fleet_link: sites in local east/north kilometres around a home.

Sites can be given either directly as WGS-84 latitude/longitude or as local
east/north offsets (kilometres) in the local tangent plane (ENU) at a
geodetic home. The conversion uses :func:`pymap3d.enu2geodetic` on the WGS-84
ellipsoid -- a proper local tangent plane, not a flat-earth degrees-per-metre
guess.

All functions here are pure; nothing touches I/O or clocks.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import pymap3d

from fleet_link.errors import GeoError

__all__ = [
    "GeoPoint",
    "Site",
    "enu_km_to_geodetic",
    "geodetic_to_enu_km",
    "site_from_local_km",
    "sites_from_local_km",
    "to_degE7",
    "from_degE7",
]


def _check_lat_lon(lat: float, lon: float, what: str) -> None:
    if not (math.isfinite(lat) and -90.0 <= lat <= 90.0):
        raise GeoError(f"{what}: latitude {lat!r} is outside [-90, 90]")
    if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
        raise GeoError(f"{what}: longitude {lon!r} is outside [-180, 180]")


@dataclass(frozen=True)
class GeoPoint:
    """A WGS-84 position: latitude/longitude in degrees, altitude in metres.

    The altitude is ellipsoidal/AMSL for a home position (as QGroundControl's
    ``plannedHomePosition``); mission items carry their own relative altitude.
    """

    lat: float
    lon: float
    alt: float = 0.0

    def __post_init__(self) -> None:
        _check_lat_lon(self.lat, self.lon, "GeoPoint")
        if not math.isfinite(self.alt):
            raise GeoError(f"GeoPoint: altitude {self.alt!r} is not finite")


@dataclass(frozen=True)
class Site:
    """A site a vehicle visits: an integer id and a geodetic position."""

    site_id: int
    position: GeoPoint

    @property
    def lat(self) -> float:
        """Latitude in degrees."""
        return self.position.lat

    @property
    def lon(self) -> float:
        """Longitude in degrees."""
        return self.position.lon


def enu_km_to_geodetic(east_km: float, north_km: float, home: GeoPoint, up_m: float = 0.0) -> GeoPoint:
    """Convert a local east/north offset (km) and up (m) around ``home`` to WGS-84."""
    for name, value in (("east_km", east_km), ("north_km", north_km), ("up_m", up_m)):
        if not math.isfinite(value):
            raise GeoError(f"{name} {value!r} is not finite")
    lat, lon, alt = pymap3d.enu2geodetic(
        east_km * 1000.0, north_km * 1000.0, up_m, home.lat, home.lon, home.alt
    )
    return GeoPoint(float(lat), float(lon), float(alt))


def geodetic_to_enu_km(point: GeoPoint, home: GeoPoint) -> tuple[float, float, float]:
    """Inverse of :func:`enu_km_to_geodetic`: (east_km, north_km, up_m) of ``point``."""
    e, n, u = pymap3d.geodetic2enu(point.lat, point.lon, point.alt, home.lat, home.lon, home.alt)
    return float(e) / 1000.0, float(n) / 1000.0, float(u)


def site_from_local_km(site_id: int, east_km: float, north_km: float, home: GeoPoint) -> Site:
    """A :class:`Site` at a local east/north offset (km) from ``home``, on the home's ellipsoid height."""
    return Site(int(site_id), enu_km_to_geodetic(east_km, north_km, home))


def sites_from_local_km(
    offsets: Mapping[int, tuple[float, float]], home: GeoPoint
) -> dict[int, Site]:
    """Convert ``{site_id: (east_km, north_km)}`` to ``{site_id: Site}``."""
    return {sid: site_from_local_km(sid, e, n, home) for sid, (e, n) in offsets.items()}


def to_degE7(deg: float) -> int:
    """Degrees to the integer 1e-7 degree units of MISSION_ITEM_INT (rounded, not truncated)."""
    return int(round(deg * 1e7))


def from_degE7(value: int) -> float:
    """Integer 1e-7 degree units to degrees."""
    return value / 1e7
