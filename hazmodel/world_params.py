"""The ground truth's parameters, and how a scenario file sets them.

:class:`WorldParams` is what the simulated world (``sitl_sim.world.HazardWorld``)
runs on; :func:`world_params` reads them off a scenario, so the headless engine,
``hazfleet sim`` and ``hazfleet rehearse`` build the same world from the same file.
The world's hazard is the scenario's ``[hazard]`` overridden by its ``[truth]`` (the
values the planner is not told); the planner reads ``[hazard]`` alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from hazmodel.ground_files import site_points_km
from hazmodel.scenario import Scenario

__all__ = ["WorldParams", "world_params"]


@dataclass(frozen=True)
class WorldParams:
    """Ground truth parameters (docs/method.md: dynamics, sensing, cleaning)."""

    carrying_capacity: float = 200.0  # K
    spread_coefficient: float = 0.01  # phi
    spread_distance_unit: Literal["m", "km"] = "m"
    initial_max: float = 100.0
    growth_rate_max: float = 0.1  # rho_max
    safe_level: float = 1.0  # h_safe
    noise_std: float = 5.0  # sigma_eps
    clip_readings: bool = True
    unit_removal: float = 25.0  # Q_unit
    removal: Literal["available", "planned"] = "available"
    half_width_km: float = 0.5
    # the team's own sites (km east and north of home); None: drawn from the seed
    site_positions_km: tuple[tuple[float, float], ...] | None = None


def world_params(scenario: Scenario, rho_max: float | None = None) -> WorldParams:
    """The simulator's ground-truth parameters from a scenario file: its ``[hazard]``
    overridden by its ``[truth]`` (:attr:`~hazmodel.scenario.Scenario.world_hazard`), the
    growth-rate maximum by ``rho_max`` when given."""
    h = scenario.world_hazard
    return WorldParams(
        carrying_capacity=h.carrying_capacity, spread_coefficient=h.spread_coefficient,
        spread_distance_unit=h.spread_distance_unit, initial_max=h.initial_max,
        growth_rate_max=h.growth_rate_max if rho_max is None else rho_max,
        safe_level=h.safe_level, noise_std=h.noise_std, clip_readings=h.clip_readings,
        unit_removal=scenario.cleaning.unit_removal, removal=h.removal,
        half_width_km=scenario.sites.half_width_km,
        site_positions_km=tuple((float(e), float(n)) for e, n in site_points_km(scenario))
        if scenario.sites.points else None,
    )
