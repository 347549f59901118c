"""Per-site hazard beliefs: Algorithm 1, propagation and the residual boost (docs/method.md).

Each equation is one small function named after what it computes; the
:class:`BeliefState` keeps the per-site arrays and applies them, vectorised
over sites. Rounds are counted from 1; round 0 is the prior.

The update is the paper's, taken literally: each time a site is observed,
*all* its past observations are re-weighted and combined with the previous
posterior as the prior, so old evidence is counted again every round (the
variance falls fast; docs/method.md, "What a prototype measured").
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from planner.errors import BeliefError


@dataclass(frozen=True)
class BeliefParams:
    prior_mean: float = 0.0  # mu_0
    prior_variance: float = 100.0  # sigma_0^2
    noise_std: float = 5.0  # sigma_eps
    decay: float = 0.5  # lambda
    variance_growth: float = 0.5  # gamma
    gradient_smoothing: float = 0.3  # alpha
    max_variance: float = 100.0  # sigma_max^2
    residual_boost: float = 100.0  # zeta
    mean_anchor: Literal["observation_or_cleaning", "observation"] = "observation_or_cleaning"


# --- Algorithm 1: time-weighted Bayesian update -------------------------------------------


def time_weights(now: int, taus: np.ndarray, decay: float) -> np.ndarray:
    """``w_k = exp(-lambda (t - tau_k))`` (Alg. 1)."""
    return np.exp(-decay * (now - taus))


def weighted_mean_observation(weights: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """``ybar = sum_k w_k y_k / sum_k w_k`` per row (Alg. 1, normalised)."""
    return (weights * ys).sum(axis=-1) / weights.sum(axis=-1)


def effective_sample_size(weights: np.ndarray) -> np.ndarray:
    """``N_eff = (sum_k w_k)^2 / sum_k w_k^2`` per row (Alg. 1)."""
    return weights.sum(axis=-1) ** 2 / (weights**2).sum(axis=-1)


def posterior_variance(var_prev: np.ndarray, n_eff: np.ndarray, noise_var: float) -> np.ndarray:
    """``sigma^2 = (1/sigma_prev^2 + N_eff/sigma_eps^2)^-1`` (Alg. 1)."""
    return 1.0 / (1.0 / var_prev + n_eff / noise_var)


def posterior_mean(
    var_post: np.ndarray, mu_prev: np.ndarray, var_prev: np.ndarray,
    n_eff: np.ndarray, ybar: np.ndarray, noise_var: float,
) -> np.ndarray:
    """``mu = sigma^2 (mu_prev/sigma_prev^2 + N_eff ybar/sigma_eps^2)`` (Alg. 1)."""
    return var_post * (mu_prev / var_prev + n_eff * ybar / noise_var)


# --- Propagation for unobserved sites ----------------------------------------------------


def propagated_variance(
    var_last: np.ndarray, dt: np.ndarray, gamma: float, var_max: float
) -> np.ndarray:
    """``sigma^2 = min((1 + gamma dt) sigma_last^2, sigma_max^2)`` (propagation)."""
    return np.minimum((1.0 + gamma * dt) * var_last, var_max)


def smoothed_gradient(
    y_new: np.ndarray, y_prev: np.ndarray, dt: np.ndarray, g_prev: np.ndarray, alpha: float
) -> np.ndarray:
    """``g = alpha (y_new - y_prev)/dt + (1 - alpha) g_prev`` (propagation, gradient)."""
    return alpha * (y_new - y_prev) / dt + (1.0 - alpha) * g_prev


def extrapolated_mean(mu_anchor: np.ndarray, g: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """``mu = max(mu_anchor + g dt, 0)`` (propagation, mean extrapolation)."""
    return np.maximum(mu_anchor + g * dt, 0.0)


# --- Cleaning ----------------------------------------------------------------------------


def cleaning_load(mu: np.ndarray, unit_removal: float) -> np.ndarray:
    """``R_i = min(mu_i, Q_unit)``: the planned load of one visit (step 7)."""
    return np.minimum(np.maximum(mu, 0.0), unit_removal)


def cleaning_value(mu: np.ndarray, load: np.ndarray) -> np.ndarray:
    """``pi_i = mu_i R_i``: the cleaning VRPP's visit value (step 7)."""
    return np.maximum(mu, 0.0) * load


