"""The pure round core: scores, visit order, seeds, and the four steps wired together."""

import numpy as np
import pytest

from hazmodel.scenario import parse_scenario
from planner.beliefs import CleanReport, Reading
from planner.core import RoundPlanner, solver_seed
from planner.errors import PlannerError
from planner.routing.problems import Plan, Route
from planner.strategies.registry import make_strategy

SCENARIO = parse_scenario('name = "core"\n[sites]\ncount = 4\n')
POSITIONS = np.array([[0.1, 0.0], [0.3, 0.0], [0.0, -0.2], [-0.4, 0.1]])


def _planner(strategy="bucb"):
    return RoundPlanner(POSITIONS, SCENARIO, make_strategy(strategy), seed=3)


def test_sensing_scores_are_distance_adjusted_and_zero_for_resolved_sites():
    """Round 1 BUCB: 200 / (1 + 0.1 d_i) everywhere, 0 once a site is resolved."""
    p = _planner()
    d = np.sqrt((POSITIONS**2).sum(axis=1))
    assert p.sensing_scores(1) == pytest.approx(200.0 / (1 + 0.1 * d))
    p.belief.resolve(2)
    assert p.sensing_scores(1)[2] == 0.0


def test_cleaning_visits_follow_arrival_distance_then_vehicle_order():
    """Visits are ordered by km along each route; equal distances keep vehicle order."""
    p = _planner()
    plan = Plan("cleaning", (
        Route("ugv1", (1, 0), 0.6, (25.0, 5.0)),
        Route("ugv2", (0, 2), 0.6, (10.0, 3.0)),
    ), 0.0, True)
    visits = p.cleaning_visits(plan)
    assert [(v.vehicle, v.site) for v in visits] == [
        ("ugv2", 0), ("ugv1", 1), ("ugv2", 2), ("ugv1", 0)]
    assert visits[0].arrival_km == pytest.approx(0.1)
    assert visits[-1].arrival_km == pytest.approx(0.5)


def test_cleaning_visits_count_the_dwell_at_each_earlier_site():
    """A rover dwells at every site it cleans (30 s at 2 m/s: 0.06 km of way), so a UGV
    that reaches a site by a shorter way but after one more stop arrives later."""
    from planner.core import cleaning_visit_order, dwell_km

    pos = np.array([[0.1, 0.0], [0.5, 0.0], [0.0, 0.53]])
    routes = [("a", (0, 1), (5.0, 25.0)), ("b", (1,), (25.0,))]
    plain = cleaning_visit_order(pos, routes)
    timed = cleaning_visit_order(pos, routes, 0.06)
    assert [(v.vehicle, v.site) for v in plain] == [("a", 0), ("a", 1), ("b", 1)]
    assert [(v.vehicle, v.site) for v in timed] == [("a", 0), ("b", 1), ("a", 1)]
    assert dwell_km(_planner().scenario) == pytest.approx(0.06)


def test_four_steps_update_the_belief_in_order():
    """Readings raise the sensed sites' means; a clean report resolves the site."""
    p = _planner()
    splan = p.sensing_plan(1)
    assert splan.feasible and splan.visited
    sensed = splan.visited
    observed = p.ingest_readings(1, [Reading(s, 60.0, 1) for s in sensed])
    assert observed[list(sensed)].all()
    assert (p.sensing_counts[list(sensed)] == 1).all()
    cplan = p.cleaning_plan(1)
    assert set(cplan.visited) <= set(sensed) and cplan.visited
    site = cplan.routes[0].sites[0] if cplan.routes[0].sites else cplan.routes[1].sites[0]
    p.ingest_reports(1, [CleanReport(site, 25.0, False, 1)])
    assert p.belief.resolved[site] and p.sensing_scores(2)[site] == 0.0


def test_a_negative_mean_is_nothing_to_clean():
    """Unclipped readings (``hazard.clip_readings = false``) can leave a site's mean below
    0: the cleaning VRPP gets 0 there (nothing to remove) instead of refusing the plan."""
    p = _planner()
    sensed = p.sensing_plan(1).visited
    p.ingest_readings(1, [Reading(s, -30.0, 1) for s in sensed])
    assert (p.belief.mu[list(sensed)] < 0).all()
    plan = p.cleaning_plan(1)
    assert plan.feasible and not set(plan.visited) & set(sensed)


def test_oracle_needs_truth_and_uses_it_for_cleaning():
    """The oracle's plans take the truth; without it the planner refuses."""
    p = _planner("oracle")
    with pytest.raises(PlannerError, match="needs the true hazards"):
        p.sensing_plan(1)
    truth = np.array([80.0, 0.0, 0.0, 0.0])
    plan = p.cleaning_plan(1, truth=truth)
    assert set(plan.visited) == {0}
    assert p.belief.mu[0] == 80.0 and p.belief.var[0] == 0.0


def test_solver_seed_is_a_fixed_function_of_run_round_and_phase():
    """Seeds differ by round and phase, and never depend on the process."""
    assert solver_seed(1, 2, 1) == solver_seed(1, 2, 1)
    assert len({solver_seed(1, r, ph) for r in range(1, 20) for ph in (1, 2)}) == 38
    assert 0 <= solver_seed(123, 4, 2) < 2**31
