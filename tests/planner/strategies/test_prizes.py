"""The model policy's cleaning rules (planner/strategies/prizes.py), by hand."""

import numpy as np
import pytest

from planner.routing.problems import CleaningCopy
from planner.strategies.prizes import (
    GivenCopiesProblem,
    arrival_owners,
    critical_sites,
    endgame_amounts,
    expected_copies,
    expected_removal,
    marginal_growth,
    orient_routes,
    robust_sigmas,
    sensing_value,
    site_copies,
    unit_prize,
    visit_outcome,
)


def test_marginal_growth_and_unit_prize():
    """g = rho (1 - 2H/K) + outflow; prize m (1 + h g); horizon 0 is the paper's mu."""
    m, rho = np.array([0.0, 100.0, 150.0]), np.array([0.1, 0.1, 0.1])
    g = marginal_growth(m, rho, 200.0, np.array([0.01, 0.01, 0.01]))
    assert g == pytest.approx([0.11, 0.01, -0.04])
    assert unit_prize(m, g, 0.0) == pytest.approx(m)
    assert unit_prize(m, g, 10.0) == pytest.approx([0.0, 110.0, 150.0])
    assert unit_prize(m, g, 10.0, power=0.0) == pytest.approx([2.1, 1.1, 1.0])


def test_endgame_amounts_and_critical_sites():
    assert endgame_amounts(np.array([0.0, 10.0]), np.array([0.1, 2.0]), 2.0, 1.0) == \
        pytest.approx([1.0, 14.0])
    # 120 + 20 + 20 = 160 over 200 per round: 0.8 rounds left; 120 / 50 = 2.4 rounds
    crit = critical_sites(np.array([120.0, 20.0, 20.0]), 50.0, 200.0, 1.0)
    assert crit.tolist() == [True, True, True]
    crit = critical_sites(np.array([120.0, 20.0, 20.0] + [100.0] * 10), 50.0, 200.0, 1.0)
    assert crit.tolist() == [False] * 13


def test_sensing_value_is_the_bucb_form():
    assert sensing_value(np.array([3.0]), np.array([2.0]), 20.0) == pytest.approx([43.0])


def test_site_copies_decreasing_loads_one_per_ugv_prize_per_unit():
    """60 over two UGVs: copies 25 and 25 (owned), worth 25 u each; 10: one shared copy."""
    copies = site_copies(np.array([60.0, 10.0, 0.0]), np.array([2.0, 3.0, 9.0]), 25.0, 2)
    assert [(c.site, c.k, c.demand, c.value, c.owner) for c in copies] == [
        (0, 1, 25.0, 50.0, 0), (0, 2, 25.0, 50.0, 1), (1, 1, 10.0, 30.0, None)]
    problem = GivenCopiesProblem(np.zeros((3, 2)) + 0.1, np.array([60.0, 10.0, 0.0]),
                                 ("a", "b"), 100.0, 25.0, given=tuple(copies))
    assert problem.copies == tuple(copies)


def test_expected_removal_counts_what_the_visit_finds_after_earlier_visits():
    """Particles 0, 10, 30, 60: the first visit (load 25) takes 0, 10, 25, 25 (mean 15);
    the second, after 25 removed, 0, 0, 5, 25 (mean 7.5)."""
    h = np.array([[0.0, 10.0, 30.0, 60.0]])
    assert expected_removal(h, 0.0, 25.0) == pytest.approx([15.0])
    assert expected_removal(h, 25.0, 25.0) == pytest.approx([7.5])


def test_expected_copies_price_the_expected_load_and_drop_empty_ones():
    """Each copy's load and prize become its expected removal (prize = unit value x load);
    a copy whose visit is expected to find nothing is dropped."""
    h = np.array([[20.0, 40.0], [0.0, 0.0]])
    copies = (CleaningCopy(0, 1, 25.0, 50.0, 0), CleaningCopy(0, 2, 15.0, 30.0, 1),
              CleaningCopy(1, 1, 5.0, 10.0, None))
    out = expected_copies(copies, h, np.array([2.0, 2.0]), 25.0)
    assert [(c.site, c.k, c.owner) for c in out] == [(0, 1, 0), (0, 2, 1)]
    assert [c.demand for c in out] == pytest.approx([22.5, 7.5])
    assert [c.value for c in out] == pytest.approx([45.0, 15.0])


