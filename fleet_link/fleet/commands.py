"""What a mission asks of its fleet, as typed commands and results
(:meth:`fleet_link.fleet.facade.Fleet.execute`).

A command never raises a fleet_link error: a failure is a result with ``ok`` False and
a one-line ``error``.
"""

from __future__ import annotations

from dataclasses import dataclass

from fleet_link.fleet.fence import Geofence

__all__ = ["UploadRoute", "UploadGeofence", "ArmVehicle", "StartMission", "ReturnHome",
           "StepWorld", "ReadHolding", "SwapPack", "ReadPreflight", "FleetCommand",
           "UploadResult", "GeofenceResult", "CommandOutcome", "WorldStep", "Holding",
           "PreflightReport"]

#: the detour corners of a route's legs, km east and north of home: one tuple per leg
#: (``len(sites) + 1``, the last the way home); empty: straight legs
Legs = tuple[tuple[tuple[float, float], ...], ...]


@dataclass(frozen=True)
class UploadRoute:
    """Upload the mission of ``sites`` (in visiting order) to member ``sysid``, verified;
    ``via_km``: each leg's detour corners (:data:`Legs`); ``home_waypoint``: end with a
    waypoint at home before the RTL (rally points make RTL go to the nearest of them)."""

    sysid: int
    sites: tuple[int, ...]
    via_km: Legs = ()
    home_waypoint: bool = False


@dataclass(frozen=True)
class UploadGeofence:
    """Upload ``fence`` (its FENCE and RALLY missions) to member ``sysid`` and verify both
    by download; with ``check_first``, download first and upload only what differs
    (a resumed mission checks that the vehicle still holds them)."""

    sysid: int
    fence: Geofence
    check_first: bool = False


@dataclass(frozen=True)
class ArmVehicle:
    """Arm member ``sysid``."""

    sysid: int


@dataclass(frozen=True)
class StartMission:
    """Start the uploaded mission (the firmware's steps; the vehicle is armed already)."""

    sysid: int


@dataclass(frozen=True)
class ReturnHome:
    """Send member ``sysid`` home (return to launch)."""

    sysid: int


@dataclass(frozen=True)
class StepWorld:
    """The simulator world's round signal, up to ``attempts`` command transactions."""

    round: int
    attempts: int


@dataclass(frozen=True)
class ReadHolding:
    """What member ``sysid`` holds now; ``flight`` (mission id, sites) is the mission it
    should hold, if any (its id is reported when the vehicle holds exactly that)."""

    sysid: int
    flight: tuple[int, tuple[int, ...]] | None = None
    via_km: Legs = ()  # the flight's detour corners, as it was uploaded
    home_waypoint: bool = False


@dataclass(frozen=True)
class SwapPack:
    """Have member ``sysid``'s pack swapped (the simulator world's field team)."""

    sysid: int


@dataclass(frozen=True)
class ReadPreflight:
    """Member ``sysid``'s preflight state (its home asked for; up to ``wait_s`` for the
    rest)."""

    sysid: int
    wait_s: float = 3.0


FleetCommand = (UploadRoute | UploadGeofence | ArmVehicle | StartMission | ReturnHome
                | StepWorld | ReadHolding | SwapPack | ReadPreflight)


@dataclass(frozen=True)
class UploadResult:
    """``site_seqs``: (site, seq as stored on the vehicle); ``items``: on the vehicle."""

    ok: bool
    retries: int = 0
    error: str = ""
    mission_id: int = 0
    site_seqs: tuple[tuple[int, int], ...] = ()
    items: int = 0


@dataclass(frozen=True)
class GeofenceResult:
    """The answer to :class:`UploadGeofence`: ``uploaded`` False when the vehicle already
    held them (``check_first``); ``fence_items``/``rally_items``: what it holds now."""

    ok: bool
    retries: int = 0
    error: str = ""
    uploaded: bool = False
    fence_items: int = 0
    rally_items: int = 0


@dataclass(frozen=True)
class CommandOutcome:
    """The answer to :class:`ArmVehicle`, :class:`StartMission` or :class:`ReturnHome`."""

    ok: bool
    retries: int = 0
    error: str = ""


@dataclass(frozen=True)
class WorldStep:
    """``present``: a world component heartbeats; ``ok``: it acknowledged the round."""

    present: bool
    ok: bool = False
    retries: int = 0


@dataclass(frozen=True)
class Holding:
    """A member now: heard (``present``), armed, the id of the mission it holds (None:
    none, or not read), its MISSION_CURRENT seq (None: not heard) and whether that
    says the mission is finished."""

    present: bool
    armed: bool = False
    mission_id: int | None = None
    current_seq: int | None = None
    finished: bool = False


@dataclass(frozen=True)
class PreflightReport:
    """The answer to :class:`ReadPreflight`: ``heard`` (a heartbeat on its link), its
    pre-arm check (``armable``), GPS_RAW_INT's fix type (0: none heard), its pack
    (None: none heard) and its home's distance from the mission's (None: none heard)."""

    heard: bool
    armable: bool = False
    gps_fix: int = 0
    battery_pct: int | None = None
    home_m: float | None = None
