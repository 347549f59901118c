"""The planner's error hierarchy: every error the planner raises on purpose is a PlannerError.

A bad scenario is the one exception: :class:`hazmodel.errors.ScenarioError` lives with the
scenario model (a ``hazmodel.errors.ModelError``, not a PlannerError).
"""

from __future__ import annotations

__all__ = ["PlannerError", "RoutingError", "BeliefError", "MissionError",
           "FlightError", "one_line"]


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


def one_line(text: object, limit: int = 400) -> str:
    """``text`` (an error, SQLite's check text) as one line of at most ``limit`` characters:
    what the planner's commands print when they refuse something."""
    line = "; ".join(part.strip() for part in str(text).splitlines() if part.strip())
    return line if len(line) <= limit else line[: limit - 3] + "..."
