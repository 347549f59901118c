"""The mission machine's typed publish actions: one frozen dataclass per bus message.

:class:`planner.mission.machine.MissionRun` says what the bus should show with these;
the service's :class:`planner.service.publisher.MissionPublisher` puts each on its key
(:class:`planner.bus.planner_side.PlannerBus`, payloads in :mod:`planner.bus.messages`),
and the headless engine ignores them.

In the journal each is an action of kind ``publish`` with the body
``{"topic": TOPIC, "fields": {...}}`` (:meth:`Publication.record_fields`): the fields of
the dataclass by name, every key present, except that :class:`PublishRound` leaves out an
optional field that is None (as its message carries a left-out plan summary over).
:func:`planner.mission.records.from_record` turns such a body back into its dataclass
(:data:`PUBLICATIONS`), so that journals written before these types existed read the same.
"""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from planner.bus.messages import EventLevel, VehicleStatus
from planner.mission.events import Phase

if TYPE_CHECKING:
    from planner.routing.problems import Plan
    from planner.routing.travel import Travel

__all__ = ["RoundPhase", "EventKind", "PlanOutline", "Publication", "PublishRound",
           "PublishBelief", "PublishRoute", "PublishVehicle", "PublishEvent",
           "PublishLinkAlive", "PublishLinkLost", "PUBLICATIONS", "plan_publications"]


class RoundPhase(enum.StrEnum):
    """Where the round stands, as ``hazfleet/M/round`` says it."""

    SENSING = "sensing"
    CLEANING = "cleaning"
    CLOSED = "closed"
    FINISHED = "finished"  # the mission ended


class EventKind(enum.StrEnum):
    """The kinds of line the machine puts on ``hazfleet/M/events``."""

    ROUND_STARTED = "round_started"
    PLAN = "plan"
    ROUND_CLOSED = "round_closed"
    MISSION_FINISHED = "mission_finished"
    PAUSED = "paused"
    VEHICLE_LOST = "vehicle_lost"
    VEHICLE_RETURNED = "vehicle_returned"
    VEHICLE_TIMEOUT = "vehicle_timeout"
    VEHICLE_ABORTED = "vehicle_aborted"
    VEHICLE_SAYS = "vehicle_says"
    UPLOAD_FAILED = "upload_failed"
    RETRY = "retry"
    READING_DROPPED = "reading_dropped"
    READING_REFUSED = "reading_refused"
    OPERATOR = "operator"
    OPERATOR_REFUSED = "operator_refused"
    RESUMED = "resumed"
    FENCE = "fence"  # a vehicle given (or found holding) the geofence, or not
    FENCE_BREACH = "fence_breach"
    BATTERY = "battery"  # a pack's failsafe, a swap asked or done, a vehicle without one
    PREFLIGHT = "preflight"  # a vehicle's preflight check, or its result


@dataclass(frozen=True)
class PlanOutline:
    """One phase's plan as the round message sums it up."""

    objective: float
    feasible: bool
    vehicles: tuple[str, ...]


class Publication:
    """Base of the typed publish actions (every subclass is a frozen dataclass)."""

    KIND: ClassVar[str] = "publish"
    TOPIC: ClassVar[str]
    #: fields whose key the journal body leaves out when they are None
    OMITTED_WHEN_NONE: ClassVar[frozenset[str]] = frozenset()

    def record_fields(self) -> dict[str, Any]:
        """The ``fields`` of the journal body (values as the dataclass holds them)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)  # type: ignore[arg-type]
                if not (f.name in self.OMITTED_WHEN_NONE and getattr(self, f.name) is None)}


@dataclass(frozen=True)
class PublishRound(Publication):
    """``hazfleet/M/round``: the round begins (``total_rounds``), a phase is planned (its
    outline), the cleaning phase begins, the round closes (with what a learning strategy
    now estimates of the world, ``estimates``: :meth:`WorldEstimates.as_dict`), the
    mission is finished."""

    TOPIC: ClassVar[str] = "round"
    OMITTED_WHEN_NONE: ClassVar[frozenset[str]] = frozenset(
        {"total_rounds", "sensing", "cleaning", "estimates"})
    round: int
    phase: RoundPhase
    total_rounds: int | None = None
    sensing: PlanOutline | None = None
    cleaning: PlanOutline | None = None
    estimates: dict[str, dict[str, float]] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "phase", RoundPhase(self.phase))


@dataclass(frozen=True)
class PublishBelief(Publication):
    """``hazfleet/M/belief``: every site's posterior mean and deviation, resolved or not."""

    TOPIC: ClassVar[str] = "belief"
    round: int
    mu: tuple[float, ...]
    sigma: tuple[float, ...]
    resolved: tuple[bool, ...]

    @classmethod
    def of(cls, round_index: int, mu: np.ndarray, var: np.ndarray,
           resolved: np.ndarray) -> PublishBelief:
        """The message of a belief's arrays (sigma: the root of the variance, at least 0)."""
        return cls(round_index, tuple(mu.tolist()), tuple(np.sqrt(np.maximum(var, 0.0)).tolist()),
                   tuple(bool(x) for x in resolved))


