"""Sensing strategies: each one's score by hand, and the shared distance adjustment."""

import numpy as np
import pytest

from planner.beliefs import BeliefParams, BeliefState, Reading
from planner.errors import PlannerError
from planner.strategies.base import ScoreContext
from planner.strategies.paper import PAPER_STRATEGIES, bucb_score, distance_adjusted_score
from planner.strategies.registry import STRATEGIES, make_strategy


def _ctx(belief, counts=None, truth=None, scale=1.0, seed=0):
    return ScoreContext(
        round=1, belief=belief,
        sensing_counts=np.zeros(belief.n_sites, int) if counts is None else np.asarray(counts),
        rng=np.random.default_rng(seed), beta=20.0, score_scale=scale, carrying_capacity=200.0,
        truth=truth,
    )


def test_bucb_and_distance_adjustment_by_hand():
    """S = mu + beta sigma; S~ = S / (1 + kappa d): (24 + 20*sqrt(20)) / (1 + 0.1 * 0.5)."""
    s = bucb_score(np.array([24.0]), np.sqrt([20.0]), 20.0)
    assert s == pytest.approx([24 + 20 * np.sqrt(20)])
    assert distance_adjusted_score(s, np.array([0.5]), 0.1) == pytest.approx(s / 1.05)


def test_bucb_strategy_scores_the_belief():
    """Unobserved sites score beta*sigma_0 = 200; an observed one mu + beta sigma."""
    b = BeliefState(2, BeliefParams())
    b.update(1, [Reading(0, 30.0, 1)])
    scores = make_strategy("bucb").scores(_ctx(b))
    assert scores == pytest.approx([24 + 20 * np.sqrt(20), 200.0])


def test_point_estimate_uses_latest_reading_and_puts_unseen_first():
    """Latest reading / K in [0,1], unseen sites 1; score_scale multiplies."""
    b = BeliefState(3, BeliefParams())
    b.update(1, [Reading(0, 50.0, 1), Reading(1, 300.0, 1)])
    b.update(2, [Reading(0, 20.0, 2)])
    pe = make_strategy("point_estimate")
    assert pe.scores(_ctx(b)) == pytest.approx([0.1, 1.0, 1.0])
    assert pe.scores(_ctx(b, scale=200.0)) == pytest.approx([20.0, 200.0, 200.0])


def test_point_estimate_zero_reading_option_treats_zero_readings_as_unseen():
    """point_estimate_top='zero_reading': a clipped 0 reading gets the top score again."""
    b = BeliefState(2, BeliefParams())
    b.update(1, [Reading(0, 0.0, 1), Reading(1, 40.0, 1)])
    pe = make_strategy("point_estimate")
    assert pe.scores(_ctx(b)) == pytest.approx([0.0, 0.2])
    ctx = ScoreContext(round=1, belief=b, sensing_counts=np.zeros(2, int),
                       rng=np.random.default_rng(0), beta=20.0, score_scale=1.0,
                       carrying_capacity=200.0, point_estimate_top="zero_reading")
    assert pe.scores(ctx) == pytest.approx([1.0, 0.2])


def test_round_robin_prefers_the_least_sensed_relative_to_the_most_sensed():
    """1 - n_i / (n_max + 1) with counts 0, 1, 3."""
    b = BeliefState(3, BeliefParams())
    rr = make_strategy("round_robin")
    assert rr.scores(_ctx(b, counts=[0, 1, 3])) == pytest.approx([1.0, 0.75, 0.25])


def test_random_is_uniform_in_unit_interval_and_seeded():
    """U(0,1) per site from the round's generator: same seed, same scores."""
    b = BeliefState(500, BeliefParams())
    r = make_strategy("random")
    a = r.scores(_ctx(b, seed=3))
    assert np.array_equal(a, r.scores(_ctx(b, seed=3)))
    assert 0.0 <= a.min() and a.max() < 1.0 and abs(a.mean() - 0.5) < 0.05


def test_oracle_scores_the_truth_and_needs_it():
    """The oracle's score is the true hazard; without the truth it refuses."""
    b = BeliefState(2, BeliefParams())
    o = make_strategy("oracle")
    assert o.uses_truth
    assert o.scores(_ctx(b, truth=np.array([3.0, 7.0]))) == pytest.approx([3.0, 7.0])
    with pytest.raises(PlannerError, match="true hazards"):
        o.scores(_ctx(b))


def test_strategy_registry_names_and_unknown_name():
    """The paper's five names and the model policy's two (planner/strategies/model.py) are
    what the command line offers; an unknown name lists the known ones."""
    paper = {"bucb", "point_estimate", "random", "round_robin", "oracle"}
    assert {cls.name for cls in PAPER_STRATEGIES} == paper
    assert set(STRATEGIES) == paper | {"best", "oracle_plus"}
    with pytest.raises(PlannerError, match="known: bucb"):
        make_strategy("greedy")
