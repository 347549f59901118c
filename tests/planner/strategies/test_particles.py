"""The model policy's belief (planner/strategies/particles.py): its likelihoods, its
updates, and its dynamics (the world's)."""

from pathlib import Path

import numpy as np
import pytest

import sitl_sim.world
from hazmodel.dynamics import next_hazard, spatial_spread, spread_kernel
from hazmodel.scenario import load_scenario
from hazmodel.world_params import world_params
from planner.strategies.particles import ParticleBelief, reading_loglik, visit_removal
from sitl_sim.world import HazardWorld, Layout

ROOT = Path(__file__).resolve().parents[3]
MISSIONS = ROOT / "missions"


def test_the_particles_move_by_the_worlds_dynamics():
    """The particle model and the simulator's world run the same equations
    (hazmodel/dynamics.py): particles that all hold the world's hazards and growth rates
    are moved where the world moves (the spread from the particles' mean)."""
    rng = np.random.default_rng(0)
    sc = load_scenario(MISSIONS / "scenario1.toml")
    params = world_params(sc)
    pos = rng.uniform(-0.5, 0.5, (6, 2))
    h, rho = rng.uniform(0, 150, 6), rng.uniform(0, 0.1, 6)
    world = HazardWorld(Layout(pos, h, rho), params, seed=0)
    kernel = spread_kernel(pos, params.spread_distance_unit)
    pf = ParticleBelief(6, 1, 100.0, 0.1, kernel, params.spread_coefficient,
                        params.carrying_capacity, 5.0, rng)
    pf.h, pf.rho = h[:, None].copy(), rho[:, None].copy()
    world.evolve()
    pf.evolve()
    assert np.array_equal(pf.h[:, 0], world.hazard)
    # one copy of the equations: the world reads hazmodel's
    assert sitl_sim.world.spread_kernel is spread_kernel
    assert sitl_sim.world.next_hazard is next_hazard
    assert sitl_sim.world.spatial_spread is spatial_spread


def test_reading_loglik_gaussian_and_clipped_zero():
    """A positive reading: -z^2/2; a zero reading: log Phi(-H/s)."""
    h = np.array([10.0, 20.0])
    assert reading_loglik(h, 15.0, 5.0) == pytest.approx([-0.5, -0.5])
    assert np.exp(reading_loglik(np.array([0.0]), 0.0, 5.0)) == pytest.approx([0.5])
    assert np.exp(reading_loglik(np.array([5.0]), 0.0, 5.0)) == pytest.approx([0.158655], rel=1e-4)


def test_visit_removal_is_min_of_hazard_unit_and_tank():
    h = np.array([10.0, 40.0, 40.0])
    assert visit_removal(h, 25.0, 100.0) == pytest.approx([10, 25, 25])
    assert visit_removal(h, 25.0, 15.0) == pytest.approx([10, 15, 15])
    assert visit_removal(h, 25.0, -1.0) == pytest.approx([0, 0, 0])


def _pf(n=2, seed=0):
    return ParticleBelief(n, 400, 100.0, 0.1, np.zeros((n, n)), 0.0, 200.0, 5.0,
                          np.random.default_rng(seed))


def test_particles_concentrate_on_repeated_readings():
    pf = _pf()
    rng = np.random.default_rng(1)
    for _ in range(4):
        pf.observe(0, 40.0, rng)
    assert pf.mean[0] == pytest.approx(40.0, abs=3.0)
    assert pf.std[0] < 4.0
    assert pf.std[1] > 20.0  # the other site is still the prior U(0, 100)


def test_a_dirty_report_keeps_a_residue_and_a_clean_one_resolves():
    pf = _pf()
    rng = np.random.default_rng(2)
    for _ in range(3):
        pf.observe(0, 24.0, rng)
    pf.clean(0, 25.0, 100.0, remains=True, safe=1.0, rng=rng)
    assert pf.mean[0] >= 1.0 and (pf.h[0] >= 1.0).all()  # the residue the report says
    pf.clean(1, 25.0, 100.0, remains=False, safe=1.0, rng=rng)
    assert pf.resolved[1] and pf.mean[1] == 0.0