@dataclass(frozen=True)
class PublishRoute(Publication):
    """``hazfleet/M/routes/<vehicle>``: a planned route (``loads``: cleaning only; ``path``:
    on the team's ground, the route as flown in km, from the depot through each leg's
    detour corners and sites back to the depot)."""

    TOPIC: ClassVar[str] = "route"
    OMITTED_WHEN_NONE: ClassVar[frozenset[str]] = frozenset({"path"})
    vehicle: str
    round: int
    phase: Phase
    sites: tuple[int, ...]
    distance_km: float
    loads: tuple[float, ...] | None = None
    path: tuple[tuple[float, float], ...] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "phase", Phase(self.phase))


@dataclass(frozen=True)
class PublishVehicle(Publication):
    """``hazfleet/M/vehicles/<vehicle>/state``: what the mission says of a vehicle (the
    publisher adds what its link says: position, battery, flavor)."""

    TOPIC: ClassVar[str] = "vehicle"
    vehicle: str
    status: VehicleStatus
    task: str
    round: int | None
    reached: int
    total: int


@dataclass(frozen=True)
class PublishEvent(Publication):
    """``hazfleet/M/events``: a line for the operator's log."""

    TOPIC: ClassVar[str] = "event"
    kind: EventKind
    message: str
    level: EventLevel
    vehicle: str | None
    round: int | None

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", EventKind(self.kind))


@dataclass(frozen=True)
class PublishLinkAlive(Publication):
    """``hazfleet/M/alive/links/<vehicle>``: the vehicle's link token is declared."""

    TOPIC: ClassVar[str] = "link_alive"
    vehicle: str


@dataclass(frozen=True)
class PublishLinkLost(Publication):
    """The vehicle's link token is undeclared."""

    TOPIC: ClassVar[str] = "link_lost"
    vehicle: str


#: the publish action of each topic
PUBLICATIONS: dict[str, type[Publication]] = {c.TOPIC: c for c in (
    PublishRound, PublishBelief, PublishRoute, PublishVehicle, PublishEvent,
    PublishLinkAlive, PublishLinkLost)}


def plan_publications(plan: Plan, phase: Phase, t: int,
                      travel: Travel | None) -> list[Publication]:
    """What round ``t``'s planned phase puts on the bus: the round's outline of the plan,
    each route (on the team's ground with the path it flies, ``travel``), and the plan's
    line on the events topic."""
    sensing = phase is Phase.SENSING
    outline = PlanOutline(float(plan.objective), bool(plan.feasible),
                          tuple(r.vehicle for r in plan.routes))
    out: list[Publication] = [PublishRound(t, RoundPhase(phase),
                                           sensing=outline if sensing else None,
                                           cleaning=None if sensing else outline)]
    for route in plan.routes:
        out.append(PublishRoute(route.vehicle, t, phase, tuple(route.sites),
                                float(route.distance_km), None if sensing else tuple(route.loads),
                                None if travel is None else travel.route_path(route.sites)))
    text = "; ".join(f"{r.vehicle}: {'-'.join(map(str, r.sites)) or 'stays'}"
                     for r in plan.routes)
    out.append(PublishEvent(EventKind.PLAN, f"{phase} plan (objective {plan.objective:.1f}): "
                            f"{text or 'no vehicle'}"[:500], "info", None, t or None))
    return out
