"""The sitl_sim error hierarchy.

Everything sitl_sim raises on purpose derives from :class:`SimError`, which is
itself a :class:`sitl_sim.world.WorldError` (the world model's base class), so
``except WorldError`` catches the whole package. The pure machines
(:class:`~sitl_sim.vehicle.SimVehicle`, :class:`~sitl_sim.truth.WorldComponent`)
never raise out of ``receive``/``handle_timer``: bad input is counted and
logged. They raise only for programming errors (bad configuration).
"""

from __future__ import annotations

from sitl_sim.world import WorldError

__all__ = ["SimError", "SimConfigError", "ClockError", "SimStateError", "GcsLinkError"]


class SimError(WorldError):
    """Base class of every sitl_sim error except the world model's own."""


class SimConfigError(SimError, ValueError):
    """An invalid simulator, vehicle, link or fault configuration."""


class ClockError(SimError):
    """A sim clock was driven wrongly (time moving backwards, bad speedup)."""


class SimStateError(SimError):
    """The runtime was driven out of order (start twice, add after start, unknown sysid)."""


class GcsLinkError(SimError):
    """A ground station's socket (``--gcs``) could not be opened (a host that does not resolve)."""
