"""The simulator's firmware differences, each stated once in sitl_sim.flavors, and the
rule that nothing else in sitl_sim asks which firmware it runs."""

from __future__ import annotations

import ast
import typing
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as m2

from fleet_link.firmware import ArduPilotFlavor, PX4Flavor, VehicleKind
from sitl_sim.config import FLAVOR_NAMES, FlavorName, make_flavor, make_sim_flavor
from sitl_sim.errors import SimConfigError
from sitl_sim.flavors import SIM_FLAVORS, ArduPilotSimFlavor, PX4SimFlavor
from sitl_sim.modes import (
    ARDUCOPTER_MODES,
    ARDUROVER_MODES,
    PX4_MODES,
    SimMode,
    px4_custom_mode,
)
from sitl_sim.vehicle import SimVehicle
from tests.sitl_sim.bus import Bus, Ground, of_type
from tests.sitl_sim.helpers import command, copter, rover

COPTER, ROVER = VehicleKind.COPTER, VehicleKind.ROVER
SITL = Path(__file__).resolve().parents[2] / "sitl_sim"

# (what, PX4, ArduPilot): every firmware difference of the simulated autopilot, once.
TABLE = [
    ("firmware_class", PX4Flavor, ArduPilotFlavor),
    ("copter_modes", PX4_MODES, ARDUCOPTER_MODES),
    ("rover_modes", PX4_MODES, ARDUROVER_MODES),
    ("flight_sw_version", (1 << 24) | (15 << 16), (4 << 24) | (5 << 16)),
    ("refusal", m2.MAV_RESULT_DENIED, m2.MAV_RESULT_FAILED),
    ("set_mode_ack_command", m2.MAV_CMD_DO_SET_MODE, 11),
    ("reached_repeats", 3, 1),
    ("complete_seq_is_count", True, False),
    ("takeoff_alt_amsl", True, False),
    ("takeoff_mode", SimMode.TAKEOFF, SimMode.GUIDED),
    ("after_takeoff_mode", SimMode.HOLD, SimMode.GUIDED),
    ("copter_waits_for_mission_start", False, True),
    ("copter_holds_after_mission", True, False),
    ("fence_parameter", "GF_ACTION", "FENCE_ACTION"),
    ("fence_action_default", 3, 1),
    ("copter_fence_actions", {0: "none", 1: "report", 2: "hold", 3: "return", 5: "land"},
     {0: "report", 1: "return", 2: "land"}),
    ("rover_fence_actions", {0: "none", 1: "report", 2: "hold", 3: "return", 5: "land"},
     {0: "report", 1: "return", 2: "hold"}),
    ("sends_fence_status", False, True),
    ("estimates_time_left", True, False),
    ("breach_texts",
     {"none": "", "report": "Geofence violated", "hold": "Geofence violated, holding",
      "return": "Geofence violated, returning", "land": "Geofence violated, landing"},
     {"report": "Fence Breached", "hold": "Fence Breached: holding",
      "return": "Fence Breached: RTL", "land": "Fence Breached: landing"}),
]


@pytest.mark.parametrize(("what", "px4", "ardupilot"), TABLE, ids=[row[0] for row in TABLE])
def test_each_difference_is_one_class_attribute(what, px4, ardupilot):
    assert getattr(PX4SimFlavor, what) == px4
    assert getattr(ArduPilotSimFlavor, what) == ardupilot


def test_the_table_covers_every_firmware_constant():
    """Every class attribute a firmware sets is in TABLE (and the common ones are shared)."""
    for cls in (PX4SimFlavor, ArduPilotSimFlavor):
        own = {k for k in vars(cls) if not k.startswith("_")}
        assert own == {row[0] for row in TABLE}
    assert PX4SimFlavor.capabilities == ArduPilotSimFlavor.capabilities


