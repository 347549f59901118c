"""Tests for fleet_link.mission_files: QGC .plan and WPL 110 files."""

import json
from pathlib import Path

import pytest
from pymavlink import mavwp

from fleet_link.errors import FleetLinkError, MissionFileError
from fleet_link.firmware import VehicleKind
from fleet_link.geo import GeoPoint, sites_from_local_km
from fleet_link.mission.items import MissionItem
from fleet_link.mission_files import (
    MissionFile,
    plan_to_dict,
    read_mission_file,
    read_plan,
    read_waypoints,
    write_mission_file,
    write_plan,
    write_waypoints,
)
from fleet_link.routes import route_to_mission

HOME = GeoPoint(47.397742, 8.545594, 488.0)


def _mission() -> MissionFile:
    sites = sites_from_local_km({1: (0.0, 1.0), 2: (1.0, 1.0), 3: (-0.5, 0.2)}, HOME)
    uav = route_to_mission([1, 2, 3], sites, HOME, VehicleKind.COPTER)
    return MissionFile(items=uav.items, home=HOME, firmware_type=3, vehicle_type=2)


def test_plan_round_trip_identical(tmp_path):
    """A .plan written and read back is identical (items, home, metadata)."""
    mission = _mission()
    path = tmp_path / "m.plan"
    write_plan(path, mission)
    assert read_plan(path) == mission
    # and writing it again gives byte-identical JSON
    path2 = tmp_path / "m2.plan"
    write_plan(path2, read_plan(path))
    assert path.read_text() == path2.read_text()


def test_plan_json_structure(tmp_path):
    """The .plan has the QGC keys: fileType Plan, version 1, SimpleItems with 7 params in degrees."""
    data = plan_to_dict(_mission())
    assert data["fileType"] == "Plan" and data["version"] == 1
    assert set(data) >= {"geoFence", "rallyPoints", "mission", "groundStation"}
    first_wp = data["mission"]["items"][1]
    assert first_wp["type"] == "SimpleItem" and first_wp["frame"] == 3
    assert len(first_wp["params"]) == 7 and abs(first_wp["params"][4] - 47.4067) < 0.001
    assert data["mission"]["plannedHomePosition"] == [HOME.lat, HOME.lon, HOME.alt]
    assert [i["doJumpId"] for i in data["mission"]["items"]] == [1, 2, 3, 4, 5]


def test_plan_null_param_reads_as_nan(tmp_path):
    """QGC writes NaN params as null; they read back as NaN and are written as null again."""
    data = plan_to_dict(_mission())
    data["mission"]["items"][1]["params"][3] = None
    path = tmp_path / "n.plan"
    path.write_text(json.dumps(data))
    mission = read_plan(path)
    assert mission.items[1].param4 != mission.items[1].param4  # NaN
    assert plan_to_dict(mission)["mission"]["items"][1]["params"][3] is None


@pytest.mark.parametrize(
    "mutate,needle",
    [
        (lambda d: d.update(fileType="Fence"), "fileType"),
        (lambda d: d.update(version=7), "version"),
        (lambda d: d["mission"]["items"][0].update(type="ComplexItem"), "ComplexItem"),
        (lambda d: d["mission"]["items"][0].update(params=[0, 0]), "params"),
        (lambda d: d["mission"]["items"][1]["params"].__setitem__(4, 95.0), "latitude"),
        (lambda d: d["mission"]["items"][1].pop("command"), "command"),
    ],
)
def test_malformed_plan_typed_error(tmp_path, mutate, needle):
    """Malformed .plan content raises MissionFileError with a message naming the problem."""
    data = plan_to_dict(_mission())
    mutate(data)
    path = tmp_path / "bad.plan"
    path.write_text(json.dumps(data))
    with pytest.raises(MissionFileError, match=needle) as info:
        read_plan(path)
    assert isinstance(info.value, FleetLinkError) and "bad.plan" in str(info.value)


def test_plan_not_json_reports_line(tmp_path):
    """Invalid JSON gives a MissionFileError with the line number."""
    path = tmp_path / "x.plan"
    path.write_text('{\n "fileType": "Plan",\n oops\n}')
    with pytest.raises(MissionFileError) as info:
        read_plan(path)
    assert info.value.line == 3


