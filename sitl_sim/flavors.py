"""What a simulated vehicle does differently per firmware: one :class:`SimFlavor` each.

fleet_link's :class:`~fleet_link.firmware.Flavor` (``SimFlavor.firmware``)
already holds the mission manager's behaviour (used by the composed
:class:`~fleet_link.mission.vehicle.VehicleMissionServer`) and HEARTBEAT.autopilot;
a SimFlavor adds how the rest of the simulated autopilot behaves. Every
difference is stated once, as a class attribute of :class:`PX4SimFlavor` or
:class:`ArduPilotSimFlavor`, so the vehicle's modules never ask which firmware
they run:

============================== ============================ ==============================
behaviour                      PX4                          ArduPilot
============================== ============================ ==============================
mode numbers (:mod:`.modes`)   PX4 (main, sub) for both     ArduCopter / ArduRover numbers
AUTOPILOT_VERSION sw version   1.15 (``1<<24 | 15<<16``)    4.5 (``4<<24 | 5<<16``)
a refused command              MAV_RESULT_DENIED            MAV_RESULT_FAILED
SET_MODE message acked as      MAV_CMD_DO_SET_MODE (176)    command 11 (SET_MODE's msg id)
MISSION_ITEM_REACHED copies    3                            1
MISSION_CURRENT.seq at the end count                        last seq (count - 1)
TAKEOFF param7                 AMSL                         relative to home
mode while a takeoff climbs    TAKEOFF                      GUIDED
mode after a takeoff           HOLD                         GUIDED
copter on the ground, AUTO     flies at once                waits for MISSION_START
copter after its mission       HOLD                         stays in AUTO (rover: HOLD)
fence breach action parameter  GF_ACTION, default 3 (RTL)   FENCE_ACTION, default 1 (RTL)
fence breach reported by       STATUSTEXT                   STATUSTEXT and FENCE_STATUS
============================== ============================ ==============================

The fence actions, by the parameter's value: PX4's GF_ACTION 0 none, 1 warning, 2 hold
(loiter), 3 return, 5 land (4, flight termination, is not simulated); ArduPilot's
FENCE_ACTION 0 report only, 1 return (RTL), 2 land (copter) / hold (rover). Return goes
to the nearest rally point or home (:meth:`sitl_sim.fence.FenceGuard.return_point`).

Look one up with :func:`sim_flavor_class` (by the firmware's name, as the
configuration spells it) and build it for a vehicle kind.
"""

from __future__ import annotations

from typing import ClassVar

from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.firmware import ArduPilotFlavor, Flavor, PX4Flavor, VehicleKind
from sitl_sim.modes import ARDUCOPTER_MODES, ARDUROVER_MODES, PX4_MODES, ModeTable, SimMode

__all__ = ["CAPABILITIES", "ArduPilotSimFlavor", "PX4SimFlavor", "SIM_FLAVORS", "SimFlavor", "sim_flavor_class"]

_M = mavlink2

#: MAVLink capabilities both firmwares announce in AUTOPILOT_VERSION.
CAPABILITIES = (
    _M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | _M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | _M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | _M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | _M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)


