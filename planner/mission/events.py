"""What the mission machine hears (events) and what it asks for (actions).

Every event and action is a small frozen dataclass with a ``KIND`` name. They
are the whole interface of :class:`planner.mission.machine.MissionRun` (with the typed bus
messages of :mod:`planner.mission.publish`): the asyncio service, the headless engine and
``hazfleet replay`` speak only these, and the journal stores exactly these
(:func:`planner.mission.records.to_record` / :func:`~planner.mission.records.from_record`,
JSON bodies whose floats round-trip exactly).

The words of a field with a fixed vocabulary are str-valued enums (:class:`Phase`,
:class:`ProgressKind`, :class:`Command`, :class:`ReadingKind`, :class:`HomeReason`): a field
given the plain word is turned into its member (an unknown word is a ValueError), and the
journal keeps the plain word.

Vehicles are named by their fleet role (``uav1``, ``ugv2``...); a flight is
named by the integer id the machine gave it.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import ClassVar

__all__ = [
    # the vocabularies
    "Phase", "ProgressKind", "Command", "ReadingKind", "HomeReason",
    # events
    "FleetFound", "VehicleLost", "VehicleBack", "UploadDone", "CommandDone", "Progress",
    "Armed", "ReadingIn", "ReadingRefused", "VehicleSays", "WorldStepped", "TruthIs",
    "VerdictIs", "Operator", "TimerFired", "VehicleReport", "Resumed", "FenceDone",
    "FenceBreach", "BatteryIs", "PreflightDone",
    # actions
    "Upload", "UploadFence", "Arm", "Start", "SendHome", "SignalRound", "NeedTruth", "NeedVerdict",
    "Watch", "ReadingAccepted", "RoundBegins", "RoundEnds", "MissionEnded", "SwapPack",
    "CheckPreflight", "PreflightTable",
]


# ============================================================================ vocabularies


class Phase(enum.StrEnum):
    """The two phases of a round."""

    SENSING = "sensing"
    CLEANING = "cleaning"


class ProgressKind(enum.StrEnum):
    REACHED = "reached"  # the vehicle reached a mission item
    FINISHED = "finished"  # its mission is complete


class Command(enum.StrEnum):
    """The vehicle commands whose results come back as :class:`CommandDone`."""

    ARM = "arm"
    START = "start"
    HOME = "home"  # return to launch (:class:`SendHome`)


class ReadingKind(enum.StrEnum):
    HAZARD = "hazard"  # a UAV's hazard reading
    CLEANING = "cleaning"  # a rover's cleaning report (1 = hazard remains, 0 = safe)

    @property
    def phase(self) -> Phase:
        """The phase whose flights send this kind."""
        return Phase.SENSING if self is ReadingKind.HAZARD else Phase.CLEANING


class HomeReason(enum.StrEnum):
    """Why a vehicle is sent home (:class:`SendHome`)."""

    TIMEOUT = "timeout"  # its flight ran past its deadline
    RECALL = "recall"  # the operator recalled it
    ABORT = "abort"  # the operator aborted the mission


def _as_members(obj: object, **vocabularies: type[enum.Enum]) -> None:
    """Turn the named fields of a frozen dataclass into members of their enums."""
    for name, vocabulary in vocabularies.items():
        object.__setattr__(obj, name, vocabulary(getattr(obj, name)))


# ============================================================================ events


@dataclass(frozen=True)
class FleetFound:
    """Discovery ended: the fleet's roles as ``(name, sysid, kind)``, kind ``uav``/``ugv``."""

    KIND: ClassVar[str] = "fleet_found"
    vehicles: tuple[tuple[str, int, str], ...]


@dataclass(frozen=True)
class VehicleLost:
    """The vehicle's heartbeats stopped."""

    KIND: ClassVar[str] = "vehicle_lost"
    vehicle: str
    silent_for: float = 0.0


@dataclass(frozen=True)
class VehicleBack:
    """A lost vehicle heartbeats again."""

    KIND: ClassVar[str] = "vehicle_back"
    vehicle: str


@dataclass(frozen=True)
class UploadDone:
    """The result of an :class:`Upload`: the mission id and each site's stored seq on success."""

    KIND: ClassVar[str] = "upload_done"
    vehicle: str
    flight: int
    ok: bool
    retries: int = 0
    error: str = ""
    mission_id: int = 0
    site_seqs: tuple[tuple[int, int], ...] = ()  # (site, seq as stored on the vehicle)
    items: int = 0  # items on the vehicle


@dataclass(frozen=True)
class CommandDone:
    """The result of an :class:`Arm` (``arm``), :class:`Start` (``start``) or :class:`SendHome`."""

    KIND: ClassVar[str] = "command_done"
    vehicle: str
    flight: int
    command: Command
    ok: bool
    retries: int = 0
    error: str = ""

    def __post_init__(self) -> None:
        _as_members(self, command=Command)


