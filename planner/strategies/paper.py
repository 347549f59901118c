"""The paper's five strategies: they differ only in the sensing scores; all else is shared.

A strategy maps the current belief (and, for the Oracle, the truth) to a raw
score ``S_i`` per site. The planner (``planner/core.py``) then applies the shared
distance adjustment ``S~_i = S_i / (1 + kappa d_i)`` (:func:`distance_adjusted_score`)
and uses ``S~`` as the sensing VRPP's visit values. Resolved sites get score 0 (never
sensed again). Every other hook is :class:`planner.strategies.base.StrategyBase`'s
default: the paper's cleaning (prizes ``mu R``).

The baselines' scores are the paper's, in [0, 1]; ``score_scale`` multiplies
them (docs/method.md: at the paper's scale they sit below the travel cost of a far
site; x200 brings them to the BUCB range). Point-Estimate scores are the
latest reading divided by K (so at scale K they are the reading itself).
"""

from __future__ import annotations

import numpy as np

from planner.errors import PlannerError
from planner.strategies.base import ScoreContext, StrategyBase

__all__ = ["bucb_score", "distance_adjusted_score", "BUCB", "PointEstimate", "Random",
           "RoundRobin", "Oracle", "PAPER_STRATEGIES"]


def bucb_score(mu: np.ndarray, sigma: np.ndarray, beta: float) -> np.ndarray:
    """``S_i = mu_i + beta sigma_i`` (step 1)."""
    return mu + beta * sigma


def distance_adjusted_score(score: np.ndarray, depot_km: np.ndarray, kappa: float) -> np.ndarray:
    """``S~_i = S_i / (1 + kappa d_i)`` (step 2)."""
    return score / (1.0 + kappa * depot_km)


class BUCB(StrategyBase):
    """The paper's planner: ``S_i = mu_i + beta sigma_i`` from the belief."""

    name = "bucb"
    uses_truth = False

    def scores(self, ctx: ScoreContext) -> np.ndarray:
        b = ctx.belief
        return bucb_score(b.mu, b.sigma, ctx.beta)


class PointEstimate(StrategyBase):
    """The latest reading only; never-observed sites get the top score.

    With ``point_estimate_top="zero_reading"`` a site whose latest reading is
    0 counts as unvisited too (otherwise a clipped zero reading is final).
    """

    name = "point_estimate"
    uses_truth = False

    def scores(self, ctx: ScoreContext) -> np.ndarray:
        latest = ctx.belief.last_y
        top = np.isnan(latest)
        if ctx.point_estimate_top == "zero_reading":
            top |= latest <= 0.0
        score = np.where(top, 1.0, np.clip(latest / ctx.carrying_capacity, 0.0, 1.0))
        return ctx.score_scale * score


class Random(StrategyBase):
    """``U(0, 1)`` for every unresolved site, drawn from the round's own stream."""

    name = "random"
    uses_truth = False

    def scores(self, ctx: ScoreContext) -> np.ndarray:
        return ctx.score_scale * ctx.rng.uniform(0.0, 1.0, size=ctx.belief.n_sites)


class RoundRobin(StrategyBase):
    """Less-sensed sites first: ``1 - n_i / (n_max + 1)``, relative to the most-sensed site."""

    name = "round_robin"
    uses_truth = False

    def scores(self, ctx: ScoreContext) -> np.ndarray:
        counts = ctx.sensing_counts.astype(float)
        live = ~ctx.belief.resolved
        n_max = counts[live].max() if live.any() else 0.0
        return ctx.score_scale * (1.0 - counts / (n_max + 1.0))


class Oracle(StrategyBase):
    """The truth, with no noise and no uncertainty (a bound, not a policy)."""

    name = "oracle"
    uses_truth = True

    def scores(self, ctx: ScoreContext) -> np.ndarray:
        if ctx.truth is None:
            raise PlannerError("the oracle strategy needs the true hazards")
        return np.asarray(ctx.truth, dtype=float).copy()


#: the paper's five, in the paper's order
PAPER_STRATEGIES: tuple[type[StrategyBase], ...] = (BUCB, PointEstimate, Random, RoundRobin,
                                                    Oracle)
