"""The hazmodel error hierarchy: every error hazmodel raises on purpose is a ModelError."""

from __future__ import annotations

__all__ = ["AreaFileError", "ModelError", "ScenarioError", "SitesFileError"]


class ModelError(Exception):
    """Base class of every error raised on purpose by the hazmodel package."""


class ScenarioError(ModelError):
    """A scenario file is missing, unreadable or invalid.

    ``str(error)`` is one line naming the file, the field and the problem, fit to
    print to a person as it is.
    """


class SitesFileError(ScenarioError):
    """A scenario's sites file (``[sites] file``) is unreadable or holds a bad point: one
    line naming the file, the row or feature, and the problem."""


class AreaFileError(ScenarioError):
    """A scenario's operating area (``[area] plan``, a QGroundControl ``.plan``) is
    unreadable, malformed, or does not fit the sites: one line naming the file and the
    problem."""
