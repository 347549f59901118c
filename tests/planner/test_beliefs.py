"""The belief equations of docs/method.md (Algorithm 1, propagation, cleaning, boost) by hand."""

import math

import numpy as np
import pytest

from planner.beliefs import (
    BeliefParams,
    BeliefState,
    CleanReport,
    Reading,
    cleaning_load,
    cleaning_value,
    effective_sample_size,
    extrapolated_mean,
    posterior_mean,
    posterior_variance,
    propagated_variance,
    residual_boost,
    smoothed_gradient,
    time_weights,
    weighted_mean_observation,
)
from planner.errors import BeliefError


def test_time_weights_decay_exponentially_with_age():
    """w_k = exp(-lambda (t - tau_k)): ages 0, 1, 3 at lambda 0.5."""
    w = time_weights(5, np.array([5.0, 4.0, 2.0]), 0.5)
    assert w == pytest.approx([1.0, math.exp(-0.5), math.exp(-1.5)])


def test_weighted_mean_is_normalised():
    """ybar = sum w y / sum w, so equal readings give that reading whatever the weights."""
    w = np.array([[1.0, 0.5], [0.2, 0.2]])
    y = np.array([[10.0, 40.0], [7.0, 7.0]])
    assert weighted_mean_observation(w, y) == pytest.approx([20.0, 7.0])


def test_effective_sample_size():
    """N_eff = (sum w)^2 / sum w^2: 2 for two equal weights, (1+e)^2/(1+e^2) otherwise."""
    e = math.exp(-0.5)
    n = effective_sample_size(np.array([[1.0, 1.0], [1.0, e]]))
    assert n == pytest.approx([2.0, (1 + e) ** 2 / (1 + e**2)])


def test_posterior_variance_and_mean_by_hand():
    """One reading y=30 against the prior N(0, 100) with sigma_eps 5: var 20, mean 24."""
    var = posterior_variance(np.array([100.0]), np.array([1.0]), 25.0)
    assert var == pytest.approx([1 / (1 / 100 + 1 / 25)])
    assert var == pytest.approx([20.0])
    mu = posterior_mean(var, np.array([0.0]), np.array([100.0]), np.array([1.0]),
                        np.array([30.0]), 25.0)
    assert mu == pytest.approx([20.0 * (0 / 100 + 30 / 25)])
    assert mu == pytest.approx([24.0])


def test_propagated_variance_grows_linearly_and_is_capped():
    """sigma^2 = min((1 + gamma dt) sigma_last^2, sigma_max^2)."""
    v = propagated_variance(np.array([20.0, 20.0, 60.0]), np.array([1.0, 3.0, 2.0]), 0.5, 100.0)
    assert v == pytest.approx([30.0, 50.0, 100.0])


def test_smoothed_gradient_and_extrapolation():
    """g = alpha (y_new - y_prev)/dt + (1-alpha) g_prev; mu = max(anchor + g dt, 0)."""
    g = smoothed_gradient(np.array([30.0]), np.array([20.0]), np.array([2.0]),
                          np.array([1.0]), 0.3)
    assert g == pytest.approx([0.3 * 5.0 + 0.7 * 1.0])
    assert extrapolated_mean(np.array([10.0, 3.0]), np.array([2.2, -2.0]),
                             np.array([2.0, 2.0])) == pytest.approx([14.4, 0.0])


def test_cleaning_load_value_and_boost():
    """R = min(mu, Q_unit), pi = mu R, boost = min(var + zeta, var_max)."""
    mu = np.array([10.0, 60.0, -1.0])
    r = cleaning_load(mu, 25.0)
    assert r == pytest.approx([10.0, 25.0, 0.0])
    assert cleaning_value(mu, r) == pytest.approx([100.0, 1500.0, 0.0])
    assert residual_boost(np.array([3.0, 50.0]), 100.0, 100.0) == pytest.approx([100.0, 100.0])
    assert residual_boost(np.array([3.0]), 10.0, 100.0) == pytest.approx([13.0])


def _belief(n=3, **kw):
    return BeliefState(n, BeliefParams(**kw))


def test_first_update_matches_hand_computation_and_others_propagate():
    """Round 1: site 0 read 30 -> N(24, 20); unobserved sites keep mu 0, var capped at 100."""
    b = _belief()
    observed = b.update(1, [Reading(0, 30.0, 1)])
    assert observed.tolist() == [True, False, False]
    assert b.mu[0] == pytest.approx(24.0) and b.var[0] == pytest.approx(20.0)
    assert b.mu[1:] == pytest.approx([0.0, 0.0]) and b.var[1:] == pytest.approx([100.0, 100.0])