@pytest.mark.parametrize(
    ("cls", "kind", "modes", "waits", "after", "end_seq", "climb", "first"),
    [
        (PX4SimFlavor, COPTER, PX4_MODES, False, SimMode.HOLD, 5, 22.0, 0),
        (PX4SimFlavor, ROVER, PX4_MODES, False, SimMode.HOLD, 5, 22.0, 0),
        (ArduPilotSimFlavor, COPTER, ARDUCOPTER_MODES, True, None, 4, 510.0, 1),
        (ArduPilotSimFlavor, ROVER, ARDUROVER_MODES, False, SimMode.HOLD, 4, 510.0, 1),
    ],
)
def test_flavor_bound_to_a_vehicle_kind(cls, kind, modes, waits, after, end_seq, climb, first):
    """How a mission starts and ends, MISSION_CURRENT at the end, the takeoff altitude
    (param7 510 with home at 488 m AMSL) and seq 0 as home, per firmware and kind."""
    fl = cls(kind)
    assert fl.modes is modes
    assert fl.waits_for_mission_start is waits
    assert fl.mode_after_mission is after
    assert fl.complete_seq(5) == end_seq and fl.complete_seq(0) == 0
    assert fl.takeoff_target(510.0, 488.0) == climb
    assert fl.first_seq == first
    assert fl.autopilot == cls.firmware_class.autopilot
    assert isinstance(fl.firmware, cls.firmware_class)


def test_config_looks_flavors_up_by_name():
    assert FLAVOR_NAMES == ("px4", "ardupilot") == typing.get_args(FlavorName)
    assert set(SIM_FLAVORS) == set(FLAVOR_NAMES)
    for name in FLAVOR_NAMES:
        fl = make_sim_flavor(name, COPTER)
        assert fl.name == name and isinstance(make_flavor(name), fl.firmware_class)
        assert copter(flavor=name).repeats_of_reached == fl.reached_repeats
        assert copter(flavor=name, reached_repeats=2).repeats_of_reached == 2
    with pytest.raises(SimConfigError):
        make_sim_flavor("betaflight", COPTER)
    with pytest.raises(SimConfigError):
        copter(flavor="betaflight")
    with pytest.raises(SimConfigError):
        make_flavor(["px4"])  # type: ignore[arg-type]


@pytest.mark.parametrize("table", [PX4_MODES, ARDUCOPTER_MODES, ARDUROVER_MODES],
                         ids=lambda t: t.label)
def test_mode_tables_decode_what_they_encode(table):
    """A HEARTBEAT custom_mode sent back in SET_MODE selects a mode encoded the same way;
    DO_SET_MODE params select the same modes, and only with the custom-mode flag."""
    for mode in SimMode:
        custom = table.encode(mode)
        back = table.decode(custom)
        assert back is not None and table.encode(back) == custom
        assert table.name(back) == table.name(mode)
        if table is PX4_MODES:
            params = ((custom >> 16) & 0xFF, (custom >> 24) & 0xFF)
        else:
            params = (custom, 0)
        assert table.decode_command(1, *params) is back
        assert table.decode_command(0, *params) is None
    assert table.decode(99 if table is not PX4_MODES else px4_custom_mode(9)) is None


def _rig(cfg):
    bus = Bus()
    vehicle = SimVehicle(cfg)
    bus.add(vehicle, cfg.sysid, 1)
    return bus, vehicle, bus.add(Ground(), 255, 190)


