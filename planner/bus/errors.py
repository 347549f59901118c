"""The bus's errors (:mod:`planner.bus`): every one's ``str()`` is one line fit for a person."""

from __future__ import annotations

from planner.errors import PlannerError

__all__ = ["BusError", "BusConfigError", "BusConnectError", "BusAuthError", "BusRefusedError",
           "BusMessageError", "BusClosedError"]


class BusError(PlannerError):
    """Base of the bus's errors; ``str()`` is one line fit for a person."""


class BusConfigError(BusError):
    """A bus configuration is invalid (bad mission name, endpoint, mode)."""


class BusConnectError(BusError):
    """A session could not be opened: nothing listens there, or the port is taken."""


class BusAuthError(BusConnectError):
    """Something listens at the endpoint but did not let this session in: a wrong user
    name or password, no credentials where the planner requires them, or TLS settings
    that do not match."""


class BusRefusedError(BusError):
    """A control request was not let through (access control: not an operator's
    credentials) although the mission's planner is alive."""


class BusMessageError(BusError):
    """A ``publish_*`` call was given content that does not fit its payload model."""


class BusClosedError(BusError):
    """The bus was used after ``close()``."""