def residual_boost(var: np.ndarray, zeta: float, var_max: float) -> np.ndarray:
    """``sigma^2 <- min(sigma^2 + zeta, sigma_max^2)`` (step 10)."""
    return np.minimum(var + zeta, var_max)


@dataclass(frozen=True)
class Reading:
    """One hazard reading ``y`` of ``site`` taken in ``round``."""

    site: int
    value: float
    round: int


@dataclass(frozen=True)
class CleanReport:
    """One UGV visit's report: the load it was planned to remove and whether hazard remains."""

    site: int
    planned: float
    hazard_remains: bool
    round: int


class BeliefState:
    """Per-site beliefs and the bookkeeping the equations need, as numpy arrays."""

    def __init__(self, n_sites: int, params: BeliefParams):
        if n_sites < 1:
            raise BeliefError(f"a belief needs at least one site (got {n_sites})")
        self.params = params
        self.n_sites = n_sites
        n = n_sites
        self.mu = np.full(n, params.prior_mean, dtype=float)
        self.var = np.full(n, params.prior_variance, dtype=float)
        self.resolved = np.zeros(n, dtype=bool)
        # observations, kept per site as (y, tau): row i holds n_obs[i] entries
        self._obs_y = np.zeros((n, 8), dtype=float)
        self._obs_tau = np.zeros((n, 8), dtype=float)
        self.n_obs = np.zeros(n, dtype=int)
        self.last_y = np.full(n, np.nan)  # latest reading (Point-Estimate uses it)
        self.last_obs_round = np.zeros(n, dtype=int)
        self.gradient = np.zeros(n, dtype=float)
        # propagation anchors: variance right after the last observation (or boost),
        # mean right after the last observation or cleaning
        self.var_anchor = self.var.copy()
        self.var_anchor_round = np.zeros(n, dtype=int)
        self.mu_anchor = self.mu.copy()
        self.mu_anchor_round = np.zeros(n, dtype=int)

    # -- helpers -------------------------------------------------------------------------
    def _check_sites(self, sites: np.ndarray) -> None:
        if sites.size and (sites.min() < 0 or sites.max() >= self.n_sites):
            bad = sites[(sites < 0) | (sites >= self.n_sites)][0]
            raise BeliefError(f"reading for unknown site {bad} (sites are 0..{self.n_sites - 1})")

    def _append(self, site: int, y: float, tau: int) -> None:
        k = self.n_obs[site]
        if k == self._obs_y.shape[1]:
            self._obs_y = np.pad(self._obs_y, ((0, 0), (0, k)))
            self._obs_tau = np.pad(self._obs_tau, ((0, 0), (0, k)))
        self._obs_y[site, k] = y
        self._obs_tau[site, k] = tau
        self.n_obs[site] = k + 1

    def observations(self, site: int) -> list[tuple[float, int]]:
        """The site's observations as (y, tau) pairs, oldest first."""
        k = self.n_obs[site]
        return [(float(y), int(t)) for y, t in zip(self._obs_y[site, :k], self._obs_tau[site, :k])]

    @property
    def sigma(self) -> np.ndarray:
        return np.sqrt(self.var)

    # -- steps 5 and 6 -------------------------------------------------------------------
    def update(self, round_index: int, readings: Iterable[Reading]) -> np.ndarray:
        """Steps 5-6: Bayesian update of observed sites, propagation of the others.

        Returns the boolean mask of sites observed this round. Readings of
        resolved sites are ignored (they are excluded from sensing).
        """
        p = self.params
        readings = [r for r in readings if not self.resolved[self._site_of(r)]]
        for r in readings:
            if r.round != round_index:
                raise BeliefError(
                    f"reading of site {r.site} is from round {r.round}, not round {round_index}"
                )
        sites = np.array([r.site for r in readings], dtype=int)
        self._check_sites(sites)
        observed = np.zeros(self.n_sites, dtype=bool)
        if sites.size:
            observed[sites] = True
            had_obs = self.n_obs > 0
            prev_y = self.last_y.copy()
            prev_round = self.last_obs_round.copy()
            for r in readings:
                self._append(r.site, float(r.value), round_index)
                self.last_y[r.site] = float(r.value)
            idx = np.flatnonzero(observed)
            width = self.n_obs[idx].max()
            taus = self._obs_tau[idx, :width]
            ys = self._obs_y[idx, :width]
            valid = np.arange(width)[None, :] < self.n_obs[idx][:, None]
            w = np.where(valid, time_weights(round_index, taus, p.decay), 0.0)
            ybar = weighted_mean_observation(w, ys)
            n_eff = effective_sample_size(w)
            noise_var = p.noise_std**2
            var_prev, mu_prev = self.var[idx], self.mu[idx]
            var_post = posterior_variance(var_prev, n_eff, noise_var)
            mu_post = posterior_mean(var_post, mu_prev, var_prev, n_eff, ybar, noise_var)
            # gradient, once a site has two observations (from different rounds)
            grad_idx = idx[had_obs[idx] & (prev_round[idx] < round_index)]
            if grad_idx.size:
                dt = (round_index - prev_round[grad_idx]).astype(float)
                self.gradient[grad_idx] = smoothed_gradient(
                    self.last_y[grad_idx], prev_y[grad_idx], dt, self.gradient[grad_idx],
                    p.gradient_smoothing,
                )
            self.mu[idx], self.var[idx] = mu_post, var_post
            self.last_obs_round[idx] = round_index
            self.var_anchor[idx], self.var_anchor_round[idx] = var_post, round_index
            self.mu_anchor[idx], self.mu_anchor_round[idx] = mu_post, round_index
        self._propagate(round_index, ~observed & ~self.resolved)
        return observed

    def _site_of(self, reading: Reading) -> int:
        if not 0 <= reading.site < self.n_sites:
            raise BeliefError(
                f"reading for unknown site {reading.site} (sites are 0..{self.n_sites - 1})"
            )
        return reading.site

    def _propagate(self, round_index: int, mask: np.ndarray) -> None:
        p = self.params
        idx = np.flatnonzero(mask)
        if not idx.size:
            return
        dt_var = (round_index - self.var_anchor_round[idx]).astype(float)
        self.var[idx] = propagated_variance(
            self.var_anchor[idx], dt_var, p.variance_growth, p.max_variance
        )
        dt_mu = (round_index - self.mu_anchor_round[idx]).astype(float)
        self.mu[idx] = extrapolated_mean(self.mu_anchor[idx], self.gradient[idx], dt_mu)

    # -- steps 9 and 10 ------------------------------------------------------------------
    def apply_cleaning(self, round_index: int, reports: Iterable[CleanReport]) -> None:
        """Steps 9-10: a clean report resolves the site; otherwise ``mu <- max(mu - planned, 0)``.

        Several reports for one site in a round (several UGVs) add their planned
        loads; any clean report resolves it. A site whose mean reaches 0 while a
        UGV still reports hazard gets the residual boost.
        """
        p = self.params
        planned: dict[int, float] = {}
        clean: set[int] = set()
        for rep in reports:
            if not 0 <= rep.site < self.n_sites:
                raise BeliefError(
                    f"cleaning report for unknown site {rep.site} (sites are 0..{self.n_sites - 1})"
                )
            planned[rep.site] = planned.get(rep.site, 0.0) + float(rep.planned)
            if not rep.hazard_remains:
                clean.add(rep.site)
        for site in clean:
            self.resolve(site)
        rest = np.array(sorted(set(planned) - clean - set(np.flatnonzero(self.resolved))), int)
        if not rest.size:
            return
        loads = np.array([planned[s] for s in rest])
        self.mu[rest] = np.maximum(self.mu[rest] - loads, 0.0)
        if p.mean_anchor == "observation_or_cleaning":
            self.mu_anchor[rest], self.mu_anchor_round[rest] = self.mu[rest], round_index
        boost = rest[self.mu[rest] == 0.0]
        if boost.size:
            self.var[boost] = residual_boost(self.var[boost], p.residual_boost, p.max_variance)
            self.var_anchor[boost], self.var_anchor_round[boost] = self.var[boost], round_index

    def resolve(self, site: int) -> None:
        """A site reported clean: mu = 0, sigma^2 = 0, excluded from now on."""
        self.resolved[site] = True
        self.mu[site] = 0.0
        self.var[site] = 0.0
        self.mu_anchor[site] = 0.0
        self.var_anchor[site] = 0.0
        self.gradient[site] = 0.0

    def set_truth(self, hazard: np.ndarray) -> None:
        """The Oracle's belief: mu = true hazard, no uncertainty (unresolved sites)."""
        live = ~self.resolved
        self.mu[live] = np.asarray(hazard, dtype=float)[live]
        self.var[live] = 0.0
