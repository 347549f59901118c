"""Tests for ``hazfleet mission ...`` (fleet_link.cli) through planner.cli.main and the script.

The CLI runs its own event loop, so in-process runs happen in a worker thread
(``asyncio.to_thread``) while the vehicle shim (helper-1's VehicleMissionServer
on UDP, see conftest.UdpVehicle) runs on the test's loop.
"""

import asyncio
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink import mavutil

from fleet_link.firmware import ArduPilotFlavor, PX4Flavor
from fleet_link.geo import GeoPoint
from fleet_link.mission.items import MissionItem, missions_equal
from fleet_link.mission_files import MissionFile, read_plan, write_plan, write_waypoints
from planner.cli import main as hazfleet_main

HOME = GeoPoint(47.397742, 8.545594, 488.0)
SCRIPT = Path(sys.executable).with_name("hazfleet")


def _items(n):
    return tuple(MissionItem.waypoint(i, 47.3977 + i * 1e-4, 8.5456, 15.0 + i) for i in range(n))


async def _cli(capsys, *argv):
    """Run planner.cli.main in a thread; return (code, stdout lines, stderr lines)."""
    code = await asyncio.to_thread(hazfleet_main, ["mission", *argv])
    out, err = capsys.readouterr()
    return code, out.splitlines(), err.splitlines()


def _common(vehicle, *extra):
    host, port = vehicle.address
    return ["--connect", f"udpout:{host}:{port}", "--sysid", str(vehicle.sysid),
            "--heartbeat-timeout", "3", *extra]


@pytest.mark.asyncio
async def test_upload_plan_to_px4(tmp_path, capsys, udp_vehicles):
    """upload of a .plan exits 0, prints one line with the count and ACK; the vehicle holds it."""
    veh = await udp_vehicles(3, PX4Flavor(), None)
    path = tmp_path / "m.plan"
    write_plan(path, MissionFile(items=_items(5), home=HOME))
    code, out, err = await _cli(capsys, "upload", *_common(veh), str(path))
    assert code == 0, err
    assert len(out) == 1 and err == []
    assert "uploaded 5 items" in out[0] and "MAV_MISSION_ACCEPTED" in out[0]
    assert missions_equal(_items(5), veh.server.items())


@pytest.mark.asyncio
async def test_upload_waypoints_verify_to_ardupilot_rover(tmp_path, capsys, udp_vehicles):
    """A .waypoints upload with --verify to an ArduPilot rover puts home at seq 0, items after."""
    veh = await udp_vehicles(4, ArduPilotFlavor(), None, mav_type=10)
    path = tmp_path / "m.waypoints"
    write_waypoints(path, MissionFile(items=_items(4), home=HOME))
    code, out, err = await _cli(capsys, "upload", "--verify", *_common(veh), str(path))
    assert code == 0, err
    assert out[0].startswith("uploaded 4 items to vehicle 4 (ardupilot)") and "verified" in out[0]
    stored = veh.server.items()
    assert len(stored) == 5 and missions_equal(_items(4), ArduPilotFlavor().strip_download(stored))


@pytest.mark.asyncio
async def test_download_from_ardupilot_writes_plan(tmp_path, capsys, udp_vehicles):
    """download writes the vehicle's mission (without ArduPilot's home item) to a .plan."""
    veh = await udp_vehicles(5, ArduPilotFlavor(), None)
    veh.server.load(ArduPilotFlavor().prepare_upload(_items(3), (HOME.lat, HOME.lon, HOME.alt)))
    path = tmp_path / "down.plan"
    code, out, err = await _cli(capsys, "download", *_common(veh), str(path))
    assert code == 0, err
    assert out == [f"downloaded 3 items from vehicle 5 (ardupilot) to {path}"]
    got = read_plan(path)
    assert missions_equal(_items(3), got.items)
    assert got.home.lat == pytest.approx(HOME.lat, abs=1e-7) and got.firmware_type == 3


@pytest.mark.asyncio
async def test_clear_and_tlog(tmp_path, capsys, udp_vehicles):
    """clear exits 0 and empties the mission; --tlog records a file pymavlink reads."""
    veh = await udp_vehicles(6, PX4Flavor(), None)
    veh.server.load(_items(3))
    tlog = tmp_path / "c.tlog"
    code, out, err = await _cli(capsys, "clear", *_common(veh, "--tlog", str(tlog)))
    assert code == 0, err
    assert out == ["cleared the mission on vehicle 6 (px4): ACK MAV_MISSION_ACCEPTED"]
    assert veh.server.items() == ()
    conn = mavutil.mavlink_connection(str(tlog))
    types = set()
    while (m := conn.recv_match()) is not None:
        types.add(m.get_type())
    conn.close()
    assert {"MISSION_CLEAR_ALL", "MISSION_ACK", "HEARTBEAT"} <= types


