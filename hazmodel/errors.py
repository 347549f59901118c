"""The hazmodel error hierarchy: every error hazmodel raises on purpose is a ModelError."""

from __future__ import annotations

__all__ = ["ModelError", "ScenarioError"]


class ModelError(Exception):
    """Base class of every error raised on purpose by the hazmodel package."""


class ScenarioError(ModelError):
    """A scenario file is missing, unreadable or invalid.

    ``str(error)`` is one line naming the file, the field and the problem, fit to
    print to a person as it is.
    """