@dataclass(frozen=True)
class Progress:
    """Mission progress of a vehicle: it ``reached`` item ``seq``, or its mission ``finished``."""

    KIND: ClassVar[str] = "progress"
    vehicle: str
    kind: ProgressKind
    seq: int

    def __post_init__(self) -> None:
        _as_members(self, kind=ProgressKind)


@dataclass(frozen=True)
class Armed:
    """The vehicle's heartbeat says armed or disarmed (fed when it changes)."""

    KIND: ClassVar[str] = "armed"
    vehicle: str
    armed: bool


@dataclass(frozen=True)
class ReadingIn:
    """An attributed reading (``hazard``) or cleaning report (``cleaning``, value 1 = remains)."""

    KIND: ClassVar[str] = "reading"
    vehicle: str
    kind: ReadingKind
    mission_id: int
    site: int
    value: float

    def __post_init__(self) -> None:
        _as_members(self, kind=ReadingKind)


@dataclass(frozen=True)
class ReadingRefused:
    """A reading message the link refused (not attributable, duplicate, malformed)."""

    KIND: ClassVar[str] = "reading_refused"
    count: int = 1


@dataclass(frozen=True)
class VehicleSays:
    """A vehicle's STATUSTEXT of severity WARNING or worse (``level`` warning/error)."""

    KIND: ClassVar[str] = "vehicle_says"
    vehicle: str
    level: str
    text: str


@dataclass(frozen=True)
class WorldStepped:
    """The result of a :class:`SignalRound` (``present`` False: no world to step)."""

    KIND: ClassVar[str] = "world_stepped"
    round: int
    ok: bool
    present: bool = True
    retries: int = 0


@dataclass(frozen=True)
class TruthIs:
    """The true hazards, answering :class:`NeedTruth` (rehearsal and headless only)."""

    KIND: ClassVar[str] = "truth"
    round: int
    phase: Phase
    hazard: tuple[float, ...]

    def __post_init__(self) -> None:
        _as_members(self, phase=Phase)


@dataclass(frozen=True)
class VerdictIs:
    """The external stop rule's answer to :class:`NeedVerdict`: is the mission done?"""

    KIND: ClassVar[str] = "verdict"
    round: int
    done: bool


@dataclass(frozen=True)
class Operator:
    """An operator command: ``pause``, ``resume``, ``abort`` or ``recall`` (with a vehicle).

    ``refused``: why the service refused it before the machine (an unknown action or
    vehicle, a malformed request); the machine then only reports it."""

    KIND: ClassVar[str] = "operator"
    action: str
    vehicle: str | None = None
    who: str = ""
    refused: str = ""


@dataclass(frozen=True)
class TimerFired:
    """The machine's :meth:`~planner.mission.machine.MissionRun.next_timer` came due."""

    KIND: ClassVar[str] = "timer"


@dataclass(frozen=True)
class VehicleReport:
    """What one vehicle says of itself when a mission is resumed (see :class:`Resumed`)."""

    vehicle: str
    present: bool
    armed: bool = False
    mission_id: int | None = None  # of the mission it holds (None: none, or not read)
    current_seq: int | None = None  # MISSION_CURRENT.seq
    finished: bool = False  # MISSION_CURRENT says the mission is complete


@dataclass(frozen=True)
class Resumed:
    """The planner was restarted on this journal; ``reports`` is every vehicle's state now."""

    KIND: ClassVar[str] = "resumed"
    reports: tuple[VehicleReport, ...]


@dataclass(frozen=True)
class FenceDone:
    """The result of an :class:`UploadFence`: the vehicle holds the scenario's geofence and
    rally points (``ok``; ``uploaded`` False: it held them already, a resume's check), with
    the number of FENCE and RALLY items it holds."""

    KIND: ClassVar[str] = "fence_done"
    vehicle: str
    ok: bool
    retries: int = 0
    error: str = ""
    uploaded: bool = True
    fence_items: int = 0
    rally_items: int = 0


@dataclass(frozen=True)
class FenceBreach:
    """The vehicle says it breached its geofence (``text``: how it said so); it is taking
    its firmware's fence action."""

    KIND: ClassVar[str] = "fence_breach"
    vehicle: str
    text: str = ""


@dataclass(frozen=True)
class BatteryIs:
    """A vehicle's pack as it reports it (fed when the percent or ``critical`` changes):
    ``pct`` remaining, ``time_left_s`` (None: the firmware does not say), ``critical``:
    its low-battery failsafe has tripped (or the pack failed)."""

    KIND: ClassVar[str] = "battery"
    vehicle: str
    pct: int
    time_left_s: float | None = None
    critical: bool = False


