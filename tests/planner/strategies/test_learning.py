"""The learning belief (planner/strategies/learning.py): its pieces, and that it learns a
world nobody described to it from noisy readings alone."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hazmodel.dynamics import next_hazard, spatial_spread, spread_kernel
from planner.strategies.learning import (
    LearningBelief,
    LearningParams,
    draw_range,
    log_noise_evidence,
    log_prior,
    noise_residuals,
    range_density,
    resample_rows,
    scale_grid,
)

MISSIONS = Path(__file__).resolve().parents[3] / "missions"
PAPER = {"initial_max": 100.0, "growth_rate_max": 0.1, "spread_coefficient": 0.01,
         "carrying_capacity": 200.0, "noise_std": 5.0}


def test_the_grid_is_symmetric_in_log_with_the_configured_value_its_centre():
    p = LearningParams()
    grid = scale_grid(p.grid_low, p.grid_high, p.grid_points)
    assert grid[p.grid_points // 2] == pytest.approx(1.0)
    assert np.allclose(np.log(grid), -np.log(grid[::-1]))
    lp = log_prior(grid, p.prior_sd_log)
    assert np.logaddexp.reduce(lp) == pytest.approx(0.0)
    assert int(np.argmax(lp)) == p.grid_points // 2


@pytest.mark.parametrize("upper", [0.1, 100.0, 300.0])
def test_a_soft_range_is_a_density_and_its_draws_follow_it(upper):
    x = np.linspace(0.0, 3.0 * upper, 30001)
    dens = range_density(x, np.array([upper]), 0.1)[0]
    assert np.trapezoid(dens, x) == pytest.approx(1.0, abs=2e-3)
    draws = draw_range(np.full(200_000, upper), 0.1, np.random.default_rng(1))
    assert draws.min() >= 0.0
    assert draws.mean() == pytest.approx(np.trapezoid(x * dens, x), rel=0.01)
    assert (draws > upper).mean() == pytest.approx(
        np.trapezoid(np.where(x > upper, dens, 0.0), x), abs=0.005)


def test_noise_residuals_cancel_a_straight_trend_and_skip_what_they_cannot_use():
    rounds, ys = [1, 2, 3, 4, 5], [20.0, 23.0, 26.0, 29.0, 32.0]
    res = noise_residuals(rounds, ys, span=4)
    assert [r for r, _ in res] == pytest.approx([0.0, 0.0])  # (1,2,3) and (3,4,5)
    assert [v for _, v in res] == pytest.approx([1.5, 1.5])  # 1 + 1/4 + 1/4
    assert noise_residuals([1, 2, 7], [20.0, 23.0, 26.0], span=4) == []  # too far apart
    assert noise_residuals([1, 2, 3], [0.0, 23.0, 26.0], span=4) == []  # a clipped reading
    assert noise_residuals([1, 2, 3], [8.0, 23.0, 26.0], span=4, floor=10.0) == []
    (r, v), = noise_residuals([1, 3, 4], [10.0, 30.0, 20.0], span=4)
    assert r == pytest.approx(30.0 - (10.0 / 3 + 2 * 20.0 / 3))
    assert v == pytest.approx(1 + 1 / 9 + 4 / 9)


def test_the_noise_evidence_peaks_at_the_noise_that_made_the_residuals():
    rng = np.random.default_rng(2)
    v = np.full(200, 1.5)
    residuals = list(zip(2.5 * np.sqrt(v) * rng.standard_normal(200), v))
    noises = 5.0 * scale_grid(1 / 3, 3.0, 15)
    best = noises[int(np.argmax(log_noise_evidence(residuals, noises)))]
    assert best == pytest.approx(2.5, rel=0.1)
    assert np.all(log_noise_evidence([], noises) == 0.0)


def test_resampling_keeps_the_only_particle_with_weight_and_all_of_equal_weights():
    rng = np.random.default_rng(3)
    log_w = np.full((4, 8), -np.inf)
    log_w[np.arange(4), [0, 3, 5, 7]] = 0.0
    log_w = np.where(np.isfinite(log_w), log_w, -700.0)
    assert (resample_rows(log_w, rng) == np.array([[0], [3], [5], [7]])).all()
    assert (resample_rows(np.zeros((3, 8)), rng) == np.arange(8)).all()


def _learned(world: dict[str, float], rounds: int, seed: int = 0, n: int = 60):
    """A belief configured at the paper's values fed a reading of every site each round of a
    world with ``world``'s values (the model's own dynamics): its estimates, round by round."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-0.5, 0.5, size=(n, 2))
    kernel = spread_kernel(pos, "m")
    h = rng.uniform(0.0, world["initial_max"], n)
    rho = rng.uniform(0.0, world["growth_rate_max"], n)
    pf = LearningBelief(n, 256, PAPER["initial_max"], PAPER["growth_rate_max"], kernel,
                        PAPER["spread_coefficient"], PAPER["carrying_capacity"],
                        PAPER["noise_std"], np.random.default_rng(seed + 100))
    out = []
    for t in range(1, rounds + 1):
        ys = np.maximum(h + world["noise_std"] * rng.standard_normal(n), 0.0)
        step = np.random.default_rng([seed, t])
        for site in range(n):
            pf.observe(site, float(ys[site]), step)
        pf.learn(t, [(s, float(ys[s])) for s in range(n)], step)
        out.append(pf.estimates(t))
        pf.evolve()
        inflow = spatial_spread(h, kernel, world["spread_coefficient"])
        h = next_hazard(h, rho, inflow, world["carrying_capacity"])
    return out


