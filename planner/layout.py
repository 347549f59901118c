"""The seeded site layout: moved to :mod:`hazmodel.layout`; this name is kept as a re-export."""

from __future__ import annotations

from hazmodel.layout import LAYOUT_STREAM, draw_positions, layout_generator

__all__ = ["LAYOUT_STREAM", "draw_positions", "layout_generator"]
