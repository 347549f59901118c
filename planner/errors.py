"""The planner's error hierarchy: every error the planner raises on purpose is a PlannerError."""

from __future__ import annotations


class PlannerError(Exception):
    """Base class of every error raised on purpose by the planner package."""


class ScenarioError(PlannerError):
    """A scenario file is missing, unreadable or invalid.

    ``str(error)`` is one line naming the file, the field and the problem, fit to
    print to a person as it is.
    """


class RoutingError(PlannerError):
    """A routing problem could not be built or solved (bad input to a VRPP)."""


class BeliefError(PlannerError):
    """Readings or reports that do not fit the belief state (unknown site, bad round)."""
