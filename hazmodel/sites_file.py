"""The team's own sites: a GeoJSON FeatureCollection of Points, or a CSV of ``lat,lon``.

``[sites] file = "PATH"`` in a scenario (relative to the scenario file) names one:

* **GeoJSON** (``.geojson`` or ``.json``): a ``FeatureCollection`` whose features are all
  ``Point`` geometries (``coordinates`` ``[lon, lat]`` or ``[lon, lat, alt]``, GeoJSON's
  order); ``properties.name`` and ``properties.id`` are optional;
* **CSV** (``.csv``): a header naming ``lat`` and ``lon`` and, optionally, ``name`` and
  ``id`` (any order, no other column), then one point a row.

The site ids of the mission are the points' order in the file (0, 1, ...); ``name`` (or,
without one, ``id``) is how the map, the monitor, ``rounds.csv`` and the report show
them. A bad file is one :class:`~hazmodel.errors.SitesFileError` line naming the file,
the row (CSV, 1-based with the header as row 1) or the feature (0-based), and the
problem: not readable, no points, a bad or missing coordinate, a duplicate point (two
points less than :data:`DUPLICATE_M` apart) or name, more than :data:`MAX_SITES` points.
Points outside the operating area, or inside a no-go zone, are refused when the scenario
is checked against its area (:mod:`hazmodel.ground`).
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from hazmodel.errors import SitesFileError
from hazmodel.geodesy import local_km

__all__ = ["DUPLICATE_M", "MAX_SITES", "MAX_SITES_FILE_BYTES", "SitePoint", "read_sites_file",
           "check_duplicates"]

#: the most points a sites file may hold (the scenario's site limit)
MAX_SITES = 1000
#: the largest sites file read (1,000 GeoJSON features with names are ~150 kB)
MAX_SITES_FILE_BYTES = 4 << 20
#: two points closer than this (metres) are one site given twice
DUPLICATE_M = 1.0


class SitePoint(BaseModel):
    """One site as the team's file gives it: a label and its WGS-84 position."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = ""
    lat: Annotated[float, Field(ge=-90, le=90, allow_inf_nan=False)]
    lon: Annotated[float, Field(ge=-180, le=180, allow_inf_nan=False)]


def _coordinate(value: Any, what: str, low: float, high: float) -> float:
    """A finite number in ``[low, high]`` (a CSV cell or a JSON number), or ValueError."""
    if isinstance(value, bool):
        raise ValueError(f"{what} {value!r} is not a number")
    if isinstance(value, str):
        try:
            number = float(value.strip())
        except ValueError:
            raise ValueError(f"{what} {value.strip()!r} is not a number") from None
    elif isinstance(value, int | float):
        number = float(value)
    else:
        raise ValueError(f"{what} {value!r} is not a number")
    if not math.isfinite(number) or not low <= number <= high:
        raise ValueError(f"{what} {value!r} is outside [{low:g}, {high:g}]")
    return number


def _label(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool) or not isinstance(value, str | int | float):
        raise ValueError(f"a name or id must be text or a number, not {value!r}")
    return str(value).strip()


def _from_csv(text: str, where: str) -> list[tuple[str, SitePoint]]:
    rows = list(csv.reader(io.StringIO(text)))
    while rows and not any(cell.strip() for cell in rows[-1]):
        rows.pop()
    if not rows:
        raise SitesFileError(f"{where}: no points (the file is empty)")
    header = [cell.strip().lower() for cell in rows[0]]
    unknown = [h for h in header if h not in ("lat", "lon", "name", "id")]
    if unknown:
        raise SitesFileError(f"{where}: row 1: unknown column {unknown[0]!r} (the columns are "
                             "lat, lon and optionally name, id)")
    for need in ("lat", "lon"):
        if need not in header:
            raise SitesFileError(f"{where}: row 1: no {need!r} column in the header "
                                 f"({','.join(header)})")
    if len(set(header)) != len(header):
        raise SitesFileError(f"{where}: row 1: a column is named twice ({','.join(header)})")
    col = {h: i for i, h in enumerate(header)}
    out = []
    for number, row in enumerate(rows[1:], start=2):
        if not any(cell.strip() for cell in row):
            continue
        if len(row) != len(header):
            raise SitesFileError(f"{where}: row {number}: {len(row)} fields, the header has "
                                 f"{len(header)}")
        try:
            lat = _coordinate(row[col["lat"]], "latitude", -90.0, 90.0)
            lon = _coordinate(row[col["lon"]], "longitude", -180.0, 180.0)
        except ValueError as error:
            raise SitesFileError(f"{where}: row {number}: {error}") from None
        name = row[col["name"]].strip() if "name" in col else ""
        ident = row[col["id"]].strip() if "id" in col else ""
        out.append((f"row {number}", SitePoint(name=name or ident, lat=lat, lon=lon)))
    return out


