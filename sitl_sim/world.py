"""The ground-truth hazard world of docs/method.md: seeded, vectorised over sites, no I/O.

The world owns the true hazard ``H_i`` of every site. The planner never sees it;
it only sees noisy readings (:meth:`HazardWorld.sense`) and yes/no cleaning
reports (:meth:`HazardWorld.clean`); each round moves it by the dynamics of
:mod:`hazmodel.dynamics` (the model policy's particle belief uses the same functions).
Everything random is keyed by the seed:

* the layout, initial hazards and growth rates come from one stream keyed by
  ``(seed, "world")``; growth rates are drawn as ``U(0, 1) * rho_max`` so the
  same seed gives the same layout and hazards at every ``rho_max``;
* each reading's noise comes from a counter-based generator (Philox) keyed by
  the seed, with the counter ``(site, round, visit)``: two strategies that
  sense the same site in the same round get the same noise draw.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from hazmodel.dynamics import next_hazard, spatial_spread, spread_kernel
from hazmodel.layout import draw_positions, layout_generator
from hazmodel.world_params import WorldParams

__all__ = [
    "WorldError",
    "Layout",
    "draw_layout",
    "CleanOutcome",
    "HazardWorld",
]

log = logging.getLogger(__name__)

_NOISE_STREAM = 0x4E_4F_49_53_45  # "NOISE"


class WorldError(Exception):
    """Base class of the simulator's errors (the sitl_sim error hierarchy)."""


@dataclass(frozen=True)
class Layout:
    """Site positions (km, east/north of the depot at the origin) and initial truth."""

    positions_km: np.ndarray  # (N, 2)
    initial_hazard: np.ndarray  # (N,)
    growth_rate: np.ndarray  # (N,)


def draw_layout(n_sites: int, params: WorldParams, seed: int) -> Layout:
    """Sites uniform in the square (or the team's own, ``params.site_positions_km``: the
    square's draw is made and set aside, so the hazards are the seed's as ever),
    ``H_i ~ U(0, initial_max)``, ``rho_i ~ U(0, rho_max)``."""
    rng = layout_generator(seed)
    positions = draw_positions(rng, n_sites, params.half_width_km)
    if params.site_positions_km is not None:
        positions = np.asarray(params.site_positions_km, dtype=float).reshape(n_sites, 2)
    initial = rng.uniform(0.0, params.initial_max, size=n_sites)
    growth = rng.uniform(0.0, 1.0, size=n_sites) * params.growth_rate_max
    return Layout(positions, initial, growth)


@dataclass(frozen=True)
class CleanOutcome:
    """What one UGV visit did: hazard removed (truth) and its yes/no report."""

    site: int
    removed: float
    hazard_remains: bool  # the UGV's report: true hazard still >= h_safe


class HazardWorld:
    """The true hazards of one run. Mutated only by sense/clean/evolve calls."""

    def __init__(self, layout: Layout, params: WorldParams, seed: int):
        self.params = params
        self.seed = int(seed)
        self.positions_km = np.asarray(layout.positions_km, dtype=float)
        self.growth_rate = np.asarray(layout.growth_rate, dtype=float)
        self._hazard = np.clip(
            np.asarray(layout.initial_hazard, dtype=float), 0.0, params.carrying_capacity
        )
        self.resolved = np.zeros(len(self._hazard), dtype=bool)
        self._kernel = spread_kernel(self.positions_km, params.spread_distance_unit)
        key = np.random.SeedSequence([self.seed, _NOISE_STREAM]).generate_state(2, np.uint64)
        self._noise_key = key
        self.removed_total = 0.0

    @classmethod
    def draw(cls, n_sites: int, params: WorldParams, seed: int) -> HazardWorld:
        return cls(draw_layout(n_sites, params, seed), params, seed)

    @property
    def n_sites(self) -> int:
        return len(self._hazard)

    @property
    def hazard(self) -> np.ndarray:
        """A copy of the true hazards."""
        return self._hazard.copy()

    def _check_site(self, site: int) -> int:
        if not 0 <= site < self.n_sites:
            raise WorldError(f"site {site} is out of range 0..{self.n_sites - 1}")
        return int(site)

    def noise(self, site: int, round_index: int, visit: int = 0) -> float:
        """The standard normal draw for (site, round, visit): counter-based, order-free."""
        counter = np.array([site, round_index, visit, 0], dtype=np.uint64)
        bitgen = np.random.Philox(counter=counter, key=self._noise_key)
        return float(np.random.Generator(bitgen).standard_normal())

    def sense(self, site: int, round_index: int, visit: int = 0) -> float:
        """A noisy reading ``y = max(H_i + eps, 0)``, ``eps ~ N(0, sigma_eps^2)``."""
        site = self._check_site(site)
        y = float(self._hazard[site]) + self.params.noise_std * self.noise(site, round_index, visit)
        return max(y, 0.0) if self.params.clip_readings else y

    def clean(self, site: int, tank_left: float, planned: float | None = None) -> CleanOutcome:
        """A UGV visit: removes ``min(H_i, Q_unit, tank_left)`` and reports what remains.

        With ``removal="planned"`` (an alternative reading of the paper) it removes
        ``min(H_i, planned, tank_left)`` instead. A site left below h_safe is
        resolved: set to 0 for good.
        """
        site = self._check_site(site)
        p = self.params
        limit = p.unit_removal if p.removal == "available" or planned is None else planned
        removed = float(max(0.0, min(self._hazard[site], limit, tank_left)))
        self._hazard[site] -= removed
        self.removed_total += removed
        remains = bool(self._hazard[site] >= p.safe_level)
        if not remains and not self.resolved[site]:
            self.resolved[site] = True
            self._hazard[site] = 0.0
        return CleanOutcome(site, removed, remains)

    def all_safe(self) -> bool:
        """Every true hazard below h_safe (the stopping rule)."""
        return bool(np.all(self._hazard < self.params.safe_level))

    def evolve(self) -> None:
        """Advance the hazards by one round of the dynamics (:mod:`hazmodel.dynamics`),
        clipped to [0, K]; resolved sites stay at 0."""
        p = self.params
        inflow = spatial_spread(self._hazard, self._kernel, p.spread_coefficient)
        hazard = next_hazard(self._hazard, self.growth_rate, inflow, p.carrying_capacity)
        hazard[self.resolved] = 0.0
        self._hazard = hazard
