"""Learning the world's parameters online: the configured values become a prior.

The model policy's particle belief (:mod:`planner.strategies.particles`) moves each site's
particles of ``(H, rho)`` by the scenario's dynamics. Nobody in the field knows that
dynamics' parameters; :class:`LearningBelief` keeps a posterior over each of them on a
grid of factors of the configured value (``0.3 ... 3``, a log-normal prior with the
configured value at its centre and a factor of two off as often as not,
:class:`LearningParams`) and updates it every round from
what the vehicles reported:

* **The initial hazard's range** ``initial_max`` and **the growth rates' range**
  ``growth_rate_max`` are a hierarchical prior: each particle keeps its initial hazard
  ``h0`` and its growth rate, drawn from the prior mixture ``sum_c P(c) U(0, c v)``. The
  evidence of the range ``c v`` is, per observed site, the posterior mean of the prior
  ratio ``p(theta | c) / p(theta | P)`` (:func:`log_site_evidence`: the marginal likelihood
  ratio, by importance sampling on the site's posterior particles); the sites' evidence
  adds up (sites are independent given the range). Each round the particles of *every*
  site (those never read too) are then re-weighted to the new mixture and resampled, so
  what the read sites showed reaches the unread ones.
* **The sensors' noise** ``noise_std``: each particle carries its readings'
  log-likelihood under every noise on the grid (:func:`reading_loglik_grid`); a noise's
  evidence is the posterior mean of the likelihood ratio, and when the posterior's median
  moves, the particles are re-weighted to it.
* **The spread coefficient** and **the carrying capacity** change the dynamics, not a
  prior: their evidence is each reading's one-step predictive likelihood, from the
  particles before the round's move moved once by each value on the grid (a prequential
  score: :meth:`LearningBelief.observe`). The belief moves by the posterior's median.
  (On the paper's ground the spread adds about a tenth of a unit a round against readings
  with a noise of 5: its posterior stays near the prior, and says so by its spread.)

:meth:`LearningBelief.estimates` gives each parameter's posterior mean and deviation
(:class:`planner.strategies.estimates.WorldEstimates`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hazmodel.dynamics import spatial_spread
from planner.strategies.estimates import ESTIMATED, Estimate, WorldEstimates
from planner.strategies.particles import ParticleBelief

__all__ = ["LearningParams", "LearningBelief", "scale_grid", "log_prior", "range_density",
           "log_site_evidence", "reading_loglik_grid", "resample_rows", "grid_summary"]

_LOG_TINY = -700.0


@dataclass(frozen=True)
class LearningParams:
    """The grids and the hyper-prior: every parameter's value is ``c v`` with ``v`` the
    configured one and ``c`` on a geometric grid; ``log c ~ N(0, prior_sd_log)``."""

    grid_low: float = 1.0 / 3.0  # the grid is symmetric in log: 1 (the configured value) is on it
    grid_high: float = 3.0
    grid_points: int = 15
    # a factor of two off is one deviation (a team's guess is off by that as often as not;
    # wider priors, 1.0, cost the paper's world more than they bought where it is off)
    prior_sd_log: float = math.log(2.0)
    edge: float = 0.1  # the ranges' soft upper edge, a fraction of the range
    noise_span: int = 4  # the noise's three readings of a site lie within this many rounds
    # a noise residual's readings are all above this many configured noises (lower, the
    # readings' clip at 0 would hide the negative errors)
    noise_floor: float = 2.0
    settled: float = 0.3  # the spread moves the belief once its log's deviation is this
    growth_points: int = 121  # the growth rates' grid per site (0 to the largest range's edge)


# --- the grid and its posterior ---------------------------------------------------------


def scale_grid(low: float, high: float, points: int) -> np.ndarray:
    """The factors ``c`` of the configured value: ``points`` geometric steps, low to high."""
    return np.geomspace(low, high, points)


def log_prior(grid: np.ndarray, sd_log: float) -> np.ndarray:
    """``log P(c)`` on the grid, normalised: ``log c ~ N(0, sd_log)``."""
    lp = -0.5 * (np.log(grid) / sd_log) ** 2
    return lp - np.logaddexp.reduce(lp)


def normalised(log_weights: np.ndarray) -> np.ndarray:
    """Weights from log weights (the largest kept finite)."""
    w = np.exp(log_weights - log_weights.max())
    return w / w.sum()


def range_density(x: np.ndarray, uppers: np.ndarray, edge: float) -> np.ndarray:
    """``p(x | u)`` of a range ``U(0, u)`` with a soft upper edge (a logistic of width
    ``edge u``: a uniform draw plus logistic noise, reflected at 0) for each ``u``: shape
    ``(len(uppers),) + x.shape``. The soft edge keeps one site's few particles above a
    range from ruling it out."""
    u = uppers.reshape((-1,) + (1,) * x.ndim)
    with np.errstate(over="ignore"):
        inside = 1.0 / (1.0 + np.exp((x - u) / (edge * u)))
    return np.where(x >= 0.0, inside / u, 0.0)


def draw_range(uppers: np.ndarray, edge: float, rng: np.random.Generator) -> np.ndarray:
    """Draws of :func:`range_density` for each upper bound in ``uppers`` (any shape)."""
    x = rng.uniform(size=uppers.shape) * uppers + edge * uppers * rng.logistic(size=uppers.shape)
    return np.abs(x)


def log_mix(ll: np.ndarray, weights: np.ndarray, axis: int) -> np.ndarray:
    """``log sum_g w_g exp(ll_g)`` along ``axis`` (``weights`` broadcast along it): a
    mixture's log-likelihood, by one exponential an element."""
    top = ll.max(axis=axis, keepdims=True)
    top = np.where(np.isfinite(top), top, 0.0)
    with np.errstate(divide="ignore"):
        return np.log((np.exp(ll - top) * weights).sum(axis=axis)) + np.squeeze(top, axis)


