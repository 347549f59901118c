"""The strategy seam: what :class:`planner.core.RoundPlanner` calls, and what it hands over.

A strategy is called at five points of a mission, always in this order and only by
the planner (``planner/core.py``):

1. :meth:`Strategy.bind`, once, when the planner is built: a :class:`PlannerView`;
2. :meth:`Strategy.scores`, each round's sensing scores from a :class:`ScoreContext`;
3. :meth:`Strategy.observe_readings`, after the round's readings reached the belief;
4. :meth:`Strategy.cleaning_plan`, the round's cleaning plan, or None for the
   planner's own (the paper's prizes ``mu R``);
5. :meth:`Strategy.observe_reports`, with the UGVs' reports, before the belief takes them;
6. :meth:`Strategy.world_estimates`, after them: what a learning policy now believes of
   the world's parameters (:mod:`planner.strategies.estimates`), or None.

The paper's strategies (:mod:`planner.strategies.paper`) only score; they take the
other hooks' defaults from :class:`StrategyBase`. The model policy
(:mod:`planner.strategies.model`) uses every hook. A strategy whose ``uses_truth``
is true is handed the true hazards (the Oracle and ``oracle_plus``: bounds, for the
simulator only).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from hazmodel.scenario import Scenario
from planner.beliefs import BeliefState, CleanReport, Reading
from planner.strategies.estimates import WorldEstimates

if TYPE_CHECKING:
    from planner.core import CleaningVisit
    from planner.routing.problems import Plan
    from planner.routing.starts import Seeded
    from planner.routing.travel import Travel

__all__ = ["ScoreContext", "PlannerView", "Strategy", "StrategyBase", "read_only"]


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
    truth: np.ndarray | None = None  # only a strategy that uses_truth gets it
    point_estimate_top: str = "never_observed"  # or "zero_reading"


def read_only(array: np.ndarray) -> np.ndarray:
    """A view of ``array`` that cannot be written through (the array itself stays
    writable, and the view shows its changes)."""
    view = array.view()
    view.flags.writeable = False
    return view


@dataclass(frozen=True)
class PlannerView:
    """What a strategy may read of the planner that calls it, handed over once by
    :meth:`Strategy.bind` and live for the whole mission: the arrays are the planner's
    own, read-only (``sensing_counts`` counts on as sites are sensed); ``belief`` is the
    paper's belief, which the planner updates: read it, never write it."""

    scenario: Scenario
    positions_km: np.ndarray  # (n, 2), the depot at the origin
    seed: int  # the run seed: key every random stream by it
    uavs: tuple[str, ...]
    ugvs: tuple[str, ...]
    belief: BeliefState
    sensing_counts: np.ndarray
    #: a cleaning plan's visits in the order vehicles of equal speed reach them
    #: (:func:`planner.core.cleaning_visit_order`)
    cleaning_visits: Callable[[Plan], list[CleaningVisit]]
    #: the solver settings of a round's sensing (1) or cleaning (2) solve
    #: (:meth:`planner.core.RoundPlanner.solve_settings`)
    solve_settings: Callable[[int, int], Seeded]
    #: the mission's travel around no-go zones now (None: straight legs; a breach's leg
    #: banned makes a new one: :meth:`planner.core.RoundPlanner.ban_leg`)
    travel: Callable[[], Travel | None] = lambda: None

    @property
    def n_sites(self) -> int:
        return len(self.positions_km)


@runtime_checkable
class Strategy(Protocol):
    """Every hook the planner calls (see the module docstring for when)."""

    name: str
    uses_truth: bool

    def bind(self, planner: PlannerView) -> None:
        """Once, when the planner is built."""
        ...

    def scores(self, ctx: ScoreContext) -> np.ndarray:
        """Raw sensing score per site (before the distance adjustment)."""
        ...

    def observe_readings(self, round_index: int, readings: Sequence[Reading]) -> None:
        """The round's readings, after the paper's belief took them."""
        ...

    def cleaning_plan(self, round_index: int, vehicles: Sequence[str]) -> Plan | None:
        """The round's cleaning plan for ``vehicles`` (at least one), or None: the
        planner's own (prizes ``mu R`` from the paper's belief)."""
        ...

    def observe_reports(self, round_index: int, reports: Sequence[CleanReport]) -> None:
        """The round's cleaning reports, before the paper's belief takes them."""
        ...

    def world_estimates(self) -> WorldEstimates | None:
        """The world's parameters as the strategy now estimates them (after the last
        round's reports), or None for a strategy that learns none."""
        ...


class StrategyBase:
    """The defaults of every hook but :meth:`scores`: bind nothing, observe nothing,
    clean with the planner's own plan. ``name`` and ``uses_truth`` are set by each
    subclass."""

    name: str = ""
    uses_truth: bool = False

    def bind(self, planner: PlannerView) -> None:
        return None

    def scores(self, ctx: ScoreContext) -> np.ndarray:
        raise NotImplementedError

    def observe_readings(self, round_index: int, readings: Sequence[Reading]) -> None:
        return None

    def cleaning_plan(self, round_index: int, vehicles: Sequence[str]) -> Plan | None:
        return None

    def observe_reports(self, round_index: int, reports: Sequence[CleanReport]) -> None:
        return None

    def world_estimates(self) -> WorldEstimates | None:
        return None
