"""One reducer for a mission's state: what the planner's snapshot, the terminal monitor
and the web map all hold, built by the same pure :meth:`MissionState.apply`.

:meth:`MissionState.apply` takes one bus message (:mod:`planner.bus.messages`) or one
update of :class:`planner.bus.monitor_side.MonitorBus` (a message, a liveliness change, a rejected
payload, the end of the snapshot query) and returns whether anything shown changed.
No I/O, no clock: the same messages in the same order give the same state.

* Each message's ``seq`` is kept per slot (the round, the belief, each vehicle's route
  and state), so a snapshot older than a live update it crossed on the way changes
  nothing; events are kept once each, in ``seq`` order, the last ``events_kept``.
* Each message's ``run`` is the planner run: a message of another run (a restarted
  planner) drops the old run's content first.
* The planner (:class:`planner.bus.planner_side.PlannerBus`) applies every message it publishes
  and answers the snapshot query from the result (:meth:`MissionState.snapshot`).

Derived views, pure too: :meth:`MissionState.projection` (the one
:class:`hazmodel.projection.AreaProjection` of the area, shared by the web map, the
terminal's character map and the report's figures), :meth:`site_positions_km`,
:meth:`vehicle_position_km` (a vehicle's lat/lon in km around home) and
:meth:`vehicle_heading_deg` (its course over ground, from its last two positions).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

from fleet_link.errors import GeoError
from fleet_link.geo import GeoPoint, geodetic_to_enu_km
from hazmodel.projection import AreaProjection
from planner.bus.messages import (
    SCHEMA_VERSION,
    AreaMessage,
    BeliefMessage,
    BusMessage,
    EventMessage,
    RoundMessage,
    RouteMessage,
    SnapshotMessage,
    VehicleMessage,
)
from planner.bus.monitor_side import LivelinessUpdate, MessageUpdate, RejectedUpdate, SnapshotDone

log = logging.getLogger(__name__)

__all__ = ["EVENTS_KEPT", "MissionState"]

#: events a monitor keeps (the planner's snapshot keeps its own number)
EVENTS_KEPT = 20
#: a vehicle must move this far (km) for its course over ground to change
HEADING_MIN_MOVE_KM = 0.002


@dataclass
class MissionState:
    """What is known about one mission; mutate only through :meth:`apply`."""

    mission: str
    events_kept: int = EVENTS_KEPT
    run: str | None = None
    round: RoundMessage | None = None
    belief: BeliefMessage | None = None
    area: AreaMessage | None = None
    routes: dict[str, RouteMessage] = field(default_factory=dict)
    vehicles: dict[str, VehicleMessage] = field(default_factory=dict)
    events: list[EventMessage] = field(default_factory=list)
    #: remaining belief (sum of mu over unresolved sites) after each round's last belief
    remaining_by_round: dict[int, float] = field(default_factory=dict)
    #: the largest believed mean seen this run (a stable colour scale for the maps)
    mu_scale: float = 0.0
    #: the largest posterior standard deviation seen this run (the sigma rings' scale)
    sigma_scale: float = 0.0
    planner_alive: bool | None = None
    links: dict[str, bool] = field(default_factory=dict)
    monitors: set[str] = field(default_factory=set)
    snapshot_received: bool = False
    snapshot_done: bool = False
    received: int = 0
    rejected: int = 0
    stale: int = 0
    last_rejection: str | None = None
    #: the highest ``seq`` applied (a snapshot's ``seq``)
    seq: int = 0
    _seqs: dict[str, int] = field(default_factory=dict, repr=False)
    _headings: dict[str, float] = field(default_factory=dict, repr=False)
    _last_xy: dict[str, tuple[float, float]] = field(default_factory=dict, repr=False)

    # -- applying

    def apply(self, item: Any) -> bool:
        """Apply one bus message or one ``MonitorBus`` update; return whether anything
        shown changed. Raises ``TypeError`` for anything else."""
        if isinstance(item, BusMessage):
            return self._apply_message(item)
        if isinstance(item, MessageUpdate):
            self.received += 1
            return self._apply_message(item.message)
        if isinstance(item, LivelinessUpdate):
            return self._apply_alive(item.role, item.name, item.alive)
        if isinstance(item, RejectedUpdate):
            self.rejected += 1
            self.last_rejection = f"{item.key}: {item.reason}"
            return True
        if isinstance(item, SnapshotDone):
            self.snapshot_done = True
            return False
        raise TypeError(f"not a bus message or update: {item!r}")

    def _reset_content(self) -> None:
        self.round = self.belief = self.area = None
        self.routes.clear()
        self.vehicles.clear()
        self.events.clear()
        self.remaining_by_round.clear()
        self.mu_scale = self.sigma_scale = 0.0
        self._seqs.clear()
        self._headings.clear()
        self._last_xy.clear()
        self.seq = 0

    def _newer(self, slot: str, message: BusMessage) -> bool:
        if message.seq <= self._seqs.get(slot, -1):
            self.stale += 1
            return False
        self._seqs[slot] = message.seq
        self.seq = max(self.seq, message.seq)
        return True

    def _apply_message(self, message: BusMessage) -> bool:
        if message.run != self.run:
            if self.run is not None:
                log.info("planner run changed (%s -> %s): state reset", self.run, message.run)
                self._reset_content()
            self.run = message.run
        if isinstance(message, SnapshotMessage):
            return self._apply_snapshot(message)
        if isinstance(message, RoundMessage):
            if self._newer("round", message):
                self.round = message
                return True
        elif isinstance(message, BeliefMessage):
            if self._newer("belief", message):
                self.belief = message
                self.remaining_by_round[message.round] = message.remaining
                if message.sites:
                    self.mu_scale = max(self.mu_scale, max(s.mu for s in message.sites))
                    self.sigma_scale = max(self.sigma_scale,
                                           max(s.sigma for s in message.sites))
                return True
        elif isinstance(message, AreaMessage):
            if self._newer("area", message):
                self.area = message
                return True
        elif isinstance(message, RouteMessage):
            if self._newer(f"route/{message.vehicle}", message):
                self.routes[message.vehicle] = message
                return True
        elif isinstance(message, VehicleMessage):
            if self._newer(f"vehicle/{message.vehicle}", message):
                self.vehicles[message.vehicle] = message
                self._track(message)
                return True
        elif isinstance(message, EventMessage):
            return self._add_event(message)
        return False

    def _add_event(self, event: EventMessage) -> bool:
        if any(e.seq == event.seq for e in self.events):
            self.stale += 1
            return False
        self.events.append(event)
        self.events.sort(key=lambda e: e.seq)
        del self.events[:-self.events_kept]
        self.seq = max(self.seq, event.seq)
        return True

    def _apply_snapshot(self, snap: SnapshotMessage) -> bool:
        self.snapshot_received = True
        if self.planner_alive is None:
            self.planner_alive = True
        for vehicle, alive in snap.links.items():  # liveliness updates take precedence
            self.links.setdefault(vehicle, alive)
        for r, remaining in snap.remaining_history:  # rounds closed before we joined
            self.remaining_by_round.setdefault(r, remaining)
        parts: list[BusMessage] = [*snap.routes.values(), *snap.vehicles.values(), *snap.events]
        for part in (snap.area, snap.round, snap.belief):
            if part is not None:
                parts.append(part)
        for part in parts:
            self._apply_message(part)
        return True

    def _apply_alive(self, role: str, name: str, alive: bool) -> bool:
        if role == "planner":
            self.planner_alive = alive
            if not alive:  # its link tokens went with it
                for vehicle in self.links:
                    self.links[vehicle] = False
        elif role == "link":
            self.links[name] = alive
        elif alive:
            self.monitors.add(name)
        else:
            self.monitors.discard(name)
        return True

    def _track(self, v: VehicleMessage) -> None:
        xy = self.vehicle_position_km(v.vehicle)
        if xy is None:
            return
        last = self._last_xy.get(v.vehicle)
        if last is None:
            self._last_xy[v.vehicle] = xy
            return
        dx, dy = xy[0] - last[0], xy[1] - last[1]
        if math.hypot(dx, dy) >= HEADING_MIN_MOVE_KM:
            self._headings[v.vehicle] = math.degrees(math.atan2(dx, dy)) % 360.0
            self._last_xy[v.vehicle] = xy

    # -- the planner's snapshot

    def snapshot(self, *, run: str, now: float, links: dict[str, bool],
                 seq: int | None = None) -> SnapshotMessage:
        """This state as the snapshot queryable replies it."""
        return SnapshotMessage(
            schema=SCHEMA_VERSION, seq=self.seq if seq is None else seq, run=run or "-",
            time=float(now), mission=self.mission, round=self.round, belief=self.belief,
            routes=dict(self.routes), vehicles=dict(self.vehicles), events=tuple(self.events),
            links=dict(links), area=self.area,
            remaining_history=tuple(sorted(self.remaining_by_round.items())))

    # -- derived (pure)

    @property
    def remaining(self) -> float | None:
        return None if self.belief is None else self.belief.remaining

    def projection(self) -> AreaProjection | None:
        """The area's one projection (None until the area is known)."""
        if self.area is None:
            return None
        return AreaProjection(self.area.half_width_km)

    def site_names(self) -> dict[int, str]:
        """Each site's name from the team's sites file, by id (empty until the area is
        known; ``""`` for a site without one)."""
        if self.area is None:
            return {}
        return {s.id: s.name for s in self.area.sites}

    def site_positions_km(self) -> dict[int, tuple[float, float]]:
        """Each site's (east, north) km around home, by id (empty until the area is known)."""
        if self.area is None:
            return {}
        return {s.id: (s.x_km, s.y_km) for s in self.area.sites}

    def home(self) -> GeoPoint | None:
        if self.area is None:
            return None
        h = self.area.home
        return GeoPoint(h.lat, h.lon, h.alt)

    def vehicle_position_km(self, name: str) -> tuple[float, float] | None:
        """A vehicle's last reported position in km (east, north) around home, or None."""
        v = self.vehicles.get(name)
        home = self.home()
        if v is None or home is None or v.lat is None or v.lon is None:
            return None
        try:
            e, n, _u = geodetic_to_enu_km(GeoPoint(v.lat, v.lon, home.alt), home)
        except GeoError:
            return None
        return (e, n)

    def vehicle_heading_deg(self, name: str) -> float | None:
        """A vehicle's course over ground (degrees clockwise from north), once it moved."""
        return self._headings.get(name)
