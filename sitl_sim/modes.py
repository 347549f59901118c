"""Flight modes of the simulated vehicles and how each firmware numbers them.

The simulator thinks in a handful of behaviours (:class:`SimMode`); the
firmware tables map them to HEARTBEAT ``custom_mode`` numbers and back:

============  =========================  ===============  ================
SimMode       PX4 (main, sub)            ArduCopter       ArduRover
============  =========================  ===============  ================
MANUAL        POSCTL (3, 0)              STABILIZE 0      MANUAL 0
HOLD          AUTO.LOITER (4, 3)         LOITER 5         HOLD 4
TAKEOFF       AUTO.TAKEOFF (4, 2)        (GUIDED 4)       --
MISSION       AUTO.MISSION (4, 4)        AUTO 3           AUTO 10
RTL           AUTO.RTL (4, 5)            RTL 6            RTL 11
LAND          AUTO.LAND (4, 6)           LAND 9           --
GUIDED        --                         GUIDED 4         GUIDED 15
============  =========================  ===============  ================

PX4 packs ``custom_mode`` as ``main << 16 | sub << 24`` (px4_custom_mode.h);
ArduPilot uses the mode number itself. A few more numbers are *accepted*
(and behave as the nearest SimMode): PX4 MANUAL/ALTCTL/STABILIZED -> MANUAL,
AUTO.READY -> HOLD; ArduCopter ALT_HOLD 2 / POSHOLD 16 / BRAKE 17 -> HOLD;
ArduRover STEERING 3 -> MANUAL, LOITER 5 -> HOLD, SMART_RTL 12 -> RTL.
"""

from __future__ import annotations

import enum

from fleet_link.firmware import VehicleKind

__all__ = ["SimMode", "encode_mode", "decode_mode", "mode_name"]


class SimMode(enum.Enum):
    """What the vehicle is doing, independent of firmware."""

    MANUAL = "manual"
    HOLD = "hold"
    TAKEOFF = "takeoff"
    MISSION = "mission"
    RTL = "rtl"
    LAND = "land"
    GUIDED = "guided"


def _px4(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


_PX4_ENCODE = {
    SimMode.MANUAL: _px4(3),
    SimMode.HOLD: _px4(4, 3),
    SimMode.TAKEOFF: _px4(4, 2),
    SimMode.MISSION: _px4(4, 4),
    SimMode.RTL: _px4(4, 5),
    SimMode.LAND: _px4(4, 6),
    SimMode.GUIDED: _px4(4, 3),  # PX4 holds after a takeoff command
}
_PX4_DECODE = {
    (1, 0): SimMode.MANUAL,
    (2, 0): SimMode.MANUAL,
    (3, 0): SimMode.MANUAL,
    (7, 0): SimMode.MANUAL,
    (4, 1): SimMode.HOLD,
    (4, 2): SimMode.TAKEOFF,
    (4, 3): SimMode.HOLD,
    (4, 4): SimMode.MISSION,
    (4, 5): SimMode.RTL,
    (4, 6): SimMode.LAND,
}
_COPTER_ENCODE = {
    SimMode.MANUAL: 0,
    SimMode.HOLD: 5,
    SimMode.TAKEOFF: 4,
    SimMode.MISSION: 3,
    SimMode.RTL: 6,
    SimMode.LAND: 9,
    SimMode.GUIDED: 4,
}
_COPTER_DECODE = {0: SimMode.MANUAL, 2: SimMode.HOLD, 3: SimMode.MISSION, 4: SimMode.GUIDED,
                  5: SimMode.HOLD, 6: SimMode.RTL, 9: SimMode.LAND, 16: SimMode.HOLD,
                  17: SimMode.HOLD}
_ROVER_ENCODE = {
    SimMode.MANUAL: 0,
    SimMode.HOLD: 4,
    SimMode.TAKEOFF: 4,
    SimMode.MISSION: 10,
    SimMode.RTL: 11,
    SimMode.LAND: 4,
    SimMode.GUIDED: 15,
}
_ROVER_DECODE = {0: SimMode.MANUAL, 3: SimMode.MANUAL, 4: SimMode.HOLD, 5: SimMode.HOLD,
                 10: SimMode.MISSION, 11: SimMode.RTL, 12: SimMode.RTL, 15: SimMode.GUIDED}

_NAMES = {
    "px4": {SimMode.MANUAL: "POSCTL", SimMode.HOLD: "AUTO.LOITER", SimMode.TAKEOFF: "AUTO.TAKEOFF",
            SimMode.MISSION: "AUTO.MISSION", SimMode.RTL: "AUTO.RTL", SimMode.LAND: "AUTO.LAND",
            SimMode.GUIDED: "AUTO.LOITER"},
    "copter": {SimMode.MANUAL: "STABILIZE", SimMode.HOLD: "LOITER", SimMode.TAKEOFF: "GUIDED",
               SimMode.MISSION: "AUTO", SimMode.RTL: "RTL", SimMode.LAND: "LAND",
               SimMode.GUIDED: "GUIDED"},
    "rover": {SimMode.MANUAL: "MANUAL", SimMode.HOLD: "HOLD", SimMode.TAKEOFF: "HOLD",
              SimMode.MISSION: "AUTO", SimMode.RTL: "RTL", SimMode.LAND: "HOLD",
              SimMode.GUIDED: "GUIDED"},
}


def _table(flavor: str, kind: VehicleKind) -> str:
    if flavor == "px4":
        return "px4"
    return "rover" if kind is VehicleKind.ROVER else "copter"


def encode_mode(flavor: str, kind: VehicleKind, mode: SimMode) -> int:
    """HEARTBEAT.custom_mode of ``mode`` on this firmware and vehicle kind."""
    table = _table(flavor, kind)
    if table == "px4":
        return _PX4_ENCODE[mode]
    return (_ROVER_ENCODE if table == "rover" else _COPTER_ENCODE)[mode]


def decode_mode(flavor: str, kind: VehicleKind, custom_mode: int) -> SimMode | None:
    """The SimMode a SET_MODE ``custom_mode`` selects, or ``None`` if the firmware has no such mode."""
    table = _table(flavor, kind)
    if table == "px4":
        main = (custom_mode >> 16) & 0xFF
        sub = (custom_mode >> 24) & 0xFF
        return _PX4_DECODE.get((main, sub if main == 4 else 0))
    return (_ROVER_DECODE if table == "rover" else _COPTER_DECODE).get(int(custom_mode))


def decode_set_mode_command(
    flavor: str, kind: VehicleKind, param1: float, param2: float, param3: float
) -> SimMode | None:
    """The SimMode selected by MAV_CMD_DO_SET_MODE params (custom flag in param1 required)."""
    if not int(param1) & 1:  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        return None
    if flavor == "px4":
        return decode_mode(flavor, kind, _px4(int(param2), int(param3)))
    return decode_mode(flavor, kind, int(param2))


def mode_name(flavor: str, kind: VehicleKind, mode: SimMode) -> str:
    """The firmware's name for ``mode`` (for logs and STATUSTEXT)."""
    return _NAMES[_table(flavor, kind)][mode]