def test_wpl_round_trip_and_mavwp(tmp_path):
    """A WPL file written by us reads back identically and loads in pymavlink's mavwp."""
    mission = _mission()
    path = tmp_path / "m.waypoints"
    write_waypoints(path, mission)
    back = read_waypoints(path)
    assert back.items == mission.items and back.home == mission.home
    loader = mavwp.MAVWPLoader()
    count = loader.load(str(path))
    assert count == len(mission.items) + 1  # line 0 is home
    assert loader.wp(0).x == pytest.approx(HOME.lat) and loader.wp(0).y == pytest.approx(HOME.lon)
    for item in mission.items:
        wp = loader.wp(item.seq + 1)
        assert wp.command == item.command
        if item.frame == 6:
            assert wp.frame == 3
            assert wp.x == pytest.approx(item.x / 1e7, abs=1e-7)
            assert wp.y == pytest.approx(item.y / 1e7, abs=1e-7)
            assert wp.z == pytest.approx(item.z)


def test_wpl_from_mavwp_loads(tmp_path):
    """A WPL file saved by pymavlink's mavwp (another writer) loads with the right items."""
    loader = mavwp.MAVWPLoader()
    from pymavlink.dialects.v20 import common as m2

    loader.add(m2.MAVLink_mission_item_message(1, 1, 0, 0, 16, 1, 1, 0, 0, 0, 0, 47.1, 8.2, 400, 0))
    loader.add(m2.MAVLink_mission_item_message(1, 1, 1, 3, 16, 0, 1, 2, 0, 0, 0, 47.11, 8.21, 30, 0))
    loader.add(m2.MAVLink_mission_item_message(1, 1, 2, 2, 20, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0))
    path = tmp_path / "pm.waypoints"
    loader.save(str(path))
    mission = read_mission_file(path)
    assert mission.home == GeoPoint(47.1, 8.2, 400.0)
    assert [it.command for it in mission.items] == [16, 20]
    assert mission.items[0] == MissionItem(
        seq=0, frame=6, command=16, param1=2.0, x=471100000, y=82100000, z=30.0
    )


@pytest.mark.parametrize(
    "text,line,needle",
    [
        ("QGC WPL 999\n", 1, "QGC WPL 110"),
        ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47\t8\t1\n", 2, "12"),
        ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47\t8\t1\t1\n2\t0\t3\t16\t0\t0\t0\t0\t47\t8\t1\t1\n", 3, "index"),
        ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47\t8\t1\t1\n1\t0\t3\t16\tx\t0\t0\t0\t47\t8\t1\t1\n", 3, "number"),
        ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47\t8\t1\t1\n1\t0\t3\t16\t0\t0\t0\t0\t97\t8\t1\t1\n", 3, "latitude"),
    ],
)
def test_malformed_wpl_gives_line_number(tmp_path, text, line, needle):
    """Malformed WPL raises MissionFileError carrying the 1-based line number of the problem."""
    path = tmp_path / "bad.waypoints"
    path.write_text(text)
    with pytest.raises(MissionFileError, match=needle) as info:
        read_waypoints(path)
    assert info.value.line == line
    assert f"bad.waypoints:{line}:" in str(info.value)


def test_unknown_suffix_rejected(tmp_path):
    """read/write_mission_file refuse an unknown suffix with a typed error."""
    with pytest.raises(MissionFileError, match="unknown mission file type"):
        write_mission_file(tmp_path / "m.kml", _mission())
    with pytest.raises(MissionFileError, match="cannot read"):
        read_mission_file(tmp_path / "missing.plan")


EXAMPLES = Path(__file__).resolve().parents[2] / "missions" / "examples"


def test_example_missions_load_validate_and_agree():
    """The shipped example missions read, validate, and each .plan matches its .waypoints
    twin; the team's-ground example's .plan (plant_area.plan: its geofence and rally points,
    read as the area in tests/hazmodel/test_ground_files.py) reads as a mission file too,
    one without mission items."""
    from fleet_link.routes import validate_items

    files = sorted(f for f in EXAMPLES.iterdir()
                   if f.suffix in (".plan", ".waypoints") and not f.name.startswith("plant"))
    assert len(files) == 4
    assert read_mission_file(EXAMPLES / "plant_area.plan").items == ()
    loaded = {f.name: read_mission_file(f) for f in files}
    for mission in loaded.values():
        validate_items(mission.items)
        assert mission.home == HOME
    assert loaded["uav_survey_px4.plan"].items == loaded["uav_survey.waypoints"].items
    assert loaded["rover_cleaning_ardupilot.plan"].items == loaded["rover_cleaning.waypoints"].items
    assert loaded["uav_survey_px4.plan"].items[0].command == 22
    assert {it.command for it in loaded["rover_cleaning.waypoints"].items} == {16, 183, 20}
