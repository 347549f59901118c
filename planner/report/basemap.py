"""A basemap under the report's maps, from the team's own tile server (``--tiles``).

:func:`fetch_basemap` asks the tile server named by a ``{z}/{x}/{y}`` URL template for
the web-mercator tiles that cover a map (:func:`planner.web.view.tile_cover`, the live
map's own choice of tiles and zoom) and returns each as an RGB image with its edges in
km east and north of home, which the single-run figures draw under everything else.
Only that server is asked. A tile that cannot be had (the server is down, an answer that
is not an image) leaves the maps without a basemap and is said in one note: the report
is still written.
"""

from __future__ import annotations

import io
import logging
import urllib.error
import urllib.request
from dataclasses import dataclass

import numpy as np

from fleet_link.geo import GeoPoint
from planner.web.view import tile_cover

__all__ = ["BasemapTile", "check_template", "fetch_basemap"]

log = logging.getLogger(__name__)

#: seconds to wait for one tile
TILE_TIMEOUT_S = 10.0
#: the largest tile read (bytes)
MAX_TILE_BYTES = 4 << 20


@dataclass(frozen=True)
class BasemapTile:
    """One tile: its pixels (rows north to south) and its edges in km around home."""

    image: np.ndarray  # (h, w, 3) uint8
    west: float
    east: float
    south: float
    north: float


def check_template(template: str) -> str | None:
    """Why ``template`` is no tile URL template (None: it is one)."""
    if not all(f"{{{k}}}" in template for k in "zxy"):
        return f"--tiles {template!r}: the template needs {{z}}, {{x}} and {{y}}"
    if not template.startswith(("http://", "https://")):
        return f"--tiles {template!r}: the template is an http:// or https:// URL"
    return None


def _image(data: bytes) -> np.ndarray:
    from PIL import Image  # matplotlib's own dependency

    with Image.open(io.BytesIO(data)) as img:
        return np.asarray(img.convert("RGB"))


def fetch_basemap(template: str, home: tuple[float, float, float],
                  extent_km: tuple[float, float, float, float]
                  ) -> tuple[list[BasemapTile], str | None]:
    """The tiles under a map of ``extent_km`` (x_min, x_max, y_min, y_max) around
    ``home`` (lat, lon, alt), and a note when they could not all be had (then none)."""
    tiles = []
    for t in tile_cover(template, GeoPoint(*home), extent_km):
        try:
            with urllib.request.urlopen(t["url"], timeout=TILE_TIMEOUT_S) as answer:  # noqa: S310
                data = answer.read(MAX_TILE_BYTES + 1)
            if len(data) > MAX_TILE_BYTES:
                raise ValueError(f"larger than {MAX_TILE_BYTES} bytes")
            image = _image(data)
        except (OSError, ValueError, urllib.error.URLError) as error:
            reason = getattr(error, "reason", None) or error
            return [], f"basemap: tile {t['url']}: {reason}; the maps are drawn without it"
        tiles.append(BasemapTile(image, t["west"], t["east"], t["south"], t["north"]))
    log.info("basemap: %d tiles from %s", len(tiles), template)
    return tiles, None