def test_arrival_owners_give_copy_one_to_the_first_ugv_to_arrive():
    """Site 0 (copies owned by a, b) is reached by b first: b takes copy 1, a copy 2. A
    shared single copy and a site not reached by all its copies keep their owners."""
    from planner.core import CleaningVisit

    copies = (CleaningCopy(0, 1, 25.0, 50.0, 0), CleaningCopy(0, 2, 10.0, 20.0, 1),
              CleaningCopy(1, 1, 5.0, 10.0, None),
              CleaningCopy(2, 1, 25.0, 50.0, 1), CleaningCopy(2, 2, 5.0, 10.0, 0))
    visits = [CleaningVisit("b", 0, 10.0, 0.1), CleaningVisit("a", 1, 5.0, 0.2),
              CleaningVisit("a", 0, 25.0, 0.3), CleaningVisit("b", 2, 25.0, 0.4)]
    out = arrival_owners(copies, visits, ("a", "b"))
    assert [c.owner for c in out] == [1, 0, None, 1, 0]
    assert arrival_owners(copies, [], ("a", "b")) == copies


def test_visit_outcome_follows_the_arrival_order_and_the_tanks():
    """Site 0 holds 30, site 1 holds 20 (every particle), tanks of 40, Q_unit 25. With b
    first at site 0, b takes 25 there and has 15 left for site 1: 5 remain, nothing is
    clear, 45 removed. With a first, b takes the last 5 at site 0 and all of site 1."""
    from planner.core import CleaningVisit

    h = np.array([[30.0, 30.0], [20.0, 20.0]])
    b_first = [CleaningVisit("b", 0, 0.0, 1.0), CleaningVisit("a", 0, 0.0, 2.0),
               CleaningVisit("b", 1, 0.0, 3.0)]
    a_first = [b_first[1], b_first[0], b_first[2]]
    assert visit_outcome(h, b_first, 25.0, 40.0, 1.0) == pytest.approx((0.0, 45.0))
    assert visit_outcome(h, a_first, 25.0, 40.0, 1.0) == pytest.approx((1.0, 50.0))
    assert h[0, 0] == 30.0  # the belief itself is not touched


def test_orient_routes_tries_every_way_round_of_the_routes_that_share_a_site():
    """Routes a and b share site 1, c shares nothing: only a and b are flipped, all four
    ways are scored, the best is kept, and a tie keeps the plan as solved."""
    from planner.routing.problems import Plan, Route

    plan = Plan("cleaning", (Route("a", (0, 1), 2.0, (5.0, 25.0)),
                             Route("b", (1, 2), 2.0, (10.0, 5.0)),
                             Route("c", (3, 4), 2.0, (5.0, 5.0))), 0.0, True, 1)
    seen = []

    def score(routes):
        seen.append(tuple(r.sites for r in routes))
        return 1.0 if routes[1].sites == (2, 1) and routes[0].sites == (0, 1) else 0.0

    out = orient_routes(plan, score)
    assert [r.sites for r in out.routes] == [(0, 1), (2, 1), (3, 4)]
    assert out.routes[1].loads == (5.0, 10.0)  # the loads travel with their sites
    assert len(seen) == 4 and all(s[2] == (3, 4) for s in seen)
    assert orient_routes(plan, lambda routes: 0.0) is plan


def test_robust_sigmas_is_the_largest_z_that_fits():
    """m 10 + 20 with s 2 + 3 in a 40 tank: z = (40 - 30) / 5 = 2, capped at z_max; means
    that exceed the tanks give None."""
    m, s = np.array([10.0, 20.0]), np.array([2.0, 3.0])
    assert robust_sigmas(m, s, 40.0, 3.0) == pytest.approx(2.0)
    assert robust_sigmas(m, s, 40.0, 1.5) == pytest.approx(1.5)
    assert robust_sigmas(m, s, 25.0, 2.0) is None
