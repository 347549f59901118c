"""Flight modes of the simulated vehicles and how each firmware numbers them.

The simulator thinks in a handful of behaviours (:class:`SimMode`); a
:class:`ModeTable` per firmware and vehicle kind maps them to HEARTBEAT
``custom_mode`` numbers and back (which table a vehicle uses is its
:class:`~sitl_sim.flavors.SimFlavor`'s business):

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

PX4 packs ``custom_mode`` as ``main << 16 | sub << 24`` (px4_custom_mode.h)
and MAV_CMD_DO_SET_MODE carries main and sub in param2 and param3; ArduPilot
uses the mode number itself (param2). A few more numbers are *accepted* (and
behave as the nearest SimMode): PX4 MANUAL/ALTCTL/STABILIZED -> MANUAL,
AUTO.READY -> HOLD; ArduCopter ALT_HOLD 2 / POSHOLD 16 / BRAKE 17 -> HOLD;
ArduRover STEERING 3 -> MANUAL, LOITER 5 -> HOLD, SMART_RTL 12 -> RTL.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping

__all__ = [
    "ARDUCOPTER_MODES",
    "ARDUROVER_MODES",
    "PX4_MODES",
    "ModeTable",
    "PX4ModeTable",
    "SimMode",
    "px4_custom_mode",
]


class SimMode(enum.Enum):
    """What the vehicle is doing, independent of firmware."""

    MANUAL = "manual"
    HOLD = "hold"
    TAKEOFF = "takeoff"
    MISSION = "mission"
    RTL = "rtl"
    LAND = "land"
    GUIDED = "guided"


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's HEARTBEAT.custom_mode of a (main, sub) mode."""
    return (main << 16) | (sub << 24)


class ModeTable:
    """One firmware's modes for one vehicle kind: ``custom_mode`` <-> :class:`SimMode`, names.

    The base class numbers modes plainly (ArduPilot): ``custom_mode`` is the
    mode number, and MAV_CMD_DO_SET_MODE carries it in param2.
    """

    def __init__(self, label: str, encode: Mapping[SimMode, int],
                 decode: Mapping[int, SimMode], names: Mapping[SimMode, str]) -> None:
        self.label = label
        self._encode = dict(encode)
        self._decode = dict(decode)
        self._names = dict(names)

    def __repr__(self) -> str:
        return f"<ModeTable {self.label}>"

    def encode(self, mode: SimMode) -> int:
        """HEARTBEAT.custom_mode of ``mode``."""
        return self._encode[mode]

    def decode(self, custom_mode: int) -> SimMode | None:
        """The SimMode a SET_MODE ``custom_mode`` selects (``None``: no such mode)."""
        return self._decode.get(int(custom_mode))

    def command_custom_mode(self, param2: float, param3: float) -> int:
        """The ``custom_mode`` that MAV_CMD_DO_SET_MODE's param2/param3 stand for."""
        return int(param2)

    def decode_command(self, param1: float, param2: float, param3: float) -> SimMode | None:
        """The SimMode selected by MAV_CMD_DO_SET_MODE params (custom flag in param1 required)."""
        if not int(param1) & 1:  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            return None
        return self.decode(self.command_custom_mode(param2, param3))

    def name(self, mode: SimMode) -> str:
        """The firmware's name for ``mode`` (for logs and events)."""
        return self._names[mode]


class PX4ModeTable(ModeTable):
    """PX4's (main, sub) modes: the sub mode only counts for main mode AUTO (4)."""

    def decode(self, custom_mode: int) -> SimMode | None:
        main = (custom_mode >> 16) & 0xFF
        sub = (custom_mode >> 24) & 0xFF
        return self._decode.get(px4_custom_mode(main, sub if main == 4 else 0))

    def command_custom_mode(self, param2: float, param3: float) -> int:
        return px4_custom_mode(int(param2), int(param3))


_P = px4_custom_mode

PX4_MODES = PX4ModeTable(
    "PX4",
    encode={
        SimMode.MANUAL: _P(3),
        SimMode.HOLD: _P(4, 3),
        SimMode.TAKEOFF: _P(4, 2),
        SimMode.MISSION: _P(4, 4),
        SimMode.RTL: _P(4, 5),
        SimMode.LAND: _P(4, 6),
        SimMode.GUIDED: _P(4, 3),  # PX4 holds after a takeoff command
    },
    decode={
        _P(1): SimMode.MANUAL,
        _P(2): SimMode.MANUAL,
        _P(3): SimMode.MANUAL,
        _P(7): SimMode.MANUAL,
        _P(4, 1): SimMode.HOLD,
        _P(4, 2): SimMode.TAKEOFF,
        _P(4, 3): SimMode.HOLD,
        _P(4, 4): SimMode.MISSION,
        _P(4, 5): SimMode.RTL,
        _P(4, 6): SimMode.LAND,
    },
    names={SimMode.MANUAL: "POSCTL", SimMode.HOLD: "AUTO.LOITER",
           SimMode.TAKEOFF: "AUTO.TAKEOFF", SimMode.MISSION: "AUTO.MISSION",
           SimMode.RTL: "AUTO.RTL", SimMode.LAND: "AUTO.LAND", SimMode.GUIDED: "AUTO.LOITER"},
)

ARDUCOPTER_MODES = ModeTable(
    "ArduCopter",
    encode={SimMode.MANUAL: 0, SimMode.HOLD: 5, SimMode.TAKEOFF: 4, SimMode.MISSION: 3,
            SimMode.RTL: 6, SimMode.LAND: 9, SimMode.GUIDED: 4},
    decode={0: SimMode.MANUAL, 2: SimMode.HOLD, 3: SimMode.MISSION, 4: SimMode.GUIDED,
            5: SimMode.HOLD, 6: SimMode.RTL, 9: SimMode.LAND, 16: SimMode.HOLD,
            17: SimMode.HOLD},
    names={SimMode.MANUAL: "STABILIZE", SimMode.HOLD: "LOITER", SimMode.TAKEOFF: "GUIDED",
           SimMode.MISSION: "AUTO", SimMode.RTL: "RTL", SimMode.LAND: "LAND",
           SimMode.GUIDED: "GUIDED"},
)

ARDUROVER_MODES = ModeTable(
    "ArduRover",
    encode={SimMode.MANUAL: 0, SimMode.HOLD: 4, SimMode.TAKEOFF: 4, SimMode.MISSION: 10,
            SimMode.RTL: 11, SimMode.LAND: 4, SimMode.GUIDED: 15},
    decode={0: SimMode.MANUAL, 3: SimMode.MANUAL, 4: SimMode.HOLD, 5: SimMode.HOLD,
            10: SimMode.MISSION, 11: SimMode.RTL, 12: SimMode.RTL, 15: SimMode.GUIDED},
    names={SimMode.MANUAL: "MANUAL", SimMode.HOLD: "HOLD", SimMode.TAKEOFF: "HOLD",
           SimMode.MISSION: "AUTO", SimMode.RTL: "RTL", SimMode.LAND: "HOLD",
           SimMode.GUIDED: "GUIDED"},
)