def log_site_evidence(ratio: np.ndarray) -> np.ndarray:
    """``log E_post[ratio]`` per grid value and site, for ``ratio`` of shape
    ``(grid, sites, particles)``: each site's marginal likelihood of the grid's value
    against the current one, importance-sampled on its posterior particles."""
    with np.errstate(divide="ignore"):
        return np.log(ratio.mean(axis=-1))


def grid_summary(values: np.ndarray, weights: np.ndarray) -> tuple[float, float, float]:
    """Posterior (mean, standard deviation, median) of a grid distribution."""
    mean = float(weights @ values)
    std = float(np.sqrt(max(weights @ (values - mean) ** 2, 0.0)))
    median = float(values[min(int(np.searchsorted(np.cumsum(weights), 0.5)), len(values) - 1)])
    return mean, std, median


def _erfc(x: np.ndarray) -> np.ndarray:
    """``erfc(x)`` to about 1e-7 (Numerical Recipes' Chebyshev fit), vectorised."""
    z = np.abs(x)
    t = 1.0 / (1.0 + 0.5 * z)
    poly = (-z * z - 1.26551223 + t * (1.00002368 + t * (0.37409196 + t * (0.09678418 + t * (
        -0.18628806 + t * (0.27886807 + t * (-1.13520398 + t * (1.48851587 + t * (
            -0.82215223 + t * 0.17087277)))))))))
    r = t * np.exp(poly)
    return np.where(x >= 0.0, r, 2.0 - r)


def reading_loglik_grid(h: np.ndarray, y: float, noises: np.ndarray) -> np.ndarray:
    """``log p(y | H, s)`` for each noise ``s`` (shape ``(len(noises),) + h.shape``) of a
    reading ``y = max(H + eps, 0)``: the Gaussian density with its ``-log s`` (the grid's
    values are compared with each other), or ``log Phi(-H/s)`` for a zero reading."""
    s = noises.reshape((-1,) + (1,) * h.ndim)
    if y <= 0.0:
        phi = 0.5 * _erfc(h / (s * math.sqrt(2.0)))
        return np.log(np.maximum(phi, 1e-300))
    z = (y - h) / s
    return -0.5 * z * z - np.log(s)


def noise_residuals(rounds: list[int], ys: list[float], span: int,
                    floor: float = 0.0) -> list[tuple[float, float]]:
    """A site's readings between two cleanings (rounds ascending) as residuals of the
    noise: for every other three consecutive readings within ``span`` rounds, all above
    ``floor``,
    the middle one's distance from the chord of the outer two, ``r``, with its variance
    in units of the noise's, ``v = 1 + a^2 + b^2`` (``a``, ``b`` the chord's weights). A
    smooth trend (growth, spread) cancels to first order."""
    out = []
    for i in range(0, len(rounds) - 2, 2):
        t1, t2, t3 = rounds[i:i + 3]
        y1, y2, y3 = ys[i:i + 3]
        if t3 - t1 > span or min(y1, y2, y3) <= floor or not t1 < t2 < t3:
            continue
        a, b = (t3 - t2) / (t3 - t1), (t2 - t1) / (t3 - t1)
        out.append((y2 - (a * y1 + b * y3), 1.0 + a * a + b * b))
    return out


