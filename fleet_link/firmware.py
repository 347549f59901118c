"""Firmware flavours: what differs between PX4 and ArduPilot, one class per firmware.

A :class:`Flavor` answers two kinds of question:

* **Ground side** -- how to talk to a vehicle running this firmware:
  :meth:`Flavor.prepare_upload` (shape a user's mission for it),
  :meth:`Flavor.strip_download` (turn a download back into user terms),
  :meth:`Flavor.auto_mode` / :meth:`Flavor.set_mode_params` (AUTO/Mission mode),
  :meth:`Flavor.mission_start_steps` (how to start a mission).
* **Vehicle side** -- how the firmware's mission manager behaves, used by
  :class:`fleet_link.mission.vehicle.VehicleMissionServer` (and the in-repo
  SITL simulator): re-request period and give-up, wrong-seq items, atomic or
  in-place uploads, which frames it accepts per command, seq 0 as home,
  busy answers.

Pick the class from HEARTBEAT.autopilot with :func:`flavor_for_autopilot`.

The behaviours follow ``docs/mavlink-conventions.md`` and the firmware sources
(PX4 ``mavlink_mission.cpp``, ArduPilot ``MissionItemProtocol.cpp``):

========================== ============================== ===================================
behaviour                  PX4                            ArduPilot
========================== ============================== ===================================
HEARTBEAT.autopilot        12                             3
seq 0                      first real item                home (reads back the vehicle's home)
re-request / give-up       0.25 s / 5 s idle, no ACK      1 s / 8 s idle, ACK OPERATION_CANCELLED
wrong-seq item             ignored                        ACK INVALID_SEQUENCE, transfer goes on
atomic upload              yes (inactive slot, swapped)   no (truncate to count, then replace
                                                          item by item)
DO_* / RTL frame           MAV_FRAME_MISSION (2) only;    any accepted frame
                           in a global frame: UNSUPPORTED
frames accepted            0, 3, 5, 6 (positional), 2     0, 3, 5, 6, 10, 11, 2
other frames               UNSUPPORTED_FRAME              UNSUPPORTED_FRAME
DO_SPRAYER (216)           UNSUPPORTED                    UNSUPPORTED unless ``has_sprayer``
second uploader while busy ACK ERROR                      ACK DENIED
download while busy        ACK ERROR                      ACK DENIED
duplicate last item after  ACK ACCEPTED again             ACK ERROR (no transfer)
completion
frames reported back       _INT twins (5, 6)              legacy numbers (0, 3, 10)
AUTO mode (HEARTBEAT)      custom_mode = 4<<16 | 4<<24    Copter 3, Rover 10
mission start              mode switch to Mission (also   Copter: AUTO + MISSION_START;
                           accepts MAV_CMD_MISSION_START) Rover: AUTO
mission message to         ignored (CHECK_SYSID_COMPID_   handled (MAVLink_routing treats
target_system 0            MISSION wants its own sysid)   0 as broadcast, for us too)
========================== ============================== ===================================

Documented simplifications of the vehicle models: PX4 answers a second
uploader's MISSION_COUNT with MAV_MISSION_ERROR addressed to *that* uploader
(the real one addresses its current partner); a repeated MISSION_COUNT from
the current partner mid-transfer is ignored by the PX4 model (the real one
answers ERROR once an item has arrived) and restarts the ArduPilot one (as the
real one does). Items are stored as received, not re-encoded as PX4 does.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.errors import UnknownFirmwareError
from fleet_link.mission.items import MissionItem, renumber

__all__ = [
    "ArduPilotFlavor",
    "Flavor",
    "ModeSpec",
    "PX4Flavor",
    "VehicleKind",
    "flavor_for_autopilot",
]

_M = mavlink2
MAV_CMD_DO_SPRAYER = 216  # ardupilotmega dialect; not in common


def _cmds(*names: str) -> frozenset[int]:
    """Command numbers of the named MAV_CMD_* that exist in the common dialect."""
    return frozenset(getattr(_M, n) for n in names if hasattr(_M, n))


class VehicleKind(enum.Enum):
    """What a vehicle is, from HEARTBEAT.type."""

    COPTER = "copter"
    ROVER = "rover"

    @classmethod
    def from_mav_type(cls, mav_type: int) -> VehicleKind | None:
        """COPTER for multirotors (2 quad, 3 coaxial, 4 heli, 13 hexa, 14 octo, 15 tri),
        ROVER for a ground rover (10), ``None`` otherwise."""
        if mav_type in (
            _M.MAV_TYPE_QUADROTOR,
            _M.MAV_TYPE_COAXIAL,
            _M.MAV_TYPE_HELICOPTER,
            _M.MAV_TYPE_HEXAROTOR,
            _M.MAV_TYPE_OCTOROTOR,
            _M.MAV_TYPE_TRICOPTER,
        ):
            return cls.COPTER
        if mav_type == _M.MAV_TYPE_GROUND_ROVER:
            return cls.ROVER
        return None


@dataclass(frozen=True)
class ModeSpec:
    """A flight mode as HEARTBEAT reports it (base_mode, custom_mode)."""

    base_mode: int
    custom_mode: int
    name: str = ""


class Flavor:
    """Base class of the firmware flavours (see the module docstring's table).

    Instances are cheap and immutable in practice; class attributes hold the
    firmware's constants.
    """

    name: ClassVar[str] = "generic"
    #: HEARTBEAT.autopilot value.
    autopilot: ClassVar[int] = _M.MAV_AUTOPILOT_GENERIC
    #: Vehicle re-sends its MISSION_REQUEST after this many seconds without the item.
    rerequest_period: ClassVar[float] = 0.25
    #: Vehicle abandons an upload after this many seconds without an item.
    upload_idle_timeout: ClassVar[float] = 5.0
    #: ACK sent to the uploader when the vehicle abandons on timeout (None: silent).
    timeout_ack: ClassVar[int | None] = None
    #: ACK for a wrong-seq item during an upload (None: ignore it).
    wrong_seq_ack: ClassVar[int | None] = None
    #: ACK answering a MISSION_COUNT/REQUEST_LIST from another peer during an upload.
    busy_ack: ClassVar[int] = _M.MAV_MISSION_ERROR
    #: True: the new mission replaces the old only when complete (inactive slot).
    atomic_upload: ClassVar[bool] = True
    #: True: seq 0 of mission_type 0 is the home position, never executed.
    seq0_is_home: ClassVar[bool] = False
    #: True: a repeated last item after completion is answered ACCEPTED again.
    reack_last_item: ClassVar[bool] = False
    #: Frames accepted at all (others: UNSUPPORTED_FRAME).
    accepted_frames: ClassVar[frozenset[int]] = frozenset({0, 2, 3, 5, 6})
    #: Largest mission accepted (MISSION_COUNT beyond: NO_SPACE).
    max_items: ClassVar[int] = 500
    #: True: mission messages to target_system 0 (broadcast) are handled as addressed to us.
    accepts_broadcast_system: ClassVar[bool] = False

    def __init__(self, *, legacy_requests: bool = False) -> None:
        #: Vehicle side: request items with legacy MISSION_REQUEST instead of _INT.
        self.legacy_requests = legacy_requests

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"

    # ------------------------------------------------------------ vehicle side
    def check_item(self, item: MissionItem) -> int:
        """MAV_MISSION_RESULT the vehicle gives an uploaded item (ACCEPTED if stored)."""
        if item.frame not in self.accepted_frames:
            return _M.MAV_MISSION_UNSUPPORTED_FRAME
        return _M.MAV_MISSION_ACCEPTED

    def report_frame(self, frame: int) -> int:
        """The frame number the vehicle reports for a stored item on download."""
        return frame

    # --------------------------------------------------------------- modes
    def auto_mode(self, kind: VehicleKind) -> ModeSpec:
        """HEARTBEAT (base_mode, custom_mode) of AUTO/Mission mode for ``kind``."""
        raise NotImplementedError

    def set_mode_params(self, kind: VehicleKind) -> tuple[float, float, float]:
        """param1..3 of MAV_CMD_DO_SET_MODE selecting AUTO/Mission for ``kind``."""
        raise NotImplementedError

    def is_auto(self, base_mode: int, custom_mode: int, kind: VehicleKind) -> bool:
        """True when a HEARTBEAT's mode is this firmware's AUTO/Mission mode."""
        spec = self.auto_mode(kind)
        return bool(base_mode & _M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) and (
            custom_mode == spec.custom_mode
        )

    def mission_start_steps(self, kind: VehicleKind) -> tuple[str, ...]:
        """Commands that start an uploaded mission, in order, after arming.

        Each step is ``"set_mode"`` (MAV_CMD_DO_SET_MODE to :meth:`set_mode_params`)
        or ``"mission_start"`` (MAV_CMD_MISSION_START).
        """
        raise NotImplementedError

    # ------------------------------------------------------------ ground side
    def prepare_upload(
        self, items: Sequence[MissionItem], home: tuple[float, float, float] | None = None
    ) -> tuple[MissionItem, ...]:
        """Shape a user's mission (seq from 0) for this firmware; renumbers it."""
        return renumber(items)

    def strip_download(self, items: Sequence[MissionItem]) -> tuple[MissionItem, ...]:
        """Turn a downloaded mission back into the user's terms (inverse of prepare)."""
        return renumber(items)


class PX4Flavor(Flavor):
    """PX4 (HEARTBEAT.autopilot 12): atomic uploads, MAV_FRAME_MISSION for DO_*/RTL."""

    name = "px4"
    autopilot = _M.MAV_AUTOPILOT_PX4
    rerequest_period = 0.25
    upload_idle_timeout = 5.0
    timeout_ack = None
    wrong_seq_ack = None
    busy_ack = _M.MAV_MISSION_ERROR
    atomic_upload = True
    seq0_is_home = False
    reack_last_item = True
    accepted_frames = frozenset(
        {
            _M.MAV_FRAME_GLOBAL,
            _M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
            _M.MAV_FRAME_GLOBAL_INT,
            _M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            _M.MAV_FRAME_MISSION,
        }
    )

    #: PX4 main mode AUTO and its sub mode MISSION (px4_custom_mode.h).
    MAIN_MODE_AUTO = 4
    SUB_MODE_AUTO_MISSION = 4

    #: Commands PX4 accepts in a global (positional) frame.
    GLOBAL_COMMANDS: ClassVar[frozenset[int]] = _cmds(
        "MAV_CMD_NAV_WAYPOINT",
        "MAV_CMD_NAV_LOITER_UNLIM",
        "MAV_CMD_NAV_LOITER_TIME",
        "MAV_CMD_NAV_LAND",
        "MAV_CMD_NAV_TAKEOFF",
        "MAV_CMD_NAV_LOITER_TO_ALT",
        "MAV_CMD_NAV_ROI",
        "MAV_CMD_DO_SET_ROI",
        "MAV_CMD_DO_SET_ROI_LOCATION",
        "MAV_CMD_NAV_VTOL_TAKEOFF",
        "MAV_CMD_NAV_VTOL_LAND",
        "MAV_CMD_CONDITION_GATE",
        "MAV_CMD_NAV_FENCE_RETURN_POINT",
        "MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION",
        "MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION",
        "MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION",
        "MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION",
        "MAV_CMD_NAV_RALLY_POINT",
    )
    #: Commands PX4 accepts in MAV_FRAME_MISSION (the DO_* and RTL family).
    MISSION_FRAME_COMMANDS: ClassVar[frozenset[int]] = _cmds(
        "MAV_CMD_DO_JUMP",
        "MAV_CMD_NAV_ROI",
        "MAV_CMD_DO_SET_ROI",
        "MAV_CMD_DO_CHANGE_SPEED",
        "MAV_CMD_DO_SET_HOME",
        "MAV_CMD_DO_SET_SERVO",
        "MAV_CMD_DO_LAND_START",
        "MAV_CMD_DO_TRIGGER_CONTROL",
        "MAV_CMD_DO_DIGICAM_CONTROL",
        "MAV_CMD_DO_MOUNT_CONFIGURE",
        "MAV_CMD_DO_MOUNT_CONTROL",
        "MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW",
        "MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE",
        "MAV_CMD_SET_CAMERA_FOCUS",
        "MAV_CMD_IMAGE_START_CAPTURE",
        "MAV_CMD_IMAGE_STOP_CAPTURE",
        "MAV_CMD_VIDEO_START_CAPTURE",
        "MAV_CMD_VIDEO_STOP_CAPTURE",
        "MAV_CMD_DO_CONTROL_VIDEO",
        "MAV_CMD_DO_SET_CAM_TRIGG_DIST",
        "MAV_CMD_OBLIQUE_SURVEY",
        "MAV_CMD_DO_SET_CAM_TRIGG_INTERVAL",
        "MAV_CMD_SET_CAMERA_MODE",
        "MAV_CMD_SET_CAMERA_ZOOM",
        "MAV_CMD_DO_VTOL_TRANSITION",
        "MAV_CMD_NAV_DELAY",
        "MAV_CMD_NAV_RETURN_TO_LAUNCH",
        "MAV_CMD_DO_SET_ROI_WPNEXT_OFFSET",
        "MAV_CMD_DO_SET_ROI_NONE",
        "MAV_CMD_CONDITION_DELAY",
        "MAV_CMD_CONDITION_DISTANCE",
    )

    def check_item(self, item: MissionItem) -> int:
        """PX4's ``parse_mavlink_mission_item``: frame first, then the command for it.

        A DO_* or RTL item in a global frame is MAV_MISSION_UNSUPPORTED (3) --
        PX4 only knows those commands in MAV_FRAME_MISSION -- and a frame
        outside 0/2/3/5/6 is MAV_MISSION_UNSUPPORTED_FRAME (2).
        """
        if item.frame in (
            _M.MAV_FRAME_GLOBAL,
            _M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
            _M.MAV_FRAME_GLOBAL_INT,
            _M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        ):
            ok = item.command in self.GLOBAL_COMMANDS
        elif item.frame == _M.MAV_FRAME_MISSION:
            ok = item.command in self.MISSION_FRAME_COMMANDS
        else:
            return _M.MAV_MISSION_UNSUPPORTED_FRAME
        return _M.MAV_MISSION_ACCEPTED if ok else _M.MAV_MISSION_UNSUPPORTED

    def report_frame(self, frame: int) -> int:
        """PX4 in int mode reports global items as 5/6."""
        return {0: 5, 3: 6}.get(frame, frame)

    def auto_mode(self, kind: VehicleKind) -> ModeSpec:
        """AUTO/MISSION: custom_mode packs main mode in bits 16-23, sub mode in 24-31."""
        custom = (self.MAIN_MODE_AUTO << 16) | (self.SUB_MODE_AUTO_MISSION << 24)
        return ModeSpec(_M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom, "AUTO.MISSION")

    def set_mode_params(self, kind: VehicleKind) -> tuple[float, float, float]:
        """DO_SET_MODE: base mode custom-enabled, main mode 4 (AUTO), sub mode 4 (MISSION)."""
        return (
            float(_M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
            float(self.MAIN_MODE_AUTO),
            float(self.SUB_MODE_AUTO_MISSION),
        )

    def mission_start_steps(self, kind: VehicleKind) -> tuple[str, ...]:
        """PX4 starts the mission by switching to Mission mode (once armed)."""
        return ("set_mode",)

    def needs_mission_frame(self, command: int) -> bool:
        """True for commands PX4 accepts only in MAV_FRAME_MISSION (DO_*, RTL, delays)."""
        return command in self.MISSION_FRAME_COMMANDS and command not in self.GLOBAL_COMMANDS

    def prepare_upload(
        self, items: Sequence[MissionItem], home: tuple[float, float, float] | None = None
    ) -> tuple[MissionItem, ...]:
        """Renumber, and force MAV_FRAME_MISSION on DO_* and RTL items."""
        out = []
        for item in items:
            if self.needs_mission_frame(item.command) and item.frame != _M.MAV_FRAME_MISSION:
                item = item.replace(frame=_M.MAV_FRAME_MISSION)
            out.append(item)
        return renumber(out)


class ArduPilotFlavor(Flavor):
    """ArduPilot (HEARTBEAT.autopilot 3): home at seq 0, in-place uploads."""

    name = "ardupilot"
    autopilot = _M.MAV_AUTOPILOT_ARDUPILOTMEGA
    rerequest_period = 1.0
    upload_idle_timeout = 8.0
    timeout_ack = _M.MAV_MISSION_OPERATION_CANCELLED
    wrong_seq_ack = _M.MAV_MISSION_INVALID_SEQUENCE
    busy_ack = _M.MAV_MISSION_DENIED
    atomic_upload = False
    seq0_is_home = True
    reack_last_item = False
    accepts_broadcast_system = True
    accepted_frames = frozenset(
        {
            _M.MAV_FRAME_GLOBAL,
            _M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
            _M.MAV_FRAME_GLOBAL_INT,
            _M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            _M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
            _M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
            _M.MAV_FRAME_MISSION,
        }
    )
    max_items = 700

    #: ArduCopter and Rover AUTO mode numbers (custom_mode).
    COPTER_AUTO = 3
    ROVER_AUTO = 10

    def __init__(self, *, legacy_requests: bool = False, has_sprayer: bool = False) -> None:
        super().__init__(legacy_requests=legacy_requests)
        #: Vehicle side: a sprayer is fitted, so DO_SPRAYER items are accepted.
        self.has_sprayer = has_sprayer

    def __repr__(self) -> str:
        return f"ArduPilotFlavor(has_sprayer={self.has_sprayer})"

    def check_item(self, item: MissionItem) -> int:
        """Any accepted frame for any command; DO_SPRAYER only with a sprayer."""
        if item.frame not in self.accepted_frames:
            return _M.MAV_MISSION_UNSUPPORTED_FRAME
        if item.command == MAV_CMD_DO_SPRAYER and not self.has_sprayer:
            return _M.MAV_MISSION_UNSUPPORTED
        return _M.MAV_MISSION_ACCEPTED

    def report_frame(self, frame: int) -> int:
        """ArduPilot reports the legacy global frame numbers even in MISSION_ITEM_INT."""
        return {5: 0, 6: 3, 11: 10}.get(frame, frame)

    def auto_mode(self, kind: VehicleKind) -> ModeSpec:
        """Copter AUTO = 3, Rover AUTO = 10, with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED."""
        number = self.ROVER_AUTO if kind is VehicleKind.ROVER else self.COPTER_AUTO
        return ModeSpec(_M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number, "AUTO")

    def set_mode_params(self, kind: VehicleKind) -> tuple[float, float, float]:
        """DO_SET_MODE: base mode custom-enabled, param2 the mode number."""
        return (
            float(_M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
            float(self.auto_mode(kind).custom_mode),
            0.0,
        )

    def mission_start_steps(self, kind: VehicleKind) -> tuple[str, ...]:
        """Copter: AUTO then MISSION_START (it waits on the ground); Rover: AUTO starts it."""
        if kind is VehicleKind.ROVER:
            return ("set_mode",)
        return ("set_mode", "mission_start")

    @staticmethod
    def home_item(home: tuple[float, float, float] | None, *, seq: int = 0) -> MissionItem:
        """The seq-0 home item: NAV_WAYPOINT in MAV_FRAME_GLOBAL at (lat, lon, alt AMSL)."""
        lat, lon, alt = home if home is not None else (0.0, 0.0, 0.0)
        return MissionItem.waypoint(seq, lat, lon, alt, frame=_M.MAV_FRAME_GLOBAL)

    def prepare_upload(
        self, items: Sequence[MissionItem], home: tuple[float, float, float] | None = None
    ) -> tuple[MissionItem, ...]:
        """Insert the home placeholder at seq 0 and renumber the user's items from 1.

        ArduPilot keeps its own home whatever the placeholder says. Fence and
        rally missions (mission_type != 0) have no home item.
        """
        items = tuple(items)
        if items and items[0].mission_type != 0:
            return renumber(items)
        return renumber((self.home_item(home), *items))

    def strip_download(self, items: Sequence[MissionItem]) -> tuple[MissionItem, ...]:
        """Drop the home item (seq 0 of a mission) and renumber from 0."""
        items = tuple(items)
        if items and items[0].mission_type == 0 and items[0].seq == 0:
            items = items[1:]
        return renumber(items)


_BY_AUTOPILOT: dict[int, type[Flavor]] = {
    PX4Flavor.autopilot: PX4Flavor,
    ArduPilotFlavor.autopilot: ArduPilotFlavor,
}


def flavor_for_autopilot(autopilot: int, *, default: Flavor | None = None) -> Flavor:
    """The flavour for a HEARTBEAT.autopilot value (12 PX4, 3 ArduPilot).

    Raises:
        UnknownFirmwareError: for any other value, unless ``default`` is given
            (e.g. ``PX4Flavor()`` for MAVSDK's generic autopilot 0, whose
            mission server behaves like PX4's).
    """
    cls = _BY_AUTOPILOT.get(autopilot)
    if cls is not None:
        return cls()
    if default is not None:
        return default
    raise UnknownFirmwareError(f"no firmware flavour for MAV_AUTOPILOT {autopilot}")
