"""The live map's errors (:mod:`planner.web`): every one's ``str()`` is one line fit for a
person."""

from __future__ import annotations

from planner.errors import PlannerError

__all__ = ["WebError", "ControlRequestError"]


class WebError(PlannerError):
    """Base of the live map's errors."""


class ControlRequestError(WebError):
    """A control request from the page that is not one (unknown action, bad vehicle)."""
