"""The hazard dynamics (hazmodel/dynamics.py), by hand: growth, the spread's kernel and
term, one round."""

import numpy as np
import pytest

from hazmodel.dynamics import logistic_growth, next_hazard, spatial_spread, spread_kernel
from hazmodel.world_params import WorldParams


def test_logistic_growth_by_hand():
    """rho H (1 - H/K): 0.1 * 50 * (1 - 50/200) = 3.75."""
    assert logistic_growth(np.array([50.0]), np.array([0.1]), 200.0) == pytest.approx([3.75])


def test_spread_kernel_uses_metres_by_default():
    """Two sites 0.1 km apart: 1/(100 m + 1) in metres, 1/(0.1 + 1) in km; zero diagonal."""
    pos = np.array([[0.0, 0.0], [0.1, 0.0]])
    m = spread_kernel(pos, "m")
    km = spread_kernel(pos, "km")
    assert m[0, 1] == pytest.approx(1 / 101.0) and m[0, 0] == 0.0
    assert km[0, 1] == pytest.approx(1 / 1.1)


def test_next_hazard_by_hand():
    """H' = H + rho H (1 - H/K) + phi sum_j H_j/(d_ij + 1), with d in metres."""
    pos = np.array([[0.0, 0.0], [0.1, 0.0]])
    h = np.array([50.0, 20.0])
    rho = np.array([0.1, 0.0])
    k = spread_kernel(pos, "m")
    p = WorldParams()
    out = next_hazard(h, rho, spatial_spread(h, k, p.spread_coefficient), p.carrying_capacity)
    assert out[0] == pytest.approx(50 + 3.75 + 0.01 * 20 / 101)
    assert out[1] == pytest.approx(20 + 0.0 + 0.01 * 50 / 101)
    assert spatial_spread(h, k, 0.01) == pytest.approx([0.01 * 20 / 101, 0.01 * 50 / 101])


def test_next_hazard_clips_to_zero_and_carrying_capacity_over_particles():
    """Growth past K is clipped to K and a negative inflow stops at 0; a trailing particle
    axis broadcasts (each column moves as one site vector would)."""
    h = np.array([[199.0, 150.0], [1.0, 0.5]])
    rho = np.array([[5.0, 0.1], [0.0, 0.0]])
    out = next_hazard(h, rho, np.array([[0.0], [-2.0]]), 200.0)
    assert out.tolist() == [[200.0, 150.0 + 0.1 * 150 * 0.25], [0.0, 0.0]]
    col = next_hazard(h[:, 1], rho[:, 1], np.array([0.0, -2.0]), 200.0)
    assert np.array_equal(out[:, 1], col)