@pytest.mark.asyncio
async def test_start_ardupilot_copter_sequence(capsys, udp_vehicles):
    """start on an ArduPilot copter: arm, DO_SET_MODE AUTO (3), MISSION_START; exit 0."""
    veh = await udp_vehicles(7, ArduPilotFlavor(), None, mav_type=2)
    code, out, err = await _cli(capsys, "start", *_common(veh))
    assert code == 0, err
    cmds = [(c.command, c.param1, c.param2) for c in veh.commands]
    assert cmds == [(400, 1.0, 0.0), (176, 1.0, 3.0), (300, 0.0, 0.0)]
    assert out[0].startswith("started the mission on vehicle 7 (ardupilot)")


@pytest.mark.asyncio
async def test_start_refused_exits_1(capsys, udp_vehicles):
    """A vehicle refusing the arm command makes start exit 1 with one line naming the result."""
    veh = await udp_vehicles(8, PX4Flavor(), None, refuse_commands=True)
    code, out, err = await _cli(capsys, "start", *_common(veh))
    assert code == 1 and out == [] and len(err) == 1
    assert "MAV_RESULT_DENIED" in err[0]


@pytest.mark.asyncio
async def test_upload_refused_by_vehicle_exits_1(tmp_path, capsys, udp_vehicles):
    """PX4 refuses DO_SPRAYER (216): exit 1, the ACK named, the old mission kept."""
    veh = await udp_vehicles(9, PX4Flavor(), None)
    veh.server.load(_items(2))
    bad = (*_items(2), MissionItem(seq=2, frame=2, command=216, param1=1))
    path = tmp_path / "bad.plan"
    write_plan(path, MissionFile(items=bad, home=HOME))
    code, out, err = await _cli(capsys, "upload", *_common(veh, "--timeout", "0.3"), str(path))
    assert code == 1 and len(err) == 1 and out == []
    assert "MAV_MISSION_UNSUPPORTED" in err[0]
    assert missions_equal(_items(2), veh.server.items())


def test_bad_files_and_arguments_exit_2(tmp_path, capsys):
    """A malformed file or a bad sysid/URL exits 2 with one clear line, before any network I/O."""
    wpl = tmp_path / "bad.waypoints"
    wpl.write_text("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47\t8\t1\n")
    assert hazfleet_main(["mission", "upload", "--connect", "udpout:127.0.0.1:9", str(wpl)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and "bad.waypoints:2:" in err
    assert hazfleet_main(["mission", "clear", "--connect", "udpout:127.0.0.1:9", "--sysid", "0"]) == 2
    out, err = capsys.readouterr()
    assert err.strip() == "error: system id 0 is outside 1..255"
    assert hazfleet_main(["mission", "clear", "--connect", "tcp:1.2.3.4:5"]) == 2
    assert "unsupported scheme" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        hazfleet_main(["mission", "upload", "--connect", "udpout:127.0.0.1:9"])  # no FILE
    assert info.value.code == 2


def test_script_no_heartbeat_exits_1():
    """The installed hazfleet script exits 1 with one line when no heartbeat arrives in time."""
    quiet = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    quiet.bind(("127.0.0.1", 0))
    try:
        port = quiet.getsockname()[1]
        proc = subprocess.run(
            [str(SCRIPT), "mission", "clear", "--connect", f"udpout:127.0.0.1:{port}",
             "--heartbeat-timeout", "0.3"],
            capture_output=True, text=True, timeout=60,
        )
    finally:
        quiet.close()
    assert proc.returncode == 1
    assert proc.stdout == "" and proc.stderr.splitlines() == [
        "failed: no heartbeat from any vehicle within 0.3 s"
    ]


def _free_udp_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.mark.asyncio
async def test_upload_and_start_on_mavsdk_vehicle(tmp_path, capsys, mavsdk_vehicles):
    """CLI on udpin: a MAVSDK (generic) vehicle gets the .waypoints mission; start exits 0."""
    port = _free_udp_port()
    veh = await mavsdk_vehicles(17, port)
    path = tmp_path / "m.waypoints"
    write_waypoints(path, MissionFile(items=_items(3), home=HOME))
    conn = ["--connect", f"udpin:127.0.0.1:{port}", "--heartbeat-timeout", "5"]
    code, out, err = await _cli(capsys, "upload", *conn, str(path))
    assert code == 0, err
    assert out == [
        "uploaded 3 items to vehicle 17 (generic, px4 behaviour): ACK MAV_MISSION_ACCEPTED"
    ]
    await veh.wait_for(lambda: len(veh.incoming) == 1)
    assert [it.x for it in veh.incoming[0].mission_items] == [it.x for it in _items(3)]
    code, out, err = await _cli(capsys, "start", *conn, "--sysid", "17")
    assert code == 0, err
    assert out[0].startswith("started the mission on vehicle 17")
