"""The JSON payloads on the hazfleet Zenoh bus, as pydantic v2 models.

The planner service publishes these and every monitor validates them, so both
sides share this one module (documented in ``docs/bus.md``). Every model is
frozen and forbids unknown fields; floats must be finite. Every top-level
message carries:

- ``schema``: the payload version (:data:`SCHEMA_VERSION`); a monitor refuses
  other versions rather than guessing;
- ``seq``: the publisher's message counter, increasing across all keys of one
  planner run, so a monitor can tell a snapshot from a newer live update;
- ``run``: an id of the planner run (the planner session's Zenoh id), so a
  monitor notices a restarted planner;
- ``time``: the planner's clock (seconds; wall clock unless the service injects
  a simulated one) when the message was made.

The publisher fills these four; callers of :class:`planner.bus.planner_side.PlannerBus`
give only the content fields.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SerializerFunctionWrapHandler,
    ValidationError,
    model_serializer,
    model_validator,
)

SCHEMA_VERSION = 1

Phase = Literal["sensing", "cleaning", "closed", "finished"]
RoutePhase = Literal["sensing", "cleaning"]
VehicleKind = Literal["uav", "ugv"]
VehicleStatus = Literal["idle", "uploading", "arming", "active", "returning", "lost", "done"]
EventLevel = Literal["debug", "info", "warning", "error"]

#: event kinds the planner service emits (``EventMessage.kind`` accepts any
#: lower_snake_case word so a new kind does not break older monitors)
EVENT_KINDS = (
    "round_started", "round_closed", "plan", "mission_finished",
    "vehicle_lost", "vehicle_returned", "vehicle_timeout",
    "reading_dropped", "retry", "upload_failed", "error",
)

#: names usable as one Zenoh key chunk: missions, vehicles, monitor ids
NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$"

Name = Annotated[str, Field(pattern=NAME_PATTERN)]
NonNegative = Annotated[float, Field(ge=0.0)]
Seconds = float


class BusPayload(BaseModel):
    """Base of every model on the bus: frozen, no unknown fields, finite floats."""

    model_config = ConfigDict(
        frozen=True, extra="forbid", allow_inf_nan=False,
        validate_by_name=True, validate_by_alias=True, serialize_by_alias=True,
    )


class BusMessage(BusPayload):
    """A top-level message: the four header fields every key's payload carries."""

    schema_version: Literal[1] = Field(SCHEMA_VERSION, alias="schema")
    seq: int = Field(ge=0)
    run: str = Field(min_length=1, max_length=64)
    time: Seconds

    def to_json(self) -> bytes:
        return self.model_dump_json().encode()


class PlanSummary(BusPayload):
    """One phase's plan: solver objective, feasibility, the vehicles it used."""

    objective: float | None = None
    feasible: bool
    vehicles: tuple[Name, ...] = ()
    solve_seconds: NonNegative | None = None


class ParameterEstimate(BusPayload):
    """One world parameter as a learning strategy estimates it: the configured value it
    started from (``prior``), the posterior ``mean`` and standard deviation ``std``."""

    name: str = Field(pattern=r"^[a-z][a-z0-9_]{0,39}$")
    prior: float
    mean: float
    std: NonNegative


class WorldEstimates(BusPayload):
    """What a learning strategy estimates of the world after round ``round``'s reports."""

    round: int = Field(ge=0)
    parameters: tuple[ParameterEstimate, ...]

    @model_validator(mode="after")
    def _check(self) -> WorldEstimates:
        names = [p.name for p in self.parameters]
        if len(set(names)) != len(names):
            raise ValueError("parameter names repeat")
        return self


class RoundMessage(BusMessage):
    """``hazfleet/M/round``: where the mission is (and, under a strategy that learns the
    world, its latest estimates; left out of the JSON otherwise, as before they existed)."""

    round: int = Field(ge=0)
    phase: Phase
    started_at: Seconds
    phase_started_at: Seconds
    total_rounds: int | None = Field(default=None, ge=1)
    sensing: PlanSummary | None = None
    cleaning: PlanSummary | None = None
    estimates: WorldEstimates | None = None

    @model_serializer(mode="wrap")
    def _without_no_estimates(self, handler: SerializerFunctionWrapHandler) -> dict:
        data = handler(self)
        if self.estimates is None:  # as before estimates existed: older monitors read it
            data.pop("estimates", None)
        return data


class SiteBelief(BusPayload):
    """One site's belief: posterior mean and standard deviation, cleared or not."""

    id: int = Field(ge=0)
    mu: float
    sigma: NonNegative
    resolved: bool


class BeliefMessage(BusMessage):
    """``hazfleet/M/belief``: every site's belief after the latest update."""

    round: int = Field(ge=0)
    sites: tuple[SiteBelief, ...]
    remaining: float

    @model_validator(mode="after")
    def _check(self) -> BeliefMessage:
        ids = [s.id for s in self.sites]
        if len(set(ids)) != len(ids):
            raise ValueError("site ids repeat")
        total = math.fsum(s.mu for s in self.sites if not s.resolved)
        if not math.isclose(self.remaining, total, rel_tol=1e-6, abs_tol=1e-6):
            raise ValueError(f"remaining {self.remaining} is not the sum of mu over unresolved "
                             f"sites ({total})")
        return self