def log_noise_evidence(residuals: list[tuple[float, float]], noises: np.ndarray) -> np.ndarray:
    """``sum log N(r; 0, s^2 v)`` over the residuals, for each noise ``s`` on the grid."""
    if not residuals:
        return np.zeros(len(noises))
    r, v = np.array(residuals).T
    var = noises[:, None] ** 2 * v[None, :]
    return (-0.5 * r[None, :] ** 2 / var - 0.5 * np.log(var)).sum(axis=1)


def growth_loglik(y1: float, y2: float, dt: int, rhos: np.ndarray, inflows: np.ndarray,
                  k: float, noise: float) -> np.ndarray:
    """``log p(y2 | y1, phi, rho)`` of two readings of a site ``dt`` rounds apart with no
    cleaning between, for each spread inflow (``phi`` times the site's ``sum_j W_ij H_j``,
    held) and each growth rate: shape ``(len(inflows), len(rhos))``. ``y1`` is moved ``dt``
    rounds by the dynamics (:mod:`hazmodel.dynamics`); both readings' noise is in the
    difference, the first one's grown with it."""
    h = np.full((len(inflows), len(rhos)), float(y1))
    slope = np.ones_like(h)
    for _ in range(dt):
        slope = slope * (1.0 + rhos * (1.0 - 2.0 * h / k))
        h = np.clip(h + rhos * h * (1.0 - h / k) + inflows[:, None], 0.0, k)
    var = noise**2 * (1.0 + slope**2)
    return -0.5 * (y2 - h) ** 2 / var - 0.5 * np.log(var)


