"""The bus's key space (``docs/bus.md``): every key and key pattern of a mission, in one place.

:class:`KeySpace` builds the keys of one mission and classifies the keys a monitor
receives; :data:`PLANNERS` is the liveliness pattern of every mission's planner
(discovery, and the access-control rule that allows it).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import ClassVar, Literal

from planner.bus.errors import BusConfigError
from planner.bus.messages import NAME_PATTERN

__all__ = ["KeySpace", "Topic", "Role", "check_name", "PLANNERS", "mission_of_planner_token"]

_NAME = re.compile(NAME_PATTERN)

#: the root of every hazfleet key
ROOT = "hazfleet"
#: the liveliness tokens of every mission's planner (``hazfleet/*/alive/planner``)
PLANNERS = f"{ROOT}/*/alive/planner"
_PLANNER_TOKEN = re.compile(rf"^{ROOT}/([^/]+)/alive/planner$")


def check_name(name: str, what: str = "name") -> str:
    """Return ``name`` if it can be one Zenoh key chunk (see NAME_PATTERN), else raise."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise BusConfigError(f"invalid {what} {name!r}: use 1-64 letters, digits, '_', '.' or "
                             "'-', starting with a letter or digit")
    return name



def mission_of_planner_token(key: str) -> str | None:
    """The mission of a planner's liveliness key (one of :data:`PLANNERS`), else None."""
    match = _PLANNER_TOKEN.match(key)
    return match.group(1) if match else None


Topic = Literal["round", "belief", "route", "vehicle", "event", "snapshot", "area"]
Role = Literal["planner", "link", "monitor"]


@dataclass(frozen=True)
class KeySpace:
    """The keys of one mission (documented in ``docs/bus.md``)."""

    mission: str

    #: the liveliness tokens of every mission's planner (discovery; access control)
    PLANNERS: ClassVar[str] = PLANNERS

    def __post_init__(self) -> None:
        check_name(self.mission, "mission name")

    @staticmethod
    def mission_of_planner(key: str) -> str | None:
        """The mission of a planner's liveliness key (one of :data:`PLANNERS`), else None."""
        return mission_of_planner_token(key)

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.mission}"

    @property
    def all(self) -> str:
        return f"{self.prefix}/**"

    @property
    def round(self) -> str:
        return f"{self.prefix}/round"

    @property
    def belief(self) -> str:
        return f"{self.prefix}/belief"

    @property
    def area(self) -> str:
        """The operating area (:class:`~planner.bus.messages.AreaMessage`): site
        positions, home and the area's half width."""
        return f"{self.prefix}/area"

    @property
    def events(self) -> str:
        return f"{self.prefix}/events"

    @property
    def snapshot(self) -> str:
        return f"{self.prefix}/snapshot"

    @property
    def control(self) -> str:
        """The operator's control queryable (docs/bus.md): a get with a JSON payload
        ``{"action": ..., "vehicle": ..., "who": ...}``; the reply is the acknowledgement."""
        return f"{self.prefix}/control"

    @property
    def control_check(self) -> str:
        """Asked by a monitor to learn whether it may control (docs/bus.md): the planner
        answers ``{"control": true}``; access control drops a viewer's query, so only an
        operator (or anyone on an open bus) gets the answer. Nothing is journaled."""
        return f"{self.prefix}/control/check"

    def route(self, vehicle: str) -> str:
        return f"{self.prefix}/routes/{check_name(vehicle, 'vehicle name')}"

    def vehicle_state(self, vehicle: str) -> str:
        return f"{self.prefix}/vehicles/{check_name(vehicle, 'vehicle name')}/state"

    @property
    def alive_all(self) -> str:
        return f"{self.prefix}/alive/**"

    @property
    def alive_planner(self) -> str:
        return f"{self.prefix}/alive/planner"

    def alive_link(self, vehicle: str) -> str:
        return f"{self.prefix}/alive/links/{check_name(vehicle, 'vehicle name')}"

    def alive_monitor(self, monitor_id: str) -> str:
        return f"{self.prefix}/alive/monitors/{check_name(monitor_id, 'monitor id')}"

    def classify(self, key: str) -> tuple[Topic, str | None] | None:
        """``(topic, vehicle)`` of a data key of this mission, or None if it is not one."""
        head = self.prefix + "/"
        if not key.startswith(head):
            return None
        parts = key[len(head):].split("/")
        match parts:
            case ["round"]:
                return "round", None
            case ["belief"]:
                return "belief", None
            case ["events"]:
                return "event", None
            case ["snapshot"]:
                return "snapshot", None
            case ["area"]:
                return "area", None
            case ["routes", name] if _NAME.match(name):
                return "route", name
            case ["vehicles", name, "state"] if _NAME.match(name):
                return "vehicle", name
        return None

    def classify_alive(self, key: str) -> tuple[Role, str] | None:
        """``(role, name)`` of a liveliness key of this mission, or None."""
        head = self.prefix + "/alive/"
        if not key.startswith(head):
            return None
        parts = key[len(head):].split("/")
        match parts:
            case ["planner"]:
                return "planner", "planner"
            case ["links", name] if _NAME.match(name):
                return "link", name
            case ["monitors", name] if _NAME.match(name):
                return "monitor", name
        return None
