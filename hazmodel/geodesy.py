"""Latitude and longitude to kilometres east and north of home, and back.

The planner works in a local east/north frame around the depot (``hazmodel.layout``);
the team's files (sites, the operating area) come in WGS-84 degrees. Both directions use
pymap3d's local tangent plane (ENU) on the WGS-84 ellipsoid at the home's height, as
``fleet_link.geo`` does for missions and the simulator does for its vehicles, so a point
read from a file lands where a mission built from its kilometres flies (to well under a
millimetre over a few kilometres).
"""

from __future__ import annotations

import numpy as np
import pymap3d

__all__ = ["local_km", "geodetic_of"]


def local_km(lat, lon, home: tuple[float, float, float]) -> np.ndarray:
    """``(east_km, north_km)`` of points at ``lat``/``lon`` (degrees, scalars or arrays) on
    the home's ellipsoid height; shape ``(..., 2)``."""
    e, n, _ = pymap3d.geodetic2enu(np.asarray(lat, dtype=float), np.asarray(lon, dtype=float),
                                   home[2], home[0], home[1], home[2])
    return np.stack([np.asarray(e, dtype=float) / 1000.0,
                     np.asarray(n, dtype=float) / 1000.0], axis=-1)


def geodetic_of(east_km, north_km, home: tuple[float, float, float]) -> tuple[np.ndarray,
                                                                                np.ndarray]:
    """``(lat, lon)`` in degrees of points ``east_km``/``north_km`` of home (arrays)."""
    lat, lon, _ = pymap3d.enu2geodetic(np.asarray(east_km, dtype=float) * 1000.0,
                                       np.asarray(north_km, dtype=float) * 1000.0, 0.0,
                                       home[0], home[1], home[2])
    return np.asarray(lat, dtype=float), np.asarray(lon, dtype=float)
