"""The seeded site layout: one definition shared by the planner and the simulator.

A run's sites are the first draw of the layout stream keyed by ``(seed,
"WORLD")``; the simulator (``sitl_sim.world.draw_layout``) goes on drawing the
initial hazards and growth rates from the same generator. ``hazfleet run``,
``hazfleet sim`` and the headless engine therefore agree on where every site is.
"""

from __future__ import annotations

import numpy as np

LAYOUT_STREAM = 0x57_4F_52_4C_44  # "WORLD"


def layout_generator(seed: int) -> np.random.Generator:
    """The run's layout stream (positions first, then the simulator's truth)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), LAYOUT_STREAM]))


def draw_positions(rng: np.random.Generator, n_sites: int, half_width_km: float) -> np.ndarray:
    """Sites uniform in ``[-hw, hw]^2`` km around the depot at the origin, shape (n, 2)."""
    return rng.uniform(-half_width_km, half_width_km, size=(n_sites, 2))