def _from_geojson(text: str, where: str) -> list[tuple[str, SitePoint]]:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise SitesFileError(f"{where}: not valid JSON: {error.msg} (line {error.lineno})") \
            from None
    if not isinstance(data, dict) or data.get("type") != "FeatureCollection":
        raise SitesFileError(f"{where}: a GeoJSON sites file is a FeatureCollection of Point "
                             "features")
    features = data.get("features")
    if not isinstance(features, list):
        raise SitesFileError(f"{where}: \"features\" must be a list")
    out = []
    for index, feature in enumerate(features):
        at = f"feature {index}"
        try:
            if not isinstance(feature, dict) or feature.get("type") != "Feature":
                raise ValueError("not a GeoJSON Feature")
            geometry = feature.get("geometry")
            if not isinstance(geometry, dict) or geometry.get("type") != "Point":
                kind = geometry.get("type") if isinstance(geometry, dict) else geometry
                raise ValueError(f"geometry is {kind!r}, not a Point")
            coords = geometry.get("coordinates")
            if not isinstance(coords, list) or len(coords) not in (2, 3):
                raise ValueError("coordinates must be [lon, lat] (or [lon, lat, alt])")
            lon = _coordinate(coords[0], "longitude", -180.0, 180.0)
            lat = _coordinate(coords[1], "latitude", -90.0, 90.0)
            props = feature.get("properties") or {}
            if not isinstance(props, dict):
                raise ValueError("properties must be an object")
            name = _label(props.get("name")) or _label(props.get("id"))
        except ValueError as error:
            raise SitesFileError(f"{where}: {at}: {error}") from None
        out.append((at, SitePoint(name=name, lat=lat, lon=lon)))
    return out


def check_duplicates(points: list[tuple[str, SitePoint]], where: str,
                     home: tuple[float, float, float]) -> None:
    """Refuse two points less than :data:`DUPLICATE_M` apart, or two with one name."""
    names: dict[str, str] = {}
    for at, p in points:
        if p.name and p.name in names:
            raise SitesFileError(f"{where}: {at}: the name {p.name!r} is already that of "
                                 f"{names[p.name]}")
        if p.name:
            names[p.name] = at
    xy = local_km([p.lat for _, p in points], [p.lon for _, p in points], home) * 1000.0
    order = np.lexsort((xy[:, 1], xy[:, 0]))
    for k in range(len(order)):
        i = order[k]
        for j in order[k + 1:]:
            if xy[j, 0] - xy[i, 0] >= DUPLICATE_M:
                break
            if math.hypot(*(xy[j] - xy[i])) < DUPLICATE_M:
                first, second = sorted((int(i), int(j)))
                raise SitesFileError(
                    f"{where}: {points[second][0]}: the same point as {points[first][0]} "
                    f"({math.hypot(*(xy[j] - xy[i])):.2f} m apart; a site is given once)")


def read_sites_file(path: str | Path, home: tuple[float, float, float],
                    where: str | None = None) -> tuple[SitePoint, ...]:
    """The points of a sites file, in file order (see the module docstring); every failure
    one :class:`SitesFileError` line. ``home`` (lat, lon, alt): where duplicates are
    measured; ``where``: how the message names the file (default: its path)."""
    path = Path(path)
    where = where or str(path)
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".geojson", ".json"):
        raise SitesFileError(f"{where}: a sites file is .geojson, .json or .csv (got "
                             f"{suffix or 'no suffix'!r})")
    try:
        with path.open("rb") as stream:
            raw = stream.read(MAX_SITES_FILE_BYTES + 1)
        text = raw.decode("utf-8-sig")
    except FileNotFoundError:
        raise SitesFileError(f"{where}: no such sites file") from None
    except IsADirectoryError:
        raise SitesFileError(f"{where}: is a directory, not a sites file") from None
    except (OSError, UnicodeDecodeError) as error:
        raise SitesFileError(f"{where}: cannot read the sites file: {error}") from None
    if len(raw) > MAX_SITES_FILE_BYTES:
        raise SitesFileError(f"{where}: larger than {MAX_SITES_FILE_BYTES >> 20} MiB; "
                             f"{MAX_SITES} sites fit in a fraction of that")
    points = _from_csv(text, where) if suffix == ".csv" else _from_geojson(text, where)
    if not points:
        raise SitesFileError(f"{where}: no points")
    if len(points) > MAX_SITES:
        raise SitesFileError(f"{where}: {len(points)} points, more than the {MAX_SITES} sites "
                             "a scenario may have")
    check_duplicates(points, where, home)
    return tuple(p for _, p in points)
