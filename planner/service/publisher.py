"""The mission's typed publish actions on the Zenoh bus: :class:`MissionPublisher`.

The mission machine says what the bus should show with one dataclass per message
(:mod:`planner.mission.publish`); the service hands each to :meth:`MissionPublisher.publish`,
which puts it on its key through :class:`planner.bus.planner_side.PlannerBus`, chosen by the
action's type. A vehicle's state joins what the mission says of it (its last
:class:`~planner.mission.publish.PublishVehicle`) with what its link says now
(:class:`VehicleTelemetry`: sysid, kind, flavor, position, battery), and is published again
every ``period_s`` by :meth:`MissionPublisher.state_loop`. A bus error is logged, never
raised: the mission does not stop for its monitors. Without a bus only the events are
logged.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.bus.errors import BusError
from planner.bus.messages import VehicleKind
from planner.bus.planner_side import PlannerBus
from planner.mission.publish import (
    Publication,
    PublishBelief,
    PublishEvent,
    PublishLinkAlive,
    PublishLinkLost,
    PublishRound,
    PublishRoute,
    PublishVehicle,
)

log = logging.getLogger(__name__)

__all__ = ["VehicleTelemetry", "MissionPublisher"]


@dataclass(frozen=True)
class VehicleTelemetry:
    """What a vehicle's link says of it, for its state on the bus."""

    sysid: int
    kind: VehicleKind
    flavor: str
    lat: float | None = None
    lon: float | None = None
    battery_pct: float | None = None  # as the vehicle says it (clamped to 0..100 when shown)
    pack: str = ""  # the pack's state in a few words (swapping, failsafe, time left)


class MissionPublisher:
    """Puts the machine's publish actions on ``bus`` (None: no bus, events only logged).

    ``fleet()`` gives every vehicle of the mission with its telemetry now; a vehicle's
    state is published only for the vehicles it names.
    """

    def __init__(self, bus: PlannerBus | None,
                 fleet: Callable[[], Mapping[str, VehicleTelemetry]]) -> None:
        self.bus = bus
        self._fleet = fleet
        self._said: dict[str, PublishVehicle] = {}  # the mission's last word on each vehicle
        self._by_type: dict[type[Publication], Callable[[Any, float], None]] = {
            PublishRound: self._round, PublishBelief: self._belief, PublishRoute: self._route,
            PublishVehicle: self._vehicle, PublishEvent: self._event,
            PublishLinkAlive: self._link_alive, PublishLinkLost: self._link_lost,
        }

    def publish(self, action: Publication, solve_s: float = 0.0) -> None:
        """Put ``action`` on the bus; ``solve_s``: the seconds of the machine's step that
        made it (a plan's solve time, shown with the plan's outline)."""
        self._by_type[type(action)](action, solve_s)

    def publish_area(self, half_width_km: float, positions_km: np.ndarray,
                     home: tuple[float, float, float], names: Sequence[str] | None = None,
                     ground: Mapping[str, Any] | None = None) -> None:
        """The operating area (once, before round 1): the maps place the sites with it
        (hazmodel.projection); ``names`` the sites' (from the team's file), ``ground`` the
        area's outline, its no-go zones and rally points (``Ground.outlines``)."""
        self._send("publish_area", lambda bus: bus.publish_area(
            half_width_km, positions_km, home=home, names=names, ground=ground))

    def publish_vehicles(self) -> None:
        """Every vehicle's state, with its telemetry now."""
        for name, telemetry in self._fleet().items():
            self._publish_vehicle(name, telemetry)

    async def state_loop(self, period_s: float) -> None:
        """:meth:`publish_vehicles` every ``period_s`` (until cancelled)."""
        while True:
            await asyncio.sleep(period_s)
            self.publish_vehicles()

    # ---------------------------------------------------------------- one per message

    def _send(self, what: str, put: Callable[[PlannerBus], object]) -> None:
        if self.bus is None:
            return
        try:
            put(self.bus)
        except BusError as error:
            log.warning("bus %s failed: %s", what, error)

    def _round(self, a: PublishRound, solve_s: float) -> None:
        sensing, cleaning = (None if o is None else {
            "objective": o.objective, "feasible": o.feasible, "vehicles": list(o.vehicles),
            "solve_seconds": solve_s} for o in (a.sensing, a.cleaning))
        # the bus takes finite numbers only: a parameter not yet estimated (an infinite
        # deviation) is left out rather than the round's message lost
        estimates = None if a.estimates is None else {"round": a.round, "parameters": [
            {"name": name, **e} for name, e in a.estimates.items()
            if all(math.isfinite(v) for v in e.values()) and e["std"] >= 0]}
        self._send("publish_round", lambda bus: bus.publish_round(
            a.round, a.phase.value, total_rounds=a.total_rounds, sensing=sensing,
            cleaning=cleaning, estimates=estimates))

    def _belief(self, a: PublishBelief, _solve_s: float) -> None:
        self._send("publish_belief", lambda bus: bus.publish_belief(
            a.round, list(a.mu), list(a.sigma), list(a.resolved)))

    def _route(self, a: PublishRoute, _solve_s: float) -> None:
        self._send("publish_route", lambda bus: bus.publish_route(
            a.vehicle, a.round, a.phase.value, list(a.sites), a.distance_km,
            loads=None if a.loads is None else list(a.loads), path=a.path))

    def _vehicle(self, a: PublishVehicle, _solve_s: float) -> None:
        telemetry = self._fleet().get(a.vehicle)
        if telemetry is not None:
            self._said[a.vehicle] = a
            self._publish_vehicle(a.vehicle, telemetry)

    def _publish_vehicle(self, name: str, t: VehicleTelemetry) -> None:
        said = self._said.get(name) or PublishVehicle(name, "idle", "", None, 0, 0)
        battery = None if t.battery_pct is None else float(min(100, max(0, t.battery_pct)))
        self._send("publish_vehicle", lambda bus: bus.publish_vehicle(
            name, sysid=t.sysid, kind=t.kind, status=said.status, flavor=t.flavor,
            task=said.task, round_index=said.round, reached=min(said.reached, said.total),
            total=said.total, lat=t.lat, lon=t.lon, battery=battery, pack=t.pack))

    def _event(self, a: PublishEvent, _solve_s: float) -> None:
        log.log(logging.WARNING if a.level in ("warning", "error") else logging.INFO,
                "round %s: %s%s", a.round, f"{a.vehicle}: " if a.vehicle else "", a.message)
        self._send("publish_event", lambda bus: bus.publish_event(
            a.kind.value, a.message, level=a.level, vehicle=a.vehicle, round_index=a.round))

    def _link_alive(self, a: PublishLinkAlive, _solve_s: float) -> None:
        self._send("link_alive", lambda bus: bus.link_alive(a.vehicle))

    def _link_lost(self, a: PublishLinkLost, _solve_s: float) -> None:
        self._send("link_lost", lambda bus: bus.link_lost(a.vehicle))
