"""The ground-truth world: clipping, resolution, cleaning, readings (docs/method.md); its
dynamics' equations are hazmodel's (tests/hazmodel/test_dynamics.py)."""

import numpy as np
import pytest

from hazmodel.world_params import WorldParams
from sitl_sim.world import HazardWorld, Layout, WorldError, draw_layout


def _world(hazard, positions=None, rho=None, **kw):
    hazard = np.asarray(hazard, float)
    n = len(hazard)
    if positions is None:
        positions = np.column_stack([np.arange(n) * 0.1, np.zeros(n)])
    if rho is None:
        rho = np.zeros(n)
    return HazardWorld(Layout(np.asarray(positions, float), hazard, np.asarray(rho, float)),
                       WorldParams(**kw), seed=7)


def test_dynamics_clip_to_carrying_capacity_and_resolved_sites_stay_zero():
    """Growth past K is clipped to K; a resolved site is not re-seeded by its neighbours."""
    w = _world([199.0, 0.5], positions=[[0, 0], [0.001, 0]], rho=[5.0, 0.0])
    w.clean(1, tank_left=100.0)  # 0.5 < h_safe: resolved at once
    assert w.resolved[1]
    for _ in range(5):
        w.evolve()
    assert w.hazard[0] == pytest.approx(200.0)
    assert w.hazard[1] == 0.0


def test_cleaning_removes_min_of_hazard_unit_and_tank():
    """A visit removes min(H, Q_unit, tank left) and reports whether H >= h_safe remains."""
    w = _world([60.0, 10.0, 40.0])
    a = w.clean(0, tank_left=100.0)
    assert a.removed == pytest.approx(25.0) and a.hazard_remains
    b = w.clean(1, tank_left=100.0)
    assert b.removed == pytest.approx(10.0) and not b.hazard_remains and w.resolved[1]
    c = w.clean(2, tank_left=5.0)
    assert c.removed == pytest.approx(5.0) and w.hazard[2] == pytest.approx(35.0)
    assert w.removed_total == pytest.approx(40.0)


def test_residue_below_safe_level_resolves_the_site():
    """Leaving 0.6 < h_safe = 1 behind counts as clean: the site is set to 0 for good."""
    w = _world([25.6])
    out = w.clean(0, tank_left=100.0)
    assert not out.hazard_remains and w.hazard[0] == 0.0 and w.all_safe()


def test_planned_removal_option():
    """removal='planned' (the other reading) removes only the planned load."""
    w = _world([60.0], removal="planned")
    assert w.clean(0, tank_left=100.0, planned=12.0).removed == pytest.approx(12.0)


def test_readings_are_clipped_at_zero_and_keyed_by_site_round_visit():
    """y = max(H + eps, 0); the same (site, round, visit) gives the same draw in any order."""
    w = _world([0.0, 50.0])
    assert all(w.sense(0, t) >= 0.0 for t in range(1, 200))
    assert any(w.sense(0, t) == 0.0 for t in range(1, 200))
    first = w.sense(1, 3, 0)
    _ = [w.sense(1, t) for t in range(10)]
    assert w.sense(1, 3, 0) == first
    assert w.sense(1, 3, 1) != first
    w2 = _world([0.0, 50.0])
    assert w2.sense(1, 3, 0) == first


def test_reading_noise_has_the_configured_spread():
    """Over 4000 draws the noise mean is ~0 and its std ~sigma_eps (5)."""
    w = _world([100.0])
    ys = np.array([w.sense(0, t) for t in range(4000)])
    assert abs(ys.mean() - 100.0) < 0.3
    assert abs(ys.std() - 5.0) < 0.25


def test_layout_is_seeded_and_shared_across_rho_max():
    """Same seed: same positions and initial hazards whatever rho_max; rates scale with it."""
    a = draw_layout(20, WorldParams(growth_rate_max=0.1), seed=3)
    b = draw_layout(20, WorldParams(growth_rate_max=0.05), seed=3)
    c = draw_layout(20, WorldParams(growth_rate_max=0.1), seed=4)
    assert np.array_equal(a.positions_km, b.positions_km)
    assert np.array_equal(a.initial_hazard, b.initial_hazard)
    assert np.allclose(a.growth_rate, 2 * b.growth_rate)
    assert not np.array_equal(a.positions_km, c.positions_km)
    assert np.all(np.abs(a.positions_km) <= 0.5) and np.all(a.initial_hazard <= 100)


def test_unknown_site_is_an_error():
    """Sensing or cleaning a site that does not exist raises WorldError."""
    w = _world([1.0])
    with pytest.raises(WorldError, match="site 3"):
        w.sense(3, 1)
    with pytest.raises(WorldError):
        w.clean(-1, 10.0)
