"""What one step of the mission machine asks for: :class:`Outbox`, the actions in order.

:class:`planner.mission.machine.MissionRun` and its phase's flights
(:class:`planner.mission.phase.PhaseFlights`) put their actions here;
:meth:`MissionRun.handle` takes them all once the event is handled (or drops them if it
was refused). The two bus messages every part says have a method each: a line on the events
topic and a vehicle's status.
"""

from __future__ import annotations

from typing import Any

from planner.bus.messages import EventLevel, VehicleStatus
from planner.mission.publish import EventKind, PublishEvent, PublishVehicle

__all__ = ["Outbox"]


class Outbox:
    """The actions of the step under way, in the order they were asked for."""

    def __init__(self) -> None:
        self._actions: list[Any] = []

    def emit(self, action: Any) -> None:
        self._actions.append(action)

    def take(self) -> list[Any]:
        """Every action so far (the outbox is then empty)."""
        out, self._actions = self._actions, []
        return out

    def event(self, round_index: int, kind: EventKind, message: str, *,
              level: EventLevel = "info", vehicle: str | None = None) -> None:
        """A line on the events topic (``round_index`` 0: before round 1, no round)."""
        self.emit(PublishEvent(kind, message[:500], level, vehicle, round_index or None))

    def status(self, round_index: int, vehicle: str, status: VehicleStatus, task: str, *,
               reached: int, total: int) -> None:
        """What the mission says of ``vehicle`` (its link's part is the publisher's)."""
        self.emit(PublishVehicle(vehicle, status, task, round_index or None, reached, total))