class RouteMessage(BusMessage):
    """``hazfleet/M/routes/<vehicle>``: one vehicle's planned route this round."""

    vehicle: Name
    round: int = Field(ge=0)
    phase: RoutePhase
    sites: tuple[int, ...]
    distance_km: NonNegative
    loads: tuple[NonNegative, ...] | None = None
    #: on the team's ground: the route as flown, (east, north) km from the depot through
    #: each leg's detour corners and sites back to the depot (None: straight legs)
    path: tuple[tuple[float, float], ...] | None = None

    @model_validator(mode="after")
    def _check(self) -> RouteMessage:
        if any(s < 0 for s in self.sites):
            raise ValueError("site ids must be >= 0")
        if self.loads is not None and len(self.loads) != len(self.sites):
            raise ValueError(f"{len(self.loads)} loads for {len(self.sites)} sites")
        return self


class VehicleMessage(BusMessage):
    """``hazfleet/M/vehicles/<vehicle>/state``: one vehicle's status and progress."""

    vehicle: Name
    sysid: int = Field(ge=0, le=255)
    kind: VehicleKind
    flavor: str = Field(default="", max_length=32)
    status: VehicleStatus
    task: str = Field(default="", max_length=200)
    round: int | None = Field(default=None, ge=0)
    progress: float = Field(default=0.0, ge=0.0, le=1.0)
    reached: int = Field(default=0, ge=0)
    total: int = Field(default=0, ge=0)
    lat: float | None = Field(default=None, ge=-90.0, le=90.0)
    lon: float | None = Field(default=None, ge=-180.0, le=180.0)
    battery: float | None = Field(default=None, ge=0.0, le=100.0)
    pack: str = Field(default="", max_length=40)  # swapping, failsafe, "m:ss left" or ""

    @model_validator(mode="after")
    def _check(self) -> VehicleMessage:
        if self.reached > self.total:
            raise ValueError(f"reached {self.reached} of only {self.total} items")
        return self


class EventMessage(BusMessage):
    """``hazfleet/M/events``: something worth a line in the log."""

    round: int | None = Field(default=None, ge=0)
    level: EventLevel = "info"
    kind: str = Field(pattern=r"^[a-z][a-z0-9_]{0,39}$")
    vehicle: Name | None = None
    message: str = Field(default="", max_length=500)


class SitePosition(BusPayload):
    """Where one site is: kilometres east (``x_km``) and north (``y_km``) of home, and the
    name the team's sites file gives it (``""``: none)."""

    id: int = Field(ge=0)
    x_km: float
    y_km: float
    name: str = Field("", max_length=100)


class ZoneShape(BusPayload):
    """A no-go zone: its name and outline, (east, north) km of home."""

    name: str = Field(max_length=100)
    outline: tuple[tuple[float, float], ...] = Field(min_length=3)


class HomePosition(BusPayload):
    """Home (the depot, the origin of the site positions): WGS-84 degrees, metres."""

    lat: float = Field(ge=-90.0, le=90.0)
    lon: float = Field(ge=-180.0, le=180.0)
    alt: float = 0.0


class AreaMessage(BusMessage):
    """``hazfleet/M/area``: the operating area, published once before the first round.

    ``half_width_km``: the sites lie in ``[-hw, hw]^2`` km around home; every picture
    of the area (the web map, the terminal's character map, the report's figures)
    places them with :class:`hazmodel.projection.AreaProjection` of it.
    """

    half_width_km: float = Field(gt=0.0)
    home: HomePosition
    sites: tuple[SitePosition, ...]
    #: on the team's ground: the operating area's outline, the no-go zones and the rally
    #: points, (east, north) km of home (None / empty without an ``[area]``)
    boundary: tuple[tuple[float, float], ...] | None = None
    zones: tuple[ZoneShape, ...] = ()
    rally: tuple[tuple[float, float], ...] = ()

    @model_validator(mode="after")
    def _check(self) -> AreaMessage:
        ids = [s.id for s in self.sites]
        if len(set(ids)) != len(ids):
            raise ValueError("site ids repeat")
        return self


class SnapshotMessage(BusMessage):
    """The reply of the ``hazfleet/M/snapshot`` queryable: the whole current state.

    ``seq`` is the highest ``seq`` the snapshot includes; each nested message
    keeps its own ``seq``. ``links`` maps every vehicle whose link was ever
    declared to whether its liveliness token is declared now. ``area`` (the operating
    area, once published) and ``remaining_history`` (``(round, remaining belief)`` of
    every round so far, for a late joiner's chart) are optional: a planner that does
    not send them is still understood.
    """

    mission: Name
    round: RoundMessage | None = None
    belief: BeliefMessage | None = None
    routes: dict[Name, RouteMessage] = Field(default_factory=dict)
    vehicles: dict[Name, VehicleMessage] = Field(default_factory=dict)
    events: tuple[EventMessage, ...] = ()
    links: dict[Name, bool] = Field(default_factory=dict)
    area: AreaMessage | None = None
    remaining_history: tuple[tuple[int, float], ...] = ()


#: the model of each topic (see :meth:`planner.bus.keys.KeySpace.classify`)
TOPIC_MODELS: dict[str, type[BusMessage]] = {
    "round": RoundMessage,
    "belief": BeliefMessage,
    "route": RouteMessage,
    "vehicle": VehicleMessage,
    "event": EventMessage,
    "snapshot": SnapshotMessage,
    "area": AreaMessage,
}


class PayloadError(ValueError):
    """A payload is not valid JSON for its key's model; ``str()`` is one line."""


def parse_payload(topic: str, payload: bytes | str) -> BusMessage:
    """Validate one payload for ``topic``; raise :class:`PayloadError` if it does not fit."""
    model = TOPIC_MODELS.get(topic)
    if model is None:
        raise PayloadError(f"unknown topic {topic!r}")
    try:
        return model.model_validate_json(payload)
    except ValidationError as error:
        first = error.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or "payload"
        raise PayloadError(f"{topic}: {where}: {first.get('msg', 'invalid')} "
                           f"({error.error_count()} error(s))") from None