class SimFlavor:
    """The simulated autopilot's firmware behaviour for one vehicle kind.

    Class attributes are the firmware's constants (see the module table);
    the instance binds them to a :class:`~fleet_link.firmware.VehicleKind`.
    """

    #: fleet_link's flavour class (mission manager, HEARTBEAT.autopilot, name).
    firmware_class: ClassVar[type[Flavor]]
    #: Mode tables of a copter and of a rover.
    copter_modes: ClassVar[ModeTable]
    rover_modes: ClassVar[ModeTable]
    #: AUTOPILOT_VERSION.flight_sw_version.
    flight_sw_version: ClassVar[int]
    #: AUTOPILOT_VERSION.capabilities.
    capabilities: ClassVar[int] = CAPABILITIES
    #: MAV_RESULT of a command the vehicle refuses in its current state.
    refusal: ClassVar[int]
    #: COMMAND_ACK.command answering a SET_MODE message.
    set_mode_ack_command: ClassVar[int]
    #: MISSION_ITEM_REACHED copies per item (unless the configuration says otherwise).
    reached_repeats: ClassVar[int]
    #: True: MISSION_CURRENT.seq == count once complete; False: the last seq.
    complete_seq_is_count: ClassVar[bool]
    #: True: MAV_CMD_NAV_TAKEOFF param7 is AMSL; False: relative to home.
    takeoff_alt_amsl: ClassVar[bool]
    #: Mode while a MAV_CMD_NAV_TAKEOFF climbs, and once it is up.
    takeoff_mode: ClassVar[SimMode]
    after_takeoff_mode: ClassVar[SimMode]
    #: True: a copter on the ground in AUTO waits for MAV_CMD_MISSION_START.
    copter_waits_for_mission_start: ClassVar[bool]
    #: True: a copter switches to HOLD after its mission (rovers always do).
    copter_holds_after_mission: ClassVar[bool]
    #: The fence action parameter's name, its default, and what each value does
    #: ("none", "report", "hold", "return", "land") for a copter and a rover.
    fence_parameter: ClassVar[str]
    fence_action_default: ClassVar[int]
    copter_fence_actions: ClassVar[dict[int, str]]
    rover_fence_actions: ClassVar[dict[int, str]]
    #: True: the firmware sends FENCE_STATUS (ArduPilot); PX4 only says it in a STATUSTEXT.
    sends_fence_status: ClassVar[bool]
    #: BATTERY_STATUS.time_remaining estimated (PX4) or 0, unknown (ArduPilot)
    estimates_time_left: ClassVar[bool]
    #: The STATUSTEXT of a breach, by action.
    breach_texts: ClassVar[dict[str, str]]

    def __init__(self, kind: VehicleKind) -> None:
        self.kind = kind
        self.is_copter = kind is VehicleKind.COPTER
        self.firmware: Flavor = self.firmware_class()
        self.modes: ModeTable = self.copter_modes if self.is_copter else self.rover_modes

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.kind})"

    @property
    def name(self) -> str:
        """The firmware's name (as a configuration spells it)."""
        return self.firmware.name

    @property
    def autopilot(self) -> int:
        """HEARTBEAT.autopilot."""
        return self.firmware.autopilot

    @property
    def first_seq(self) -> int:
        """The first executable mission seq (1 where seq 0 is home)."""
        return 1 if self.firmware.seq0_is_home else 0

    @property
    def waits_for_mission_start(self) -> bool:
        """True when on the ground AUTO alone does not start the mission."""
        return self.is_copter and self.copter_waits_for_mission_start

    @property
    def mode_after_mission(self) -> SimMode | None:
        """The mode a vehicle drops into when its mission completes (``None``: stays)."""
        if self.copter_holds_after_mission or not self.is_copter:
            return SimMode.HOLD
        return None

    @property
    def fence_actions(self) -> dict[int, str]:
        """What each value of the fence action parameter does, for this vehicle kind."""
        return self.copter_fence_actions if self.is_copter else self.rover_fence_actions

    def fence_response(self, value: int | None) -> str:
        """What the fence action parameter ``value`` (None: the default) does on a breach
        (KeyError for a value the firmware does not have)."""
        return self.fence_actions[self.fence_action_default if value is None else value]

    def complete_seq(self, total: int) -> int:
        """MISSION_CURRENT.seq of a completed mission of ``total`` items."""
        return total if self.complete_seq_is_count else max(0, total - 1)

    def takeoff_target(self, param7: float, home_alt: float) -> float:
        """The climb (m above home) a finite MAV_CMD_NAV_TAKEOFF param7 asks for."""
        return param7 - home_alt if self.takeoff_alt_amsl else param7


class PX4SimFlavor(SimFlavor):
    """PX4 1.15."""

    firmware_class = PX4Flavor
    copter_modes = PX4_MODES
    rover_modes = PX4_MODES
    flight_sw_version = (1 << 24) | (15 << 16)
    refusal = _M.MAV_RESULT_DENIED
    set_mode_ack_command = _M.MAV_CMD_DO_SET_MODE
    reached_repeats = 3
    complete_seq_is_count = True
    takeoff_alt_amsl = True
    takeoff_mode = SimMode.TAKEOFF
    after_takeoff_mode = SimMode.HOLD
    copter_waits_for_mission_start = False
    copter_holds_after_mission = True
    fence_parameter = "GF_ACTION"
    fence_action_default = 3
    copter_fence_actions = {0: "none", 1: "report", 2: "hold", 3: "return", 5: "land"}
    rover_fence_actions = {0: "none", 1: "report", 2: "hold", 3: "return", 5: "land"}
    sends_fence_status = False
    estimates_time_left = True
    breach_texts = {"none": "", "report": "Geofence violated", "hold": "Geofence violated, holding",
                    "return": "Geofence violated, returning", "land": "Geofence violated, landing"}


class ArduPilotSimFlavor(SimFlavor):
    """ArduCopter / ArduRover 4.5."""

    firmware_class = ArduPilotFlavor
    copter_modes = ARDUCOPTER_MODES
    rover_modes = ARDUROVER_MODES
    flight_sw_version = (4 << 24) | (5 << 16)
    refusal = _M.MAV_RESULT_FAILED
    set_mode_ack_command = _M.MAVLINK_MSG_ID_SET_MODE  # 11
    reached_repeats = 1
    complete_seq_is_count = False
    takeoff_alt_amsl = False
    takeoff_mode = SimMode.GUIDED
    after_takeoff_mode = SimMode.GUIDED
    copter_waits_for_mission_start = True
    copter_holds_after_mission = False
    fence_parameter = "FENCE_ACTION"
    fence_action_default = 1
    copter_fence_actions = {0: "report", 1: "return", 2: "land"}
    rover_fence_actions = {0: "report", 1: "return", 2: "hold"}
    sends_fence_status = True
    estimates_time_left = False
    breach_texts = {"report": "Fence Breached", "hold": "Fence Breached: holding",
                    "return": "Fence Breached: RTL", "land": "Fence Breached: landing"}


#: The simulated firmwares by name.
SIM_FLAVORS: dict[str, type[SimFlavor]] = {
    cls.firmware_class.name: cls for cls in (PX4SimFlavor, ArduPilotSimFlavor)
}


def sim_flavor_class(name: str) -> type[SimFlavor]:
    """The SimFlavor class of the firmware called ``name`` (KeyError if none)."""
    return SIM_FLAVORS[name]
