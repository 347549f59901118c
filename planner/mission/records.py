"""The journal's form of the mission's events and actions: :func:`to_record` and
:func:`from_record` (JSON bodies whose floats round-trip exactly, see docs/journal.md).

An event or action is recorded as ``(KIND, body)``, the body its fields by name; a
typed publish action (:mod:`planner.mission.publish`) as ``("publish", {"topic": TOPIC,
"fields": {...}})``, the form the journal had before those types existed.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Any

from planner.errors import PlannerError
from planner.mission.data import WorldEstimated
from planner.mission.events import (
    Arm,
    Armed,
    BatteryIs,
    CheckPreflight,
    CommandDone,
    FenceBreach,
    FenceDone,
    FleetFound,
    MissionEnded,
    NeedTruth,
    NeedVerdict,
    Operator,
    PreflightDone,
    PreflightTable,
    Progress,
    ReadingAccepted,
    ReadingIn,
    ReadingRefused,
    Resumed,
    RoundBegins,
    RoundEnds,
    SendHome,
    SignalRound,
    Start,
    SwapPack,
    TimerFired,
    TruthIs,
    Upload,
    UploadDone,
    UploadFence,
    VehicleBack,
    VehicleLost,
    VehicleReport,
    VehicleSays,
    VerdictIs,
    Watch,
    WorldStepped,
)
from planner.mission.publish import PUBLICATIONS, PlanOutline, Publication, PublishRound

__all__ = ["EVENTS", "ACTIONS", "PUBLISH", "RecordError", "to_record", "from_record"]


class RecordError(PlannerError):
    """A journal record that is not a known event or action, or whose body does not fit it."""


#: the kind of every publish action's record (its topic is in the body)
PUBLISH = Publication.KIND

EVENTS: dict[str, type] = {c.KIND: c for c in (
    FleetFound, VehicleLost, VehicleBack, UploadDone, CommandDone, Progress, Armed, ReadingIn,
    ReadingRefused, VehicleSays, WorldStepped, TruthIs, VerdictIs, Operator, TimerFired, Resumed,
    FenceDone, FenceBreach, BatteryIs, PreflightDone)}
ACTIONS: dict[str, type] = {c.KIND: c for c in (
    Upload, UploadFence, Arm, Start, SendHome, SignalRound, NeedTruth, NeedVerdict, Watch, Publication,
    ReadingAccepted, RoundBegins, RoundEnds, WorldEstimated, MissionEnded, SwapPack,
    CheckPreflight, PreflightTable)}


def _plain(value: Any) -> Any:
    if isinstance(value, enum.Enum):
        return value.value
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if hasattr(value, "item") and callable(value.item):  # numpy scalars
        return value.item()
    return value


def to_record(obj: Any) -> tuple[str, dict[str, Any]]:
    """``(kind, body)`` of an event or action; the body is plain JSON data."""
    if isinstance(obj, Publication):
        return obj.KIND, {"topic": obj.TOPIC, "fields": _plain(obj.record_fields())}
    return obj.KIND, _plain(obj)


def _tuples(value: Any) -> Any:
    if isinstance(value, list):
        return tuple(_tuples(v) for v in value)
    return value


def _publication(body: dict[str, Any]) -> Publication:
    if set(body) != {"topic", "fields"}:
        raise RecordError(f"{PUBLISH}: the body must have exactly topic and fields")
    topic, fields = body["topic"], body["fields"]
    cls = PUBLICATIONS.get(topic)
    if cls is None:
        raise RecordError(f"{PUBLISH}: unknown topic {topic!r}")
    if not isinstance(fields, dict):
        raise RecordError(f"{PUBLISH} {topic}: fields is not an object")
    try:
        values = {name: _tuples(value) for name, value in fields.items()}
        if cls is PublishRound:
            for name in ("sensing", "cleaning"):
                if isinstance(values.get(name), dict):
                    values[name] = PlanOutline(**{k: _tuples(v)
                                                  for k, v in values[name].items()})
        return cls(**values)
    except (TypeError, ValueError) as error:
        raise RecordError(f"{PUBLISH} {topic}: {error}") from None


def from_record(kind: str, body: dict[str, Any], *, table: dict[str, type] | None = None) -> Any:
    """The event (or, with ``table=ACTIONS``, action) of a journal record.

    Raises :class:`RecordError` for an unknown kind or a body that does not fit it.
    """
    table = EVENTS if table is None else table
    cls = table.get(kind)
    if cls is None:
        raise RecordError(f"unknown record kind {kind!r}")
    if not isinstance(body, dict):
        raise RecordError(f"{kind}: body is not an object")
    if cls is Publication:
        return _publication(body)
    names = {f.name for f in dataclasses.fields(cls)}
    if set(body) - names:
        raise RecordError(f"{kind}: unexpected field(s) {', '.join(sorted(set(body) - names))}")
    try:
        args = {}
        for name, value in body.items():
            if cls is Resumed and name == "reports":
                value = tuple(VehicleReport(**r) for r in value)
            else:
                value = _tuples(value)
            args[name] = value
        return cls(**args)
    except (TypeError, ValueError) as error:
        raise RecordError(f"{kind}: {error}") from None
