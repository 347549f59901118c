"""Faults injected into a running fleet now: what :meth:`FleetHarness.inject` does.

:class:`FaultInjector` works on the fleet's own thread (the harness calls it there), on
the runtime's vehicles, at the sim clock's ``now``; durations are sim seconds, and a
timed fault ends on the sim clock.

* ``"kill"``: the vehicle dies (power loss): silent for good, frozen where it is.
* ``"battery"``: its battery fails (below the failsafe level: the failsafe takes it home).
* ``"link_loss"``: ``loss=1.0``: its radio is cut, both ways (it flies on, hearing and
  sending nothing: :meth:`~sitl_sim.vehicle.SimVehicle.cut_radio`); ``0 <= loss < 1``:
  each datagram is dropped with that probability, both ways (seeded
  :class:`~sitl_sim.config.LinkFaults`); ``duration_s=None``: for good.
* ``"latency"``: ``latency_s`` plus a uniform ``jitter_s`` (real seconds) on every
  datagram, both ways; ``duration_s=None``.
* ``"gps_loss"``: no position fix (a copter in the air lands, a rover holds; see
  :mod:`sitl_sim.autopilot`); ``duration_s=None``.

An injection replaces the previous one of its kind (``loss=0``, ``latency_s=0``: a clean
link again); a timed one ends unless another changed the link meanwhile.
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Callable, Mapping
from typing import Any

from sitl_sim.clock import SimClock, TimerHandle
from sitl_sim.config import LinkFaults
from sitl_sim.errors import SimConfigError
from sitl_sim.runtime import SimRuntime
from sitl_sim.vehicle import SimVehicle

__all__ = ["FAULTS", "FaultInjector", "check_fault"]


class FaultInjector:
    """The faults of one running fleet (see the module docstring).

    ``link_faults``: each vehicle's link faults now (sysid -> LinkFaults), kept up to
    date here so that a timed fault can restore what was before.
    """

    def __init__(self, runtime: SimRuntime, vehicles: Mapping[int, SimVehicle],
                 clock: SimClock, link_faults: dict[int, LinkFaults]) -> None:
        self.runtime = runtime
        self.vehicles = vehicles
        self.clock = clock
        self.link_faults = link_faults
        self._timers: list[TimerHandle] = []

    def apply(self, fault: str, sysid: int, **params: Any) -> None:
        """Do ``fault`` (one of :data:`FAULTS`) to vehicle ``sysid`` now."""
        check_fault(fault, **params)
        _HANDLERS[fault](self, sysid, **params)

    def cancel(self) -> None:
        """Forget the timed faults' ends (the fleet stops)."""
        for handle in self._timers:
            handle.cancel()
        self._timers.clear()

    # ---------------------------------------------------------------- faults
    def kill(self, sysid: int) -> None:
        self.vehicles[sysid].kill(self.clock.now())
        self.runtime.poke(sysid)

    def battery(self, sysid: int) -> None:
        self.vehicles[sysid].fail_battery(self.clock.now())
        self.runtime.poke(sysid)

    def link_loss(self, sysid: int, loss: float = 1.0, *,
                  duration_s: float | None = None) -> None:
        if not 0.0 <= loss <= 1.0:
            raise SimConfigError(f"loss must be in [0, 1], got {loss!r}")
        _check_duration(duration_s)
        vehicle = self.vehicles[sysid]
        vehicle.cut_radio(self.clock.now(), loss == 1.0)
        partial = loss if loss < 1.0 else 0.0
        old = self.link_faults.get(sysid, LinkFaults())
        self._set_link(sysid, dataclasses.replace(old, loss_to_vehicle=partial,
                                                  loss_from_vehicle=partial),
                       duration_s, lambda: vehicle.cut_radio(self.clock.now(), False))

    def latency(self, sysid: int, latency_s: float = 0.0, *, jitter_s: float = 0.0,
                duration_s: float | None = None) -> None:
        old = self.link_faults.get(sysid, LinkFaults())
        self._set_link(sysid, dataclasses.replace(old, latency_s=latency_s, jitter_s=jitter_s),
                       duration_s)

    def gps_loss(self, sysid: int, *, duration_s: float | None = None) -> None:
        _check_duration(duration_s)
        vehicle = self.vehicles[sysid]
        vehicle.lose_gps(self.clock.now())
        self.runtime.poke(sysid)

        def regain() -> None:
            vehicle.regain_gps(self.clock.now())
            self.runtime.poke(sysid)
        self._after(duration_s, regain)

    # ---------------------------------------------------------------- helpers
    def _set_link(self, sysid: int, faults: LinkFaults, duration_s: float | None,
                  also: Callable[[], None] | None = None) -> None:
        """The vehicle's link faults from now (for ``duration_s``, then back as they were,
        with ``also()``)."""
        _check_duration(duration_s)
        before = self.link_faults.get(sysid, LinkFaults())
        self.link_faults[sysid] = faults
        self.runtime.set_faults(sysid, faults)
        self.runtime.poke(sysid)

        def restore() -> None:
            if self.link_faults.get(sysid) is faults:  # not replaced by a later injection
                self.link_faults[sysid] = before
                self.runtime.set_faults(sysid, before)
                if also is not None:
                    also()
                self.runtime.poke(sysid)
        self._after(duration_s, restore)

    def _after(self, duration_s: float | None, callback: Callable[[], None]) -> None:
        if duration_s is not None:
            self._timers.append(self.clock.call_at(self.clock.now() + float(duration_s),
                                                   callback))


_HANDLERS: dict[str, Callable[..., None]] = {
    "battery": FaultInjector.battery, "gps_loss": FaultInjector.gps_loss,
    "kill": FaultInjector.kill, "latency": FaultInjector.latency,
    "link_loss": FaultInjector.link_loss,
}
#: What :meth:`FaultInjector.apply` (and ``FleetHarness.inject``) can do to a vehicle now.
FAULTS = tuple(sorted(_HANDLERS))


def check_fault(fault: str, **params: Any) -> None:
    """A :class:`~sitl_sim.errors.SimConfigError` for an unknown fault, a TypeError for a
    parameter it does not take (before anything is done)."""
    handler = _HANDLERS.get(fault)
    if handler is None:
        raise SimConfigError(f"unknown fault {fault!r} (use {', '.join(FAULTS)})")
    inspect.signature(handler).bind(None, 0, **params)


def _check_duration(duration_s: float | None) -> None:
    if duration_s is not None and not duration_s > 0:
        raise SimConfigError(f"duration_s must be positive sim seconds, got {duration_s!r}")
