"""The seeded site layout: one definition shared by the planner and the simulator.

A run's sites are the first draw of the layout stream keyed by ``(seed,
"WORLD")``; the simulator (``sitl_sim.world.draw_layout``) goes on drawing the
initial hazards and growth rates from the same generator. ``hazfleet run``,
``hazfleet sim`` and the headless engine therefore agree on where every site is.
A scenario with the team's own sites (``[sites] file``) has them instead, the same for
every seed (:func:`scenario_positions`); the seed still draws the hazards.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from hazmodel.ground_files import site_points_km

if TYPE_CHECKING:
    from hazmodel.scenario import Scenario

LAYOUT_STREAM = 0x57_4F_52_4C_44  # "WORLD"


def layout_generator(seed: int) -> np.random.Generator:
    """The run's layout stream (positions first, then the simulator's truth)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), LAYOUT_STREAM]))


def draw_positions(rng: np.random.Generator, n_sites: int, half_width_km: float) -> np.ndarray:
    """Sites uniform in ``[-hw, hw]^2`` km around the depot at the origin, shape (n, 2)."""
    return rng.uniform(-half_width_km, half_width_km, size=(n_sites, 2))


def scenario_positions(scenario: Scenario, seed: int) -> np.ndarray:
    """The sites of a run of ``scenario`` with ``seed``, (n, 2) km: the team's file's, or
    the seed's draw in the square."""
    if scenario.sites.points:
        return site_points_km(scenario)
    return draw_positions(layout_generator(seed), scenario.sites.count,
                          scenario.sites.half_width_km)
