"""Sensing strategies: they differ only in the sensing scores; all else is shared.

A strategy maps the current belief (and, for the Oracle, the truth) to a raw
score ``S_i`` per site. The planner then applies the shared distance
adjustment ``S~_i = S_i / (1 + kappa d_i)`` and uses ``S~`` as the sensing
VRPP's visit values. Resolved sites get score 0 (never sensed again).

The baselines' scores are the paper's, in [0, 1]; ``score_scale`` multiplies
them (METHOD.md: at the paper's scale they sit below the travel cost of a far
site; x200 brings them to the BUCB range). Point-Estimate scores are the
latest reading divided by K (so at scale K they are the reading itself).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Protocol

import numpy as np

from planner.beliefs import BeliefState
from planner.errors import PlannerError


@dataclass(frozen=True)
class ScoreContext:
    """What a strategy may look at when scoring round ``round``."""

    round: int
    belief: BeliefState
    sensing_counts: np.ndarray  # times each site has been sensed so far
    rng: np.random.Generator  # keyed by (seed, round): for the Random strategy
    beta: float
    score_scale: float
    carrying_capacity: float
    truth: np.ndarray | None = None  # only the Oracle gets it
    point_estimate_top: str = "never_observed"  # or "zero_reading"


class SensingStrategy(Protocol):
    """One small interface: a name, whether it needs the truth, and scores."""

    name: ClassVar[str]
    uses_truth: ClassVar[bool]

    def scores(self, ctx: ScoreContext) -> np.ndarray:
        """Raw sensing score per site (before the distance adjustment)."""
        ...


def bucb_score(mu: np.ndarray, sigma: np.ndarray, beta: float) -> np.ndarray:
    """``S_i = mu_i + beta sigma_i`` (step 1)."""
    return mu + beta * sigma


def distance_adjusted_score(score: np.ndarray, depot_km: np.ndarray, kappa: float) -> np.ndarray:
    """``S~_i = S_i / (1 + kappa d_i)`` (step 2)."""
    return score / (1.0 + kappa * depot_km)


class BUCB:
    name: ClassVar[str] = "bucb"
    uses_truth: ClassVar[bool] = False

    def scores(self, ctx: ScoreContext) -> np.ndarray:
        b = ctx.belief
        return bucb_score(b.mu, b.sigma, ctx.beta)


class PointEstimate:
    """The latest reading only; never-observed sites get the top score.

    With ``point_estimate_top="zero_reading"`` a site whose latest reading is
    0 counts as unvisited too (otherwise a clipped zero reading is final).
    """

    name: ClassVar[str] = "point_estimate"
    uses_truth: ClassVar[bool] = False

    def scores(self, ctx: ScoreContext) -> np.ndarray:
        latest = ctx.belief.last_y
        top = np.isnan(latest)
        if ctx.point_estimate_top == "zero_reading":
            top |= latest <= 0.0
        score = np.where(top, 1.0, np.clip(latest / ctx.carrying_capacity, 0.0, 1.0))
        return ctx.score_scale * score


class Random:
    """``U(0, 1)`` for every unresolved site, drawn from the round's own stream."""

    name: ClassVar[str] = "random"
    uses_truth: ClassVar[bool] = False

    def scores(self, ctx: ScoreContext) -> np.ndarray:
        return ctx.score_scale * ctx.rng.uniform(0.0, 1.0, size=ctx.belief.n_sites)


class RoundRobin:
    """Less-sensed sites first: ``1 - n_i / (n_max + 1)``, relative to the most-sensed site."""

    name: ClassVar[str] = "round_robin"
    uses_truth: ClassVar[bool] = False

    def scores(self, ctx: ScoreContext) -> np.ndarray:
        counts = ctx.sensing_counts.astype(float)
        live = ~ctx.belief.resolved
        n_max = counts[live].max() if live.any() else 0.0
        return ctx.score_scale * (1.0 - counts / (n_max + 1.0))


class Oracle:
    """The truth, with no noise and no uncertainty (a bound, not a policy)."""

    name: ClassVar[str] = "oracle"
    uses_truth: ClassVar[bool] = True

    def scores(self, ctx: ScoreContext) -> np.ndarray:
        if ctx.truth is None:
            raise PlannerError("the oracle strategy needs the true hazards")
        return np.asarray(ctx.truth, dtype=float).copy()


STRATEGIES: dict[str, type] = {
    cls.name: cls for cls in (BUCB, PointEstimate, Random, RoundRobin, Oracle)
}

# the model-based policy beyond the paper and its bound (planner/policy.py)
from planner.strategies.model import POLICIES  # noqa: E402

STRATEGIES.update(POLICIES)


def make_strategy(name: str) -> SensingStrategy:
    """The strategy called ``name`` (one of :data:`STRATEGIES`)."""
    try:
        return STRATEGIES[name]()
    except KeyError:
        known = ", ".join(STRATEGIES)
        raise PlannerError(f"unknown strategy {name!r} (known: {known})") from None
