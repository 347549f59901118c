"""How routes are drawn, one definition for the report's figures and the live map: UAV
sensing routes in blues, dashed; UGV cleaning routes in greens, solid (the hazard's own
ramp is yellow to red, so routes keep clear of it). Each vehicle keeps its shade in every
round and on both pictures (from the number its name ends with: uav1, uav2, ...).
"""

from __future__ import annotations

import re
import zlib
from dataclasses import dataclass

__all__ = ["ROUTE_STYLES", "RouteStyle", "route_colour"]


@dataclass(frozen=True)
class RouteStyle:
    """One phase's routes: the shades (one per vehicle, in turn) and the dash, as
    (on, off) lengths in line widths (None: solid)."""

    phase: str
    label: str
    shades: tuple[str, ...]
    dash: tuple[float, float] | None

    def dasharray(self, width: float) -> str | None:
        """The dash as SVG's ``stroke-dasharray`` for a line ``width`` wide."""
        if self.dash is None:
            return None
        return " ".join(f"{d * width:g}" for d in self.dash)


ROUTE_STYLES = {
    "sensing": RouteStyle("sensing", "sensing route (UAV)",
                          ("#1565c0", "#42a5f5", "#0d47a1", "#64b5f6"), (3.0, 1.75)),
    "cleaning": RouteStyle("cleaning", "cleaning route (UGV)",
                           ("#2e7d32", "#66bb6a", "#1b5e20", "#81c784"), None),
}

_NUMBER = re.compile(r"(\d+)$")


def route_colour(phase: str, vehicle: str) -> str:
    """The shade of ``vehicle``'s ``phase`` routes (the same in every round)."""
    shades = ROUTE_STYLES[phase].shades
    number = _NUMBER.search(vehicle)
    index = int(number.group(1)) - 1 if number else zlib.crc32(vehicle.encode())
    return shades[index % len(shades)]
