"""One projection of the operating area, shared by every picture of it.

The live web map, the report's figures and the terminal monitor all place the
sites through :class:`AreaProjection`, so the same data gives the same picture
everywhere. Site and vehicle positions are kilometres east (``x``) and north
(``y``) of home, the depot at the origin (see :mod:`hazmodel.layout`); the
area drawn is the square ``[-hw, hw]^2`` km grown by a margin on every side.

Three targets:

* :meth:`AreaProjection.to_unit`: the unit square, origin bottom-left, north up
  (matplotlib axes in "axes fraction" terms);
* :meth:`AreaProjection.to_screen`: pixels of a ``width`` x ``height`` canvas,
  origin top-left, y down (an SVG or canvas); the area keeps its aspect ratio
  and is centred;
* :meth:`AreaProjection.to_grid`: the cell (column, row) of a ``cols`` x
  ``rows`` character grid, row 0 at the top (the terminal).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["AreaProjection"]


@dataclass(frozen=True)
class AreaProjection:
    """Kilometres around home to unit square, screen pixels or character cells."""

    half_width_km: float
    margin_fraction: float = 0.05

    def __post_init__(self) -> None:
        if not np.isfinite(self.half_width_km) or self.half_width_km <= 0:
            raise ValueError(f"half_width_km must be positive, not {self.half_width_km!r}")
        if not 0 <= self.margin_fraction < 0.5:
            raise ValueError(f"margin_fraction must be in [0, 0.5), not {self.margin_fraction!r}")

    @property
    def extent_km(self) -> tuple[float, float, float, float]:
        """``(x_min, x_max, y_min, y_max)`` of the drawn area, margin included."""
        r = self.half_width_km * (1.0 + 2.0 * self.margin_fraction)
        return (-r, r, -r, r)

    def to_unit(self, xy_km: np.ndarray | list | tuple) -> np.ndarray:
        """Positions (n, 2) or (2,) in km to the unit square (origin bottom-left, north up)."""
        xy = np.asarray(xy_km, dtype=float)
        x_min, x_max, y_min, y_max = self.extent_km
        out = np.empty_like(xy)
        out[..., 0] = (xy[..., 0] - x_min) / (x_max - x_min)
        out[..., 1] = (xy[..., 1] - y_min) / (y_max - y_min)
        return out

    def to_screen(self, xy_km: np.ndarray | list | tuple, width: float,
                  height: float) -> np.ndarray:
        """Positions in km to canvas pixels (origin top-left, y down), aspect kept, centred."""
        if width <= 0 or height <= 0:
            raise ValueError(f"canvas must be positive, not {width}x{height}")
        unit = self.to_unit(xy_km)
        side = min(width, height)
        out = np.empty_like(unit)
        out[..., 0] = (width - side) / 2.0 + unit[..., 0] * side
        out[..., 1] = (height - side) / 2.0 + (1.0 - unit[..., 1]) * side
        return out

    def to_grid(self, xy_km: np.ndarray | list | tuple, cols: int, rows: int) -> np.ndarray:
        """Positions in km to integer (column, row) cells of a character grid (row 0 on top)."""
        if cols < 1 or rows < 1:
            raise ValueError(f"grid must be at least 1x1, not {cols}x{rows}")
        unit = np.clip(self.to_unit(xy_km), 0.0, np.nextafter(1.0, 0.0))
        out = np.empty(unit.shape, dtype=int)
        out[..., 0] = np.floor(unit[..., 0] * cols).astype(int)
        out[..., 1] = np.floor((1.0 - unit[..., 1]) * rows).astype(int)
        out[..., 1] = np.clip(out[..., 1], 0, rows - 1)
        return out

    def to_dict(self) -> dict[str, float]:
        """What a page needs to apply the same projection in JavaScript."""
        x_min, x_max, y_min, y_max = self.extent_km
        return {"half_width_km": self.half_width_km, "margin_fraction": self.margin_fraction,
                "x_min": x_min, "x_max": x_max, "y_min": y_min, "y_max": y_max}
