"""The service's publisher (planner/service/publisher.py): each typed publish action goes to
its PlannerBus method, chosen by its type; a vehicle's state joins the mission's word with
its link's telemetry; a bus error is logged, never raised."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from planner.bus.errors import BusMessageError
from planner.mission.publish import (
    EventKind,
    PlanOutline,
    PublishBelief,
    PublishEvent,
    PublishLinkAlive,
    PublishLinkLost,
    PublishRound,
    PublishRoute,
    PublishVehicle,
    RoundPhase,
)
from planner.service.publisher import MissionPublisher, VehicleTelemetry


class FakeBus:
    """PlannerBus's publishing methods, recorded as (method, args, keywords)."""

    def __init__(self, fail: str = "") -> None:
        self.calls: list[tuple[str, tuple, dict]] = []
        self.fail = fail

    def _record(self, name: str, *args, **kw) -> None:
        if name == self.fail:
            raise BusMessageError(f"{name}: does not fit")
        self.calls.append((name, args, kw))

    def publish_round(self, *a, **kw): self._record("publish_round", *a, **kw)
    def publish_belief(self, *a, **kw): self._record("publish_belief", *a, **kw)
    def publish_route(self, *a, **kw): self._record("publish_route", *a, **kw)
    def publish_vehicle(self, *a, **kw): self._record("publish_vehicle", *a, **kw)
    def publish_event(self, *a, **kw): self._record("publish_event", *a, **kw)
    def publish_area(self, *a, **kw): self._record("publish_area", *a, **kw)
    def link_alive(self, *a, **kw): self._record("link_alive", *a, **kw)
    def link_lost(self, *a, **kw): self._record("link_lost", *a, **kw)


FLEET = {"uav1": VehicleTelemetry(4, "uav", "px4", 47.1, 8.2, 104.0),
         "ugv1": VehicleTelemetry(7, "ugv", "ardupilot")}


def _publisher(bus: FakeBus) -> MissionPublisher:
    return MissionPublisher(bus, lambda: FLEET)  # type: ignore[arg-type]


def test_each_action_goes_to_its_bus_method():
    bus = FakeBus()
    pub = _publisher(bus)
    pub.publish(PublishRound(2, RoundPhase.SENSING, total_rounds=9))
    pub.publish(PublishRound(2, "sensing", sensing=PlanOutline(12.5, True, ("uav1",))), 0.25)
    pub.publish(PublishBelief(2, (1.0, 2.0), (0.5, 0.0), (False, True)))
    pub.publish(PublishRoute("ugv1", 2, "cleaning", (3, 1), 1.75, (10.0, 5.0)))
    pub.publish(PublishRoute("uav1", 2, "sensing", (4,), 0.5, None))
    pub.publish(PublishEvent(EventKind.VEHICLE_LOST, "gone", "warning", "uav1", 2))
    pub.publish(PublishLinkAlive("uav1"))
    pub.publish(PublishLinkLost("uav1"))
    assert bus.calls == [
        ("publish_round", (2, "sensing"), {"total_rounds": 9, "sensing": None,
                                           "cleaning": None, "estimates": None}),
        ("publish_round", (2, "sensing"), {
            "total_rounds": None, "cleaning": None, "estimates": None,
            "sensing": {"objective": 12.5, "feasible": True, "vehicles": ["uav1"],
                        "solve_seconds": 0.25}}),
        ("publish_belief", (2, [1.0, 2.0], [0.5, 0.0], [False, True]), {}),
        ("publish_route", ("ugv1", 2, "cleaning", [3, 1], 1.75), {"loads": [10.0, 5.0],
                                                                      "path": None}),
        ("publish_route", ("uav1", 2, "sensing", [4], 0.5), {"loads": None, "path": None}),
        ("publish_event", ("vehicle_lost", "gone"), {"level": "warning", "vehicle": "uav1",
                                                     "round_index": 2}),
        ("link_alive", ("uav1",), {}),
        ("link_lost", ("uav1",), {}),
    ]
    # the words (phases, the event's kind) as plain strings, not the actions' enum members
    words = [bus.calls[0][1][1], bus.calls[1][1][1], bus.calls[3][1][2], bus.calls[5][1][0]]
    assert [type(w) for w in words] == [str] * 4


