"""The planner's error hierarchy: every error the planner raises on purpose is a PlannerError.

The one exception is :class:`ScenarioError`, which lives with the scenario model in
:mod:`hazmodel.errors` (a ``hazmodel.errors.ModelError``, not a PlannerError) and is
re-exported here: ``planner.errors.ScenarioError is hazmodel.errors.ScenarioError``.
"""

from __future__ import annotations

from hazmodel.errors import ScenarioError

__all__ = ["PlannerError", "ScenarioError", "RoutingError", "BeliefError", "MissionError",
           "FlightError"]


class PlannerError(Exception):
    """Base class of every error raised on purpose by the planner package."""


class RoutingError(PlannerError):
    """A routing problem could not be built or solved (bad input to a VRPP)."""


class BeliefError(PlannerError):
    """Readings or reports that do not fit the belief state (unknown site, bad round)."""


class MissionError(PlannerError):
    """A mission that cannot be built, or an event that breaks the mission machine's
    contract (the shell's bug: the machine refuses it and nothing of it is carried out)."""


class FlightError(MissionError):
    """A flight asked to make a move its transition table does not have."""