def test_second_update_reuses_all_observations_with_previous_posterior_as_prior():
    """The literal Algorithm 1: round 3 re-weights both readings and takes N(24, 30) as prior."""
    b = _belief()
    b.update(1, [Reading(0, 30.0, 1)])
    b.update(2, [])  # propagated: var = 1.5 * 20 = 30, mu stays 24 (one observation, g = 0)
    assert b.var[0] == pytest.approx(30.0) and b.mu[0] == pytest.approx(24.0)
    b.update(3, [Reading(0, 40.0, 3)])
    w = np.array([math.exp(-1.0), 1.0])  # ages 2 and 0 at lambda 0.5
    ybar = (w * [30.0, 40.0]).sum() / w.sum()
    n_eff = w.sum() ** 2 / (w**2).sum()
    var = 1 / (1 / 30.0 + n_eff / 25.0)
    mu = var * (24.0 / 30.0 + n_eff * ybar / 25.0)
    assert b.var[0] == pytest.approx(var) and b.mu[0] == pytest.approx(mu)
    # the gradient is now alpha (40 - 30) / 2 = 1.5; two rounds later mu = anchor + 2 g
    assert b.gradient[0] == pytest.approx(1.5)
    b.update(4, [])
    b.update(5, [])
    assert b.mu[0] == pytest.approx(mu + 1.5 * 2)
    assert b.var[0] == pytest.approx(min((1 + 0.5 * 2) * var, 100.0))  # from the anchor, not compounded


def test_cleaning_lowers_mean_and_reanchors_extrapolation():
    """Not clean: mu <- max(mu - planned, 0) and the propagation restarts from there."""
    b = _belief()
    b.update(1, [Reading(0, 30.0, 1)])
    b.update(2, [Reading(0, 40.0, 2)])
    g = b.gradient[0]
    assert g == pytest.approx(0.3 * 10.0)
    mu_after_obs = b.mu[0]
    b.apply_cleaning(2, [CleanReport(0, 25.0, True, 2)])
    assert b.mu[0] == pytest.approx(mu_after_obs - 25.0)
    b.update(3, [])
    assert b.mu[0] == pytest.approx(mu_after_obs - 25.0 + g * 1)


def test_observation_anchor_option_undoes_the_cleaning():
    """mean_anchor='observation' (the other reading): the next propagation forgets the clean."""
    b = _belief(mean_anchor="observation")
    b.update(1, [Reading(0, 30.0, 1)])
    b.apply_cleaning(1, [CleanReport(0, 20.0, True, 1)])
    assert b.mu[0] == pytest.approx(4.0)
    b.update(2, [])
    assert b.mu[0] == pytest.approx(24.0)


def test_residual_boost_when_mean_reaches_zero_but_hazard_remains():
    """mu 0 with a 'hazard remains' report: var <- min(var + zeta, var_max), kept next round."""
    b = _belief(residual_boost=10.0)
    b.update(1, [Reading(0, 30.0, 1)])  # N(24, 20)
    b.apply_cleaning(1, [CleanReport(0, 25.0, True, 1)])
    assert b.mu[0] == 0.0 and b.var[0] == pytest.approx(30.0)
    b.update(2, [])
    assert b.var[0] == pytest.approx(1.5 * 30.0)


def test_clean_report_resolves_site_and_sums_several_ugvs():
    """Any clean report resolves (mu = var = 0); otherwise planned loads of UGVs add up."""
    b = _belief()
    b.update(1, [Reading(0, 90.0, 1), Reading(1, 90.0, 1)])
    mu1 = b.mu[1]
    b.apply_cleaning(1, [CleanReport(0, 25.0, True, 1), CleanReport(0, 25.0, False, 1),
                         CleanReport(1, 25.0, True, 1), CleanReport(1, 25.0, True, 1)])
    assert b.resolved[0] and b.mu[0] == 0.0 and b.var[0] == 0.0
    assert not b.resolved[1] and b.mu[1] == pytest.approx(mu1 - 50.0)
    b.update(2, [Reading(0, 12.0, 2)])  # a reading of a resolved site is ignored
    assert b.mu[0] == 0.0 and b.n_obs[0] == 1


def test_bad_readings_raise_belief_errors():
    """Unknown sites and readings from another round are rejected with a precise error."""
    b = _belief()
    with pytest.raises(BeliefError, match="unknown site 7"):
        b.update(1, [Reading(7, 1.0, 1)])
    with pytest.raises(BeliefError, match="round 2, not round 1"):
        b.update(1, [Reading(0, 1.0, 2)])
    with pytest.raises(BeliefError, match="unknown site -1"):
        b.apply_cleaning(1, [CleanReport(-1, 1.0, True, 1)])


def test_update_is_vectorised_over_many_sites_and_many_observations():
    """Observation storage grows past its initial width and stays consistent per site."""
    b = _belief(n=4)
    for t in range(1, 21):
        b.update(t, [Reading(s, 10.0 + s, t) for s in range(4)])
    assert (b.n_obs == 20).all()
    assert b.observations(2)[-1] == (12.0, 20)
    assert np.all(np.abs(b.mu - (10.0 + np.arange(4))) < 0.5)