def test_it_learns_a_world_that_starts_higher_grows_faster_and_reads_less_noisy():
    """Configured at the paper's values; the world starts at up to 150, grows at up to 0.2
    and reads with a noise of 2.5. Within 8 rounds of readings of 60 sites each estimate has
    left the configured value for the world's, and says how sure it is."""
    world = dict(PAPER, initial_max=150.0, growth_rate_max=0.2, noise_std=2.5)
    est = _learned(world, 8)[-1]
    init, growth, noise = (est.get(k) for k in ("initial_max", "growth_rate_max", "noise_std"))
    assert init.prior == 100.0 and growth.prior == 0.1 and noise.prior == 5.0
    assert abs(init.mean - 150.0) <= max(3 * init.std, 0.08 * 150.0)
    assert init.std < 0.1 * 150.0
    assert abs(noise.mean - 2.5) <= max(3 * noise.std, 0.15 * 2.5)
    assert growth.mean > 0.15 and abs(growth.mean - 0.2) <= max(3 * growth.std, 0.04)


def test_where_the_world_is_the_configured_one_the_estimates_stay_there():
    est = _learned(PAPER, 8, seed=1)[-1]
    for name in ("initial_max", "growth_rate_max", "noise_std", "carrying_capacity",
                 "spread_coefficient"):
        e = est.get(name)
        assert e.prior == PAPER[name]
        assert abs(e.mean - e.prior) <= 3 * e.std + 0.1 * e.prior, name


def test_the_same_seeds_give_the_same_estimates():
    world = dict(PAPER, initial_max=50.0, noise_std=10.0)
    assert _learned(world, 4, seed=5) == _learned(world, 4, seed=5)


def test_best_learns_a_world_that_starts_higher_than_its_scenario_says():
    """A headless run of ``best`` on scenario 2 whose world ([truth]) starts at up to 150
    against the scenario's 100: each round's estimates are in the run's rounds, priors at
    the scenario's values; after the first round the initial hazards' range has left 100
    for more than 120, and at the end it is within 10% of the world's 150 (the range's soft
    edge puts it a little low), surer than after round 1; BUCB estimates nothing."""
    from hazmodel.scenario import load_scenario
    from planner.experiment.headless import run_episode

    sc = load_scenario(MISSIONS / "scenario2.toml").with_overrides(truth={"initial_max": 150.0})
    result = run_episode(sc, "best", 0)
    assert len(result.estimates) == len(result.rounds) and result.metrics.cleared
    first, last = result.estimates[0], result.estimates[-1]
    assert first["est_initial_max_prior"] == 100.0 and first["est_noise_std_prior"] == 5.0
    assert first["est_initial_max"] > 120.0
    assert abs(last["est_initial_max"] - 150.0) <= 0.10 * 150.0
    assert last["est_initial_max_sd"] < first["est_initial_max_sd"] < 15.0
    assert run_episode(sc, "bucb", 0).estimates == ()