def test_a_vehicle_state_joins_the_missions_word_with_its_telemetry():
    """The mission's status, task, round and progress (reached at most total) with the
    link's sysid, kind, flavor, position and battery (clamped to 100); a vehicle the fleet
    does not have is not published; the state loop's publish uses the last word, or idle."""
    bus = FakeBus()
    pub = _publisher(bus)
    pub.publish(PublishVehicle("uav1", "active", "sensing round 1: 3 site(s)", 1, 5, 4))
    pub.publish(PublishVehicle("uav9", "active", "", 1, 0, 0))
    uav1 = {"sysid": 4, "kind": "uav", "status": "active", "flavor": "px4",
            "task": "sensing round 1: 3 site(s)", "round_index": 1, "reached": 4, "total": 4,
            "lat": 47.1, "lon": 8.2, "battery": 100.0, "pack": ""}
    assert bus.calls == [("publish_vehicle", ("uav1",), uav1)]
    bus.calls.clear()
    pub.publish_vehicles()
    assert bus.calls == [
        ("publish_vehicle", ("uav1",), uav1),
        ("publish_vehicle", ("ugv1",), {"sysid": 7, "kind": "ugv", "status": "idle",
                                        "flavor": "ardupilot", "task": "", "round_index": None,
                                        "reached": 0, "total": 0, "lat": None, "lon": None,
                                        "battery": None, "pack": ""})]


def test_the_area_goes_on_the_bus_once_asked():
    bus = FakeBus()
    positions = np.array([[0.5, -0.25], [1.0, 1.0]])
    _publisher(bus).publish_area(1.5, positions, (47.0, 8.0, 400.0))
    ((name, args, kw),) = bus.calls
    assert (name, args[0], kw) == ("publish_area", 1.5, {"home": (47.0, 8.0, 400.0),
                                                            "names": None, "ground": None})
    assert args[1] is positions


def test_a_bus_error_is_logged_not_raised_and_events_are_logged(caplog):
    """A message the bus refuses is a warning in the log (the mission goes on); every event
    is logged, a warning or an error at WARNING, with its round and vehicle."""
    bus = FakeBus(fail="publish_belief")
    pub = _publisher(bus)
    with caplog.at_level(logging.INFO, logger="planner.service.publisher"):
        pub.publish(PublishBelief(1, (1.0,), (0.0,), (False,)))
        pub.publish(PublishEvent("plan", "a plan", "info", None, 1))
        pub.publish(PublishEvent("vehicle_lost", "gone", "error", "ugv1", 3))
    lines = [(r.levelno, r.getMessage()) for r in caplog.records]
    assert lines == [(logging.WARNING, "bus publish_belief failed: publish_belief: does not fit"),
                     (logging.INFO, "round 1: a plan"),
                     (logging.WARNING, "round 3: ugv1: gone")]
    assert [c[0] for c in bus.calls] == ["publish_event", "publish_event"]


def test_without_a_bus_nothing_is_published():
    pub = MissionPublisher(None, lambda: FLEET)
    pub.publish(PublishLinkAlive("uav1"))
    pub.publish(PublishVehicle("uav1", "idle", "", None, 0, 0))
    pub.publish_vehicles()


@pytest.mark.asyncio
async def test_the_state_loop_publishes_every_period():
    import asyncio

    bus = FakeBus()
    pub = _publisher(bus)
    task = asyncio.get_running_loop().create_task(pub.state_loop(0.01))
    while len(bus.calls) < 4:
        await asyncio.sleep(0.01)
    task.cancel()
    assert {c[1][0] for c in bus.calls} == {"uav1", "ugv1"}