def resample_rows(log_w: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Systematic resampling of each row of ``log_w`` (sites x particles) at once: the
    indices of the particles each row keeps (one uniform draw a row)."""
    n, m = log_w.shape
    w = np.exp(log_w - log_w.max(axis=1, keepdims=True))
    cdf = np.cumsum(w, axis=1)
    cdf = cdf / cdf[:, -1:]
    cdf[:, -1] = 1.0
    u = (rng.uniform(size=(n, 1)) + np.arange(m)[None, :]) / m
    rows = np.arange(n)[:, None]
    flat = np.searchsorted((cdf + 2.0 * rows).ravel(), (u + 2.0 * rows).ravel())
    return np.minimum(flat.reshape(n, m) - rows * m, m - 1)


# --- the belief that learns ---------------------------------------------------------------


class LearningBelief(ParticleBelief):
    """A :class:`ParticleBelief` whose world parameters are learned (module docstring).

    ``initial_max``, ``rho_max``, ``phi``, ``k`` and ``noise_std`` are the configured values:
    the centres of the priors."""

    def __init__(self, n_sites: int, n_particles: int, initial_max: float, rho_max: float,
                 kernel: np.ndarray, phi: float, k: float, noise_std: float,
                 rng: np.random.Generator, params: LearningParams = LearningParams()):
        super().__init__(n_sites, n_particles, initial_max, rho_max, kernel, phi, k,
                         noise_std, rng)
        self.learning = params
        self.grid = scale_grid(params.grid_low, params.grid_high, params.grid_points)
        self.log_p0 = log_prior(self.grid, params.prior_sd_log)
        self.configured = {"initial_max": initial_max, "growth_rate_max": rho_max,
                           "spread_coefficient": phi, "carrying_capacity": k,
                           "noise_std": noise_std}
        g, shape = len(self.grid), (n_sites, n_particles)
        p0 = np.exp(self.log_p0)
        # the hierarchical ranges: every particle drawn from the prior mixture
        self.p_init, self.p_rho = p0.copy(), p0.copy()
        edge = params.edge
        self.h0 = draw_range(rng.choice(self.grid, size=shape, p=p0) * initial_max, edge, rng)
        self.rho = draw_range(rng.choice(self.grid, size=shape, p=p0) * rho_max, edge, rng)
        self.rho_cap = float(self.grid[-1] * rho_max * (1.0 + 10.0 * edge))
        self.rho = np.minimum(self.rho, self.rho_cap)
        self.h = np.minimum(self.h0, k)
        # the noise: each particle's readings' log-likelihood under every noise of the grid
        # (to re-weight them when the noise's estimate moves), the readings between
        # cleanings per site (the estimate's residuals)
        self.noises = self.grid * noise_std
        self.loglik = np.zeros((n_sites, n_particles, g))
        self.p_noise = p0.copy()
        self.noise_std = float(self.p_noise @ self.noises)  # the posterior mean
        self._runs: list[list[tuple[list[int], list[float]]]] = [[([], [])]
                                                                 for _ in range(n_sites)]
        # the capacity: the grid's values the readings allow (a reading is at most K plus
        # its noise)
        self.score_k = np.zeros(g)
        self.n_read = np.zeros(n_sites, dtype=int)
        # the growth rates' evidence per site, on a fine grid, from pairs of readings (not from
        # the particles: resampling thins out their growth rates)
        self.rho_axis = np.linspace(0.0, self.rho_cap, params.growth_points)
        self.growth_ll = np.zeros((n_sites, g, params.growth_points))  # (site, phi, rho)
        self._inflow = np.zeros(n_sites)  # sum_j W_ij H_j at each site's last reading
        self.p_phi = p0.copy()

    # -- what a resample must carry ------------------------------------------------------
    def _take(self, site: int, idx: np.ndarray) -> None:
        self.h0[site] = self.h0[site, idx]
        self.loglik[site] = self.loglik[site, idx]

    def observe(self, site: int, y: float, rng: np.random.Generator,
                noise_std: float | None = None) -> None:
        """Score the dynamics' grids by the reading's one-step prediction, add the reading
        to every particle's likelihood under each noise, then weight the particles by the
        reading's likelihood under the noise's posterior (a mixture over the grid: no one
        noise is taken as the truth) and resample."""
        if self.resolved[site]:
            return
        self.n_read[site] += 1
        # no capacity below what was read; the grid's largest stays possible
        ks = self.grid * self.configured["carrying_capacity"]
        below = ks < y - 4.0 * self.noise_std
        below[-1] = False
        self.score_k[below] = -np.inf
        ll = reading_loglik_grid(self.h[site], y, self.noises)  # (grid, particles)
        self.loglik[site] += ll.T
        self._reweight(site, log_mix(ll, self.p_noise[:, None], axis=0), rng)

    def clean(self, site: int, unit: float, tank_left: float, remains: bool, safe: float,
              rng: np.random.Generator) -> None:
        """A visit: as :meth:`ParticleBelief.clean`; the readings after it start a new run."""
        if not self.resolved[site] and self._runs[site][-1][0]:
            self._runs[site].append(([], []))
        super().clean(site, unit, tank_left, remains, safe, rng)

    # -- the round's update ----------------------------------------------------------------
    def learn(self, round_index: int, readings: list[tuple[int, float]],
              rng: np.random.Generator) -> None:
        """After the round's readings (observed already): the posteriors of every
        parameter from every site ever read (a cleaned site's particles keep their initial
        hazard and growth rate), then every site's particles re-weighted to the new priors
        and noise (a resolved site's hazard stays 0)."""
        floor = self.learning.noise_floor * self.configured["noise_std"]
        phis = self.grid * self.configured["spread_coefficient"]
        for site, y in readings:
            rounds, ys = self._runs[site][-1]
            if rounds and rounds[-1] < round_index and min(ys[-1], y) > floor:
                self.growth_ll[site] += growth_loglik(
                    ys[-1], y, round_index - rounds[-1], self.rho_axis,
                    phis * self._inflow[site], self.k, self.noise_std)
            rounds.append(round_index)
            ys.append(y)
        base = spatial_spread(self.mean, self.kernel, 1.0)
        for site, _ in readings:
            self._inflow[site] = base[site]
        seen = self.n_read > 0
        log_w = np.zeros((self.n, self.m))
        v, edge = self.configured, self.learning.edge
        for attr, values, x in (("p_init", self.grid * v["initial_max"], self.h0),
                                ("p_rho", self.grid * v["growth_rate_max"], self.rho)):
            if not seen.any():
                break
            dens = range_density(x, values, edge)  # (grid, sites, particles)
            cur = np.maximum(np.tensordot(getattr(self, attr), dens, axes=1), 1e-300)
            if attr == "p_init":
                ratio = dens[:, seen] / cur[seen]
                post = self.log_p0 + log_site_evidence(ratio).sum(axis=1)
            else:
                joint = self._growth_evidence(values)  # (phi, range)
                post = self.log_p0 + np.logaddexp.reduce(joint + self.log_p0[:, None], axis=0)
                self.p_phi = normalised(self.log_p0 + np.logaddexp.reduce(
                    joint + self.log_p0[None, :], axis=1))
            if not np.isfinite(post).any():
                continue  # nothing on the grid explains the particles: keep the prior
            new = normalised(np.where(np.isfinite(post), post, -np.inf))
            with np.errstate(divide="ignore"):
                log_w += np.log(np.tensordot(new, dens, axes=1)) - np.log(cur)
            setattr(self, attr, new)
        residuals = [r for runs in self._runs for rounds, ys in runs
                     for r in noise_residuals(rounds, ys, self.learning.noise_span,
                                              floor)]
        new = normalised(self.log_p0 + log_noise_evidence(residuals, self.noises))
        with np.errstate(divide="ignore"):
            log_w += (log_mix(self.loglik, new, axis=2)
                      - log_mix(self.loglik, self.p_noise, axis=2))
        self.p_noise = new
        self.noise_std = float(new @ self.noises)
        # the spread is weakly identified: the belief moves by it only once its posterior
        # is narrow
        log_sd = grid_summary(np.log(self.grid), self.p_phi)[1]
        median = grid_summary(self.grid, self.p_phi)[2]
        self.phi = v["spread_coefficient"] * (median if log_sd <= self.learning.settled else 1.0)
        # the capacity moves only when the readings rule the configured one out: to the
        # smallest they allow (the posterior's median would move with the prior's width)
        allowed = np.isfinite(self.score_k) & (self.grid >= 1.0 - 1e-12)
        self.k = float(self.grid[np.flatnonzero(allowed)[0]] * v["carrying_capacity"])
        self._resample(log_w, rng)

    def _growth_evidence(self, uppers: np.ndarray) -> np.ndarray:
        """``sum_i log int L_i(phi, rho) p(rho | u) drho`` for each spread ``phi`` and range
        ``u`` (shape ``(phi, u)``): the sites' pairs of readings (:func:`growth_loglik`)
        against each range of the growth rates and each spread."""
        rows = np.flatnonzero(self.growth_ll.any(axis=(1, 2)))
        if not rows.size:
            return np.zeros((len(self.grid), len(uppers)))
        prior = range_density(self.rho_axis, uppers, self.learning.edge)  # (u, rhos)
        prior = prior / prior.sum(axis=1, keepdims=True)
        ll = self.growth_ll[rows]  # (sites, phi, rhos)
        top = ll.max(axis=2, keepdims=True)
        with np.errstate(divide="ignore"):
            return (np.log(np.exp(ll - top) @ prior.T) + top).sum(axis=0)

    def _resample(self, log_w: np.ndarray, rng: np.random.Generator) -> None:
        log_w = np.where(np.isfinite(log_w), log_w, _LOG_TINY)
        rows = np.flatnonzero(np.ptp(log_w, axis=1) > 1e-9)
        if not rows.size:
            return
        idx = resample_rows(log_w[rows], rng)
        take = rows[:, None]
        self.h[rows], self.rho[rows] = self.h[take, idx], self.rho[take, idx]
        self.h0[rows], self.loglik[rows] = self.h0[take, idx], self.loglik[take, idx]
        spread = np.maximum(self.h[rows].std(axis=1, keepdims=True), 0.2)
        self.h[rows] = np.clip(self.h[rows] + rng.normal(0.0, 1.0, idx.shape) * 0.1 * spread,
                               0.0, self.k)
        self.rho[rows] = np.clip(
            self.rho[rows] + rng.normal(0.0, 0.02 * self.rho_max, idx.shape), 0.0, self.rho_cap)
        self.h[self.resolved] = 0.0

    # -- what it believes ------------------------------------------------------------------
    def estimates(self, round_index: int) -> WorldEstimates:
        """Each parameter's posterior mean and deviation (the configured value its prior)."""
        v = self.configured
        posts = {"growth_rate_max": self.p_rho,
                 "spread_coefficient": self.p_phi,
                 "carrying_capacity": normalised(self.log_p0 + self.score_k),
                 "initial_max": self.p_init, "noise_std": self.p_noise}
        out = {}
        for name, w in posts.items():
            mean, std, _ = grid_summary(self.grid * v[name], w)
            out[name] = Estimate(name, float(v[name]), mean, std)
        return WorldEstimates(round_index, tuple(out[name] for name in ESTIMATED))
