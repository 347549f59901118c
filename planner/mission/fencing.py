"""The geofence's part of the mission: every vehicle given it before round 1, and a
breach ending a flight: :class:`Fencing`.

A part of :class:`planner.mission.machine.MissionRun`, with state of its own (which
vehicles hold the fence, which are still being given it), for a scenario on the team's
ground (``[area]``; without one it does nothing and the mission is as before):

* after discovery the machine is ``fencing``: every vehicle gets an
  :class:`~planner.mission.events.UploadFence` (the area, the no-go zones and the rally
  points, uploaded and verified by download); a failed one is tried again up to
  ``upload_attempts`` times; once every vehicle answered, round 1 begins with those that
  hold it (no vehicle is flown without its fence);
* after a restart (``Resumed``) every vehicle that answers is asked again with ``check``
  (download, and upload only what it no longer holds);
* a vehicle's :class:`~planner.mission.events.FenceBreach` ends its flight (its readings
  kept, as an aborted flight's), and the leg it was on is planned no more
  (:meth:`planner.core.RoundPlanner.ban_leg`).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from planner.mission.data import MissionConfig, MissionCounters, VehicleState
from planner.mission.events import FenceDone, UploadFence
from planner.mission.outbox import Outbox
from planner.mission.publish import EventKind

__all__ = ["NO_FENCE", "Fencing"]

#: the error of a mission whose fleet could not be given its geofence
NO_FENCE = "a UAV and a rover must hold the geofence: the uploads failed"


class Fencing:
    """Who holds the geofence (see the module docstring)."""

    def __init__(self, required: bool, config: MissionConfig,
                 vehicles: Mapping[str, VehicleState], counters: MissionCounters,
                 out: Outbox) -> None:
        self.required = required
        self.config = config
        self.vehicles = vehicles
        self.counters = counters
        self.out = out
        self.fenced: set[str] = set()
        self._attempts: dict[str, int] = {}  # vehicle -> attempts of the upload under way

    @property
    def waiting(self) -> bool:
        """Some vehicle's upload is still under way."""
        return bool(self._attempts)

    def allowed(self, vehicle: str) -> bool:
        """Whether ``vehicle`` may be flown: it holds the fence (or there is none)."""
        return not self.required or vehicle in self.fenced

    def begin(self, names: Iterable[str], check: bool = False) -> None:
        """Give (``check``: check and mend) every vehicle of ``names`` the fence (nothing
        without one)."""
        for name in names if self.required else ():
            self._attempts[name] = 1
            self.out.emit(UploadFence(name, check))

    def done(self, ev: FenceDone, round_index: int) -> None:
        """A vehicle's answer: it holds the fence, or it is tried again, or it is not flown."""
        attempts = self._attempts.get(ev.vehicle)
        if attempts is None:
            return  # not asked (an answer after the end, or a duplicate)
        self.counters.retries += ev.retries
        if ev.ok:
            del self._attempts[ev.vehicle]
            self.fenced.add(ev.vehicle)
            how = "given" if ev.uploaded else "still holds"
            self.out.event(round_index, EventKind.FENCE, f"{how} the geofence ({ev.fence_items} "
                           f"fence item(s)) and {ev.rally_items} rally point(s)",
                           vehicle=ev.vehicle)
            return
        v = self.vehicles.get(ev.vehicle)
        if v is not None and v.alive and attempts < self.config.upload_attempts:
            self._attempts[ev.vehicle] = attempts + 1
            self.counters.retries += 1
            self.out.emit(UploadFence(ev.vehicle, False))
            return
        del self._attempts[ev.vehicle]
        self.fenced.discard(ev.vehicle)
        self.counters.fence_failures += 1
        self.out.event(round_index, EventKind.FENCE, f"geofence upload failed after {attempts} "
                       f"attempt(s): {ev.error}; not flown without it"[:300], level="warning",
                       vehicle=ev.vehicle)

    def banned(self, round_index: int, vehicle: str, leg: tuple[int | None, int | None]) -> None:
        """Say that the leg (sites; None: the depot) a breach was on is planned no more."""
        ends = " to ".join("the depot" if s is None else f"site {s}" for s in leg)
        self.out.event(round_index, EventKind.FENCE_BREACH, f"the leg from {ends} is planned "
                       "no more", level="warning", vehicle=vehicle)

    def lost(self, vehicle: str) -> None:
        """A vehicle whose upload is under way is lost: its upload has failed."""
        if self._attempts.pop(vehicle, None) is not None:
            self.counters.fence_failures += 1