@pytest.mark.parametrize("name", FLAVOR_NAMES)
@pytest.mark.parametrize("make", [copter, rover], ids=["copter", "rover"])
def test_a_vehicle_behaves_as_its_flavor_says(name, make):
    """HEARTBEAT, AUTOPILOT_VERSION, a refused command and the SET_MODE ack come from the
    vehicle's SimFlavor."""
    cfg = make(flavor=name)
    bus, v, g = _rig(cfg)
    fl = v.sim_flavor
    assert isinstance(fl, SIM_FLAVORS[name]) and fl.kind is cfg.kind
    assert v.flavor is fl.firmware and v.flavor_name == name
    bus.run_until(0.5)
    hb = of_type(g, "HEARTBEAT")[-1][1]
    assert (hb.autopilot, hb.custom_mode) == (fl.autopilot, fl.modes.encode(SimMode.MANUAL))
    bus.send(g, command(cfg.sysid, m2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1))
    version = of_type(g, "AUTOPILOT_VERSION")[-1][1]
    assert (version.flight_sw_version, version.capabilities) == (fl.flight_sw_version,
                                                                 fl.capabilities)
    bus.send(g, command(cfg.sysid, m2.MAV_CMD_NAV_RETURN_TO_LAUNCH))  # disarmed: refused
    bus.send(g, m2.MAVLink_set_mode_message(cfg.sysid, 1, fl.modes.encode(SimMode.HOLD)))
    acks = [(m.command, m.result) for _, m in of_type(g, "COMMAND_ACK")]
    assert acks[-2:] == [(m2.MAV_CMD_NAV_RETURN_TO_LAUNCH, fl.refusal),
                         (fl.set_mode_ack_command, m2.MAV_RESULT_ACCEPTED)]
    assert v.mode is SimMode.HOLD


# -------------------------------------------------------------- source rules
_NAMES = {"px4", "ardupilot"}
# Where a firmware's name may be spelled: parsing a configuration (config.py, the CLI's
# choices). Reporting a name uses the configured string, never a literal.
_NAME_ALLOWED = {"config.py", "cli.py"}


def _sources() -> list[tuple[str, ast.AST]]:
    return [(p.name, ast.parse(p.read_text(), str(p))) for p in sorted(SITL.glob("*.py"))]


def _names_firmware(side: ast.AST) -> bool:
    return isinstance(side, ast.Attribute) and side.attr in ("flavor_name", "name")


def _is_name_value(side: ast.AST) -> bool:
    return (isinstance(side, ast.Constant) and isinstance(side.value, str)) or _names_firmware(side)


def _violations(filename: str, tree: ast.AST) -> list[tuple[str, int, str]]:
    """Firmware-name literals outside config parsing, and comparisons of a firmware's name."""
    found = []
    for node in ast.walk(tree):
        if (isinstance(node, ast.Constant) and isinstance(node.value, str)
                and node.value in _NAMES and filename not in _NAME_ALLOWED):
            found.append((filename, node.lineno, node.value))
        if isinstance(node, ast.Compare):
            sides = [node.left, *node.comparators]
            if any(_names_firmware(a) and _is_name_value(b)
                   for a in sides for b in sides if a is not b):
                found.append((filename, node.lineno, ast.unparse(node)))
    return found


def test_no_firmware_name_literal_outside_config_parsing():
    """No ``"px4"`` / ``"ardupilot"`` string (so no ``flavor == "px4"`` branch) in sitl_sim
    outside config parsing, and nothing compares ``flavor_name`` or a flavour's ``name``."""
    assert [v for name, tree in _sources() for v in _violations(name, tree)] == []


def test_the_source_rule_sees_the_branches_it_forbids():
    src = ('if self.flavor_name == "px4":\n    pass\n'
           'same = fl.name != other.name\n'
           'x = "ardupilot"\n')
    assert sorted(line for _, line, _ in _violations("vehicle.py", ast.parse(src))) == [1, 1, 3, 4]
    assert _violations("config.py", ast.parse('FlavorName = ("px4", "ardupilot")')) == []
    assert _violations("config.py", ast.parse('y = self.flavor_name == "px4"')) != []


def test_firmware_classes_are_named_only_in_flavors():
    """fleet_link's PX4Flavor / ArduPilotFlavor and the SimFlavor subclasses appear only in
    sitl_sim/flavors.py: no module picks behaviour by the class of its flavour."""
    banned = {"PX4Flavor", "ArduPilotFlavor", "PX4SimFlavor", "ArduPilotSimFlavor"}
    found = []
    for name, tree in _sources():
        if name == "flavors.py":
            continue
        for node in ast.walk(tree):
            ident = (node.id if isinstance(node, ast.Name)
                     else node.attr if isinstance(node, ast.Attribute)
                     else node.name if isinstance(node, ast.alias) else None)
            if ident in banned:
                found.append((name, getattr(node, "lineno", 0), ident))
    assert found == []