@dataclass(frozen=True)
class PreflightDone:
    """One vehicle's preflight check (:class:`CheckPreflight`): ``heard`` (a heartbeat),
    ``armable`` (its pre-arm check passes), ``gps_fix`` (GPS_RAW_INT fix type, 0: none
    heard), ``battery_pct`` (None: none heard), ``home_m`` (its home's distance from the
    scenario's, None: no home position)."""

    KIND: ClassVar[str] = "preflight_done"
    vehicle: str
    heard: bool
    armable: bool = False
    gps_fix: int = 0
    battery_pct: int | None = None
    home_m: float | None = None


# ============================================================================ actions


@dataclass(frozen=True)
class Upload:
    """Upload (and verify) ``vehicle``'s mission through ``sites`` (``loads`` for cleaning)."""

    KIND: ClassVar[str] = "upload"
    vehicle: str
    flight: int
    phase: Phase
    round: int
    sites: tuple[int, ...]
    loads: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        _as_members(self, phase=Phase)


@dataclass(frozen=True)
class UploadFence:
    """Give ``vehicle`` the scenario's geofence and rally points, verified by download
    (``check``: download first and upload only what differs; answered by
    :class:`FenceDone`)."""

    KIND: ClassVar[str] = "upload_fence"
    vehicle: str
    check: bool = False


@dataclass(frozen=True)
class Arm:
    KIND: ClassVar[str] = "arm"
    vehicle: str
    flight: int


@dataclass(frozen=True)
class Start:
    KIND: ClassVar[str] = "start"
    vehicle: str
    flight: int


@dataclass(frozen=True)
class SendHome:
    """Return to launch: ``reason`` is ``timeout`` (a flight past its deadline), ``recall``
    or ``abort`` (the operator's, for a vehicle that may be flying)."""

    KIND: ClassVar[str] = "send_home"
    vehicle: str
    reason: HomeReason

    def __post_init__(self) -> None:
        _as_members(self, reason=HomeReason)


@dataclass(frozen=True)
class SignalRound:
    """Tell the simulator's world that ``round`` begins (answered by :class:`WorldStepped`)."""

    KIND: ClassVar[str] = "signal_round"
    round: int


@dataclass(frozen=True)
class NeedTruth:
    """A strategy that uses the true hazards needs them (answered by :class:`TruthIs`)."""

    KIND: ClassVar[str] = "need_truth"
    round: int
    phase: Phase

    def __post_init__(self) -> None:
        _as_members(self, phase=Phase)


@dataclass(frozen=True)
class NeedVerdict:
    """The external stop rule must say whether the mission is done after ``round``."""

    KIND: ClassVar[str] = "need_verdict"
    round: int


@dataclass(frozen=True)
class Watch:
    """Attribute readings of ``mission_id`` from ``vehicle`` again (after a resume)."""

    KIND: ClassVar[str] = "watch"
    vehicle: str
    flight: int
    mission_id: int
    site_seqs: tuple[tuple[int, int], ...]


@dataclass(frozen=True)
class ReadingAccepted:
    """A reading or report became part of the mission (its value as the machine took it)."""

    KIND: ClassVar[str] = "reading_accepted"
    round: int
    phase: Phase
    vehicle: str
    site: int
    value: float

    def __post_init__(self) -> None:
        _as_members(self, phase=Phase)


@dataclass(frozen=True)
class RoundBegins:
    KIND: ClassVar[str] = "round_begins"
    round: int


@dataclass(frozen=True)
class RoundEnds:
    """Round ``round`` closed: readings and reports ingested (the record is the machine's)."""

    KIND: ClassVar[str] = "round_ends"
    round: int
    readings: int
    reports: int
    resolved: int
    remaining_belief: float


@dataclass(frozen=True)
class MissionEnded:
    """The mission is over: ``finished`` (the stop rule held), at T, aborted or failed."""

    KIND: ClassVar[str] = "mission_ended"
    termination_round: int
    finished: bool
    reason: str
    error: str = ""


@dataclass(frozen=True)
class SwapPack:
    """Have ``vehicle``'s pack swapped at home (the simulator's field team, or the
    operator); done when the vehicle reports a fresh pack (:class:`BatteryIs`)."""

    KIND: ClassVar[str] = "swap_pack"
    vehicle: str


@dataclass(frozen=True)
class CheckPreflight:
    """Check ``vehicle`` before round 1 (answered by :class:`PreflightDone`)."""

    KIND: ClassVar[str] = "check_preflight"
    vehicle: str


@dataclass(frozen=True)
class PreflightTable:
    """The preflight check's result: ``columns`` and one row per vehicle (its name, then
    one cell per column: ``ok`` or why not), ``ok``: every cell passed."""

    KIND: ClassVar[str] = "preflight_table"
    ok: bool
    columns: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
