"""Routes (site sequences from the planner) to mission items.

A route is a list of site ids in visiting order. :func:`route_to_mission`
turns it into the mission a vehicle of a given kind flies:

* **UAV** (multicopter): ``NAV_TAKEOFF`` at home to the survey altitude; one
  ``NAV_WAYPOINT`` per site at the survey altitude with ``param1`` = the
  sensing dwell (hold time, s); ``NAV_RETURN_TO_LAUNCH``.
* **Rover**: per site a ``NAV_WAYPOINT`` (altitude 0, ignored by rovers) with
  ``param1`` = the cleaning dwell, followed by ``DO_SET_SERVO`` (servo
  ``cleaning_servo``, PWM ``cleaning_pwm``) -- the cleaning action. DO_SET_SERVO
  is accepted in missions by both PX4 and ArduPilot, unlike DO_SPRAYER (which
  PX4 does not support and ArduPilot only with a sprayer configured); then
  ``NAV_RETURN_TO_LAUNCH``.

Navigation items use MAV_FRAME_GLOBAL_RELATIVE_ALT_INT (6); DO items and RTL
use MAV_FRAME_MISSION (2), which PX4 requires and ArduPilot accepts.

A route on the team's ground (an operating area with no-go zones) also carries the
**detour corners** of each leg (``via``): before each site's waypoint, the corners of the
way there, and before the final RTL the corners of the way home, each a ``NAV_WAYPOINT``
with no hold at the leg's altitude, so what the vehicle flies goes around the zones and
not only what the planner assumed. ``home_waypoint`` ends the mission with a waypoint at
home before the RTL: with rally points uploaded, both firmwares' RTL goes to the nearest
rally point or home, and from home that is home. The
firmware flavour (``prepare_upload``) then applies the remaining differences
(ArduPilot's home item 0); the seq -> site map returned refers to the items
*as uploaded*, i.e. the seq the vehicle reports in MISSION_ITEM_REACHED and in
hazfleet readings.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from fleet_link.errors import (
    AltitudeOutOfRangeError,
    LatitudeOutOfRangeError,
    LongitudeOutOfRangeError,
    MissionValidationError,
    RouteError,
    TooManyItemsError,
)
from fleet_link.firmware import VehicleKind
from fleet_link.geo import GeoPoint, Site
from fleet_link.mission.items import GLOBAL_FRAMES, MissionItem
from fleet_link.readings import mission_id_for_items

__all__ = [
    "MissionLimits",
    "RouteConfig",
    "RouteMission",
    "route_to_mission",
    "validate_items",
    "MAV_CMD_NAV_WAYPOINT",
    "MAV_CMD_NAV_TAKEOFF",
    "MAV_CMD_NAV_RETURN_TO_LAUNCH",
    "MAV_CMD_DO_SET_SERVO",
]

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_SERVO = 183
MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
_RELATIVE_FRAMES = frozenset({3, 6})
# MAV_CMD ids below 95 are NAV commands (they carry a position in x/y/z).
_NAV_CMD_LIMIT = 95
_POSITIONLESS_NAV = frozenset({MAV_CMD_NAV_RETURN_TO_LAUNCH, 93})  # RTL, NAV_DELAY


class _Flavor(Protocol):
    def prepare_upload(self, items: Sequence[MissionItem], home: Any) -> Sequence[MissionItem]: ...


@dataclass(frozen=True)
class MissionLimits:
    """Validation limits applied before upload.

    ``min_alt_m``/``max_alt_m`` bound the altitude of positional NAV items in
    relative-altitude frames (3/6); ``max_items`` bounds the item count
    (ArduPilot boards commonly hold ~700 items; PX4 more).
    """

    max_items: int = 700
    min_alt_m: float = 0.0
    max_alt_m: float = 120.0


@dataclass(frozen=True)
class RouteConfig:
    """How a route becomes a mission."""

    survey_alt_m: float = 30.0
    sensing_dwell_s: float = 5.0
    cleaning_dwell_s: float = 30.0
    acceptance_radius_m: float = 2.0
    cleaning_servo: int = 9
    cleaning_pwm: int = 1900
    limits: MissionLimits = field(default_factory=MissionLimits)

    def __post_init__(self) -> None:
        if not (
            math.isfinite(self.survey_alt_m)
            and self.sensing_dwell_s >= 0
            and self.cleaning_dwell_s >= 0
            and self.acceptance_radius_m >= 0
        ):
            raise RouteError(f"invalid route config {self}")
        if not 1 <= self.cleaning_servo <= 16 or not 500 <= self.cleaning_pwm <= 2500:
            raise RouteError("cleaning_servo must be 1..16 and cleaning_pwm 500..2500")


@dataclass(frozen=True)
class RouteMission:
    """A route's mission.

    ``items`` are the user-level items (seq 0..); ``upload_items`` are what is
    sent (after the flavour's ``prepare_upload``; equal to ``items`` without a
    flavour). ``home`` is the geodetic home the mission was built around.
    ``seq_to_site`` maps the seq of each site's NAV item in
    ``upload_items`` to its site id. ``mission_id`` identifies the mission in
    readings (see :mod:`fleet_link.readings`).
    """

    items: tuple[MissionItem, ...]
    upload_items: tuple[MissionItem, ...]
    seq_to_site: Mapping[int, int]
    mission_id: int
    kind: VehicleKind
    route: tuple[int, ...]
    home: GeoPoint

    @property
    def home_tuple(self) -> tuple[float, float, float]:
        """``home`` as the (lat, lon, alt) tuple the firmware flavours take."""
        return (self.home.lat, self.home.lon, self.home.alt)


def _position(site: Site | GeoPoint) -> GeoPoint:
    return site.position if isinstance(site, Site) else site


def route_to_mission(
    route: Sequence[int],
    sites: Mapping[int, Site | GeoPoint],
    home: GeoPoint,
    kind: VehicleKind,
    *,
    config: RouteConfig | None = None,
    flavor: _Flavor | None = None,
    mission_id: int | None = None,
    via: Sequence[Sequence[GeoPoint]] = (),
    home_waypoint: bool = False,
) -> RouteMission:
    """Build and validate the mission for ``route`` (site ids) flown by a ``kind`` vehicle;
    ``via``: the detour corners of each leg (``len(route) + 1`` sequences, the last the
    way home; empty: straight legs), ``home_waypoint``: a waypoint at home before the RTL.

    Raises :class:`~fleet_link.errors.RouteError` for an unknown site, an unsupported
    vehicle kind or a ``via`` of the wrong length, and
    :class:`~fleet_link.errors.MissionValidationError` subclasses when an item is out of
    bounds.
    """
    cfg = config or RouteConfig()
    if not isinstance(kind, VehicleKind):
        raise RouteError(f"cannot build a mission for vehicle kind {kind!r}")
    route = tuple(int(s) for s in route)
    for sid in route:
        if sid not in sites:
            raise RouteError(f"route visits unknown site {sid}")
    if via and len(via) != len(route) + 1:
        raise RouteError(f"via gives {len(via)} legs' corners for a route of {len(route)} "
                         f"sites (want {len(route) + 1}, the last the way home)")
    legs = [tuple(leg) for leg in via] if via else [()] * (len(route) + 1)
    items: list[MissionItem] = []
    site_at: dict[int, int] = {}  # index in items -> site id

    def add(item: MissionItem) -> None:
        items.append(item.replace(seq=len(items)))

    def corners(leg: Sequence[GeoPoint], alt: float) -> None:
        for corner in leg:
            add(MissionItem.waypoint(0, corner.lat, corner.lon, alt).replace(
                param2=cfg.acceptance_radius_m))

    if kind is VehicleKind.COPTER:
        add(
            MissionItem.waypoint(
                0, home.lat, home.lon, cfg.survey_alt_m, command=MAV_CMD_NAV_TAKEOFF
            )
        )
        for sid, leg in zip(route, legs):
            corners(leg, cfg.survey_alt_m)
            pos = _position(sites[sid])
            site_at[len(items)] = sid
            add(
                MissionItem.waypoint(
                    0, pos.lat, pos.lon, cfg.survey_alt_m, hold=cfg.sensing_dwell_s
                ).replace(param2=cfg.acceptance_radius_m)
            )
    else:
        for sid, leg in zip(route, legs):
            corners(leg, 0.0)
            pos = _position(sites[sid])
            site_at[len(items)] = sid
            add(
                MissionItem.waypoint(0, pos.lat, pos.lon, 0.0, hold=cfg.cleaning_dwell_s).replace(
                    param2=cfg.acceptance_radius_m
                )
            )
            add(
                MissionItem(
                    seq=0,
                    frame=MAV_FRAME_MISSION,
                    command=MAV_CMD_DO_SET_SERVO,
                    param1=float(cfg.cleaning_servo),
                    param2=float(cfg.cleaning_pwm),
                )
            )
    alt = cfg.survey_alt_m if kind is VehicleKind.COPTER else 0.0
    corners(legs[-1], alt)
    if home_waypoint:
        corners((home,), alt)
    add(MissionItem(seq=0, frame=MAV_FRAME_MISSION, command=MAV_CMD_NAV_RETURN_TO_LAUNCH))
    user_items = tuple(items)
    validate_items(user_items, cfg.limits)
    upload = (
        tuple(flavor.prepare_upload(user_items, (home.lat, home.lon, home.alt)))
        if flavor is not None
        else user_items
    )
    validate_items(upload, cfg.limits)
    seq_to_site = _align(user_items, upload, site_at)
    mid = mission_id if mission_id is not None else mission_id_for_items(upload)
    return RouteMission(user_items, upload, seq_to_site, mid, kind, route, home)


def _align(
    user: Sequence[MissionItem], upload: Sequence[MissionItem], site_at: Mapping[int, int]
) -> dict[int, int]:
    """Map site items of ``user`` to their seq in ``upload``.

    Flavours renumber, may change frames (PX4: DO/RTL to MAV_FRAME_MISSION) and
    may prepend items (ArduPilot's home at seq 0) but never reorder or drop:
    the user's items must be the tail of the upload, in order, with the same
    command, position, altitude and params. Anything else raises RouteError
    rather than risk a wrong seq -> site map.
    """
    offset = len(upload) - len(user)
    if offset < 0:
        raise RouteError("flavor.prepare_upload dropped mission items")
    for i, item in enumerate(user):
        got = upload[offset + i]
        same = (got.command, got.x, got.y, got.z, got.param1, got.param2, got.param3, got.param4) == (
            item.command, item.x, item.y, item.z, item.param1, item.param2, item.param3, item.param4
        )
        if not same:
            raise RouteError(
                f"flavor.prepare_upload changed user item {i} (command {item.command}); "
                "cannot map seq to sites safely"
            )
    return {upload[offset + i].seq: sid for i, sid in site_at.items()}


def validate_items(items: Sequence[MissionItem], limits: MissionLimits | None = None) -> None:
    """Check items before upload; raise a precise :class:`MissionValidationError` subclass.

    Checks: count <= ``max_items``; seq numbered 0, 1, 2, ...; lat in [-90, 90]
    and lon in [-180, 180] for global frames (x/y degE7); finite params; and
    the altitude bounds for positional NAV items in relative-altitude frames.
    """
    lim = limits or MissionLimits()
    if len(items) > lim.max_items:
        raise TooManyItemsError(
            f"mission has {len(items)} items; the limit is {lim.max_items}", seq=None
        )
    for i, item in enumerate(items):
        if item.seq != i:
            raise MissionValidationError(f"item {i} has seq {item.seq}; expected {i}", seq=i)
        if not 0 <= item.command <= 65535:
            raise MissionValidationError(f"item {i}: command {item.command} out of range", seq=i)
        for name in ("param1", "param2", "param3", "param4", "z"):
            value = getattr(item, name)
            if math.isinf(value):
                raise MissionValidationError(f"item {i}: {name} is infinite", seq=i)
        if item.frame in GLOBAL_FRAMES:
            positional = item.command < _NAV_CMD_LIMIT and item.command not in _POSITIONLESS_NAV
            if not -900_000_000 <= item.x <= 900_000_000:
                raise LatitudeOutOfRangeError(
                    f"item {i}: latitude {item.x / 1e7:.7f} outside [-90, 90]", seq=i
                )
            if not -1_800_000_000 <= item.y <= 1_800_000_000:
                raise LongitudeOutOfRangeError(
                    f"item {i}: longitude {item.y / 1e7:.7f} outside [-180, 180]", seq=i
                )
            if positional and item.frame in _RELATIVE_FRAMES:
                if math.isnan(item.z) or not lim.min_alt_m <= item.z <= lim.max_alt_m:
                    raise AltitudeOutOfRangeError(
                        f"item {i}: altitude {item.z} m outside "
                        f"[{lim.min_alt_m}, {lim.max_alt_m}] m",
                        seq=i,
                    )
