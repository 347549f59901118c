"""The model policy's belief: per site, particles of the hazard ``H`` and its growth rate.

:class:`ParticleBelief` draws ``H ~ U(0, initial_max)`` and ``rho ~ U(0, rho_max)`` per
particle (the scenario's ranges), weights them by each reading (``y = max(H + eps, 0)``:
a Gaussian density, or ``P(H + eps <= 0)`` for a zero reading, :func:`reading_loglik`) and
by each UGV report (the visit removes :func:`visit_removal`; "hazard remains" means
``H - removed >= h_safe``), resamples, and moves every particle each round by the
model's own dynamics (:mod:`hazmodel.dynamics`, the equations the simulator's world runs).
"""

from __future__ import annotations

import math

import numpy as np

from hazmodel.dynamics import next_hazard, spatial_spread

__all__ = ["ndtr", "reading_loglik", "visit_removal", "ParticleBelief"]


def ndtr(x: np.ndarray) -> np.ndarray:
    """The standard normal CDF ``Phi(x)``, vectorised (math.erf)."""
    return 0.5 * (1.0 + _erf(np.asarray(x, dtype=float) / math.sqrt(2.0)))


_erf = np.vectorize(math.erf, otypes=[float])


def reading_loglik(h: np.ndarray, y: float, noise_std: float) -> np.ndarray:
    """``log p(y | H)`` for ``y = max(H + eps, 0)``: ``log N(y; H, s^2)`` (up to a
    constant), or ``log Phi(-H/s)`` for a zero reading."""
    if y <= 0.0:
        return np.log(np.maximum(ndtr(-h / noise_std), 1e-300))
    z = (y - h) / noise_std
    return -0.5 * z * z


def visit_removal(h: np.ndarray, unit: float, tank_left) -> np.ndarray:
    """What one UGV visit removes: ``min(H, Q_unit, tank left)`` (docs/method.md, Cleaning)."""
    return np.minimum(np.minimum(h, unit), np.maximum(tank_left, 0.0))


class ParticleBelief:
    """Per-site particles of (H, rho), equally weighted after every update."""

    def __init__(self, n_sites: int, n_particles: int, initial_max: float, rho_max: float,
                 kernel: np.ndarray, phi: float, k: float, noise_std: float,
                 rng: np.random.Generator):
        self.n, self.m = n_sites, n_particles
        self.h = rng.uniform(0.0, initial_max, size=(n_sites, n_particles))
        self.rho = rng.uniform(0.0, 1.0, size=(n_sites, n_particles)) * rho_max
        self.rho_max = rho_max
        self.rho_cap = rho_max  # the largest growth rate a particle may take
        self.kernel, self.phi, self.k, self.noise_std = kernel, phi, k, noise_std
        self.resolved = np.zeros(n_sites, dtype=bool)

    @property
    def mean(self) -> np.ndarray:
        return np.where(self.resolved, 0.0, self.h.mean(axis=1))

    @property
    def std(self) -> np.ndarray:
        return np.where(self.resolved, 0.0, self.h.std(axis=1))

    @property
    def rho_mean(self) -> np.ndarray:
        return self.rho.mean(axis=1)

    def outflow(self) -> np.ndarray:
        """``phi sum_j W_ji``: the spread one unit of site i's hazard sends per round."""
        return self.phi * self.kernel.sum(axis=0)

    def _reweight(self, site: int, logw: np.ndarray, rng: np.random.Generator) -> None:
        top = logw.max()
        if not np.isfinite(top):
            return  # the evidence contradicts every particle: keep the cloud
        w = np.exp(logw - top)  # the likeliest particle always keeps weight
        total = w.sum()
        # systematic resampling, then a small roughening of both coordinates
        cdf = np.cumsum(w / total)
        u = (rng.uniform() + np.arange(self.m)) / self.m
        idx = np.minimum(np.searchsorted(cdf, u), self.m - 1)
        h, rho = self.h[site, idx], self.rho[site, idx]
        self._take(site, idx)
        spread = max(float(h.std()), 0.2)
        self.h[site] = np.clip(h + rng.normal(0.0, 0.1 * spread, self.m), 0.0, self.k)
        self.rho[site] = np.clip(rho + rng.normal(0.0, 0.02 * self.rho_max, self.m),
                                 0.0, self.rho_cap)

    def _take(self, site: int, idx: np.ndarray) -> None:
        """What else a resample of ``site``'s particles must carry (a subclass's arrays)."""

    def observe_exact(self, site: int, h: float, rng: np.random.Generator) -> None:
        """The bound's reading: the true hazard. Growth rates are weighted by how well
        they predicted it (a 0.5-unit tolerance); the hazard is then set to it."""
        if self.resolved[site]:
            return
        self._reweight(site, reading_loglik(self.h[site], max(h, 1e-9), 0.5), rng)
        self.h[site] = h

    def observe(self, site: int, y: float, rng: np.random.Generator,
                noise_std: float | None = None) -> None:
        """Weight site's particles by one reading and resample."""
        if self.resolved[site]:
            return
        s = self.noise_std if noise_std is None else noise_std
        self._reweight(site, reading_loglik(self.h[site], y, s), rng)

    def clean(self, site: int, unit: float, tank_left: float, remains: bool, safe: float,
              rng: np.random.Generator) -> None:
        """One UGV visit: remove what it removes, keep the particles its report allows."""
        if self.resolved[site]:
            return
        if not remains:
            self.resolved[site] = True
            self.h[site] = 0.0
            return
        self.h[site] = self.h[site] - visit_removal(self.h[site], unit, tank_left)
        ok = self.h[site] >= safe
        if not ok.any():  # no particle explains the report: a residue just above h_safe
            self.h[site] = np.maximum(self.h[site], safe)
            return
        self._reweight(site, np.where(ok, 0.0, -np.inf), rng)
        self.h[site] = np.maximum(self.h[site], safe)  # roughening stays above h_safe

    def evolve(self) -> None:
        """One round of the dynamics (:mod:`hazmodel.dynamics`) for every particle, the
        spread from the sites' means; resolved sites stay at 0."""
        inflow = spatial_spread(self.mean, self.kernel, self.phi)
        self.h = next_hazard(self.h, self.rho, inflow[:, None], self.k)
        self.h[self.resolved] = 0.0
