"""``hazfleet sim`` and fleet_link's ``hazfleet mission upload`` against it.

The mission CLI runs its own event loop, so in-process runs happen in a worker
thread (``asyncio.to_thread``) while the fleet runs on the test's loop. The
``hazfleet sim`` process tests start the real script with ``--base-port 0``.
"""

import asyncio
import contextlib
import signal
import sys
from pathlib import Path

import pymap3d
import pytest

from fleet_link.firmware import ArduPilotFlavor, PX4Flavor
from fleet_link.geo import GeoPoint
from fleet_link.mission.items import MissionItem, missions_equal
from fleet_link.mission_files import MissionFile, read_mission_file, write_plan
from planner.cli import main as hazfleet_main
from sitl_sim.fleet import FleetOptions, SimFleet
from tests.sitl_sim.helpers import scenario

EXAMPLES = Path(__file__).resolve().parents[2] / "missions" / "examples"
SCRIPT = Path(sys.executable).with_name("hazfleet")
ROOT = Path(__file__).resolve().parents[2]


async def _upload(capsys, connect, sysid, path):
    argv = ["mission", "upload", "--connect", connect, "--sysid", str(sysid),
            "--heartbeat-timeout", "5", "--verify", str(path)]
    code = await asyncio.to_thread(hazfleet_main, argv)
    out, err = capsys.readouterr()
    return code, out.splitlines(), err.splitlines()


@pytest.mark.asyncio
@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
@pytest.mark.parametrize("kind,filename", [
    ("uav", "uav_survey_px4.plan"), ("uav", "uav_survey.waypoints"),
    ("ugv", "rover_cleaning_ardupilot.plan"), ("ugv", "rover_cleaning.waypoints"),
])
async def test_mission_upload_cli_against_the_sim(capsys, flavor, kind, filename):
    """``hazfleet mission upload --verify`` of each example file to a simulated vehicle of
    each flavour exits 0 with one line, and the vehicle stores the file's items."""
    path = EXAMPLES / filename
    async with SimFleet(scenario("[fleet]\nuavs = 1\nugvs = 1\n"),
                        FleetOptions(flavor=flavor, speedup=10.0)) as fleet:
        sysid = 1 if kind == "uav" else 2
        code, out, err = await _upload(capsys, fleet.connect(sysid), sysid, path)
        assert code == 0, err
        assert len(out) == 1 and err == [] and "verified" in out[0]
        assert f"({flavor})" in out[0]
        fl = PX4Flavor() if flavor == "px4" else ArduPilotFlavor()
        stored = fl.strip_download(fleet.vehicles[sysid].server.items())
        assert missions_equal(read_mission_file(path).items, stored)


@pytest.mark.asyncio
@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
async def test_mission_start_refused_for_range_names_the_vehicles_reason(tmp_path, capsys, flavor):
    """A mission beyond the UAV's range uploads, but ``hazfleet mission start`` exits 1
    with one line carrying the vehicle's own STATUSTEXT reason; a mission in range starts."""
    async with SimFleet(scenario("[fleet]\nuavs = 1\nugvs = 1\n"),
                        FleetOptions(flavor=flavor, speedup=10.0)) as fleet:
        home = fleet.vehicles[1].home
        lat, lon, _ = pymap3d.enu2geodetic(0.0, 1200.0, 0.0, *home)  # 2.4 km out and back
        far = (MissionItem.waypoint(0, home[0], home[1], 20.0, command=22),
               MissionItem.waypoint(1, float(lat), float(lon), 20.0),
               MissionItem(seq=2, frame=2, command=20))
        path = tmp_path / "far.plan"
        write_plan(path, MissionFile(items=far, home=GeoPoint(*home)))
        code, out, err = await _upload(capsys, fleet.connect(1), 1, path)
        assert code == 0, err
        argv = ["mission", "start", "--connect", fleet.connect(1), "--sysid", "1",
                "--heartbeat-timeout", "5"]
        code = await asyncio.to_thread(hazfleet_main, argv)
        out, err = capsys.readouterr()
        assert code == 1 and out == "" and len(err.splitlines()) == 1, err
        assert "MAV_RESULT_DENIED" in err and 'vehicle says "Mission exceeds range, rejected"' in err
        assert not fleet.vehicles[1].in_air

        lat, lon, _ = pymap3d.enu2geodetic(0.0, 300.0, 0.0, *home)
        near = far[:1] + (MissionItem.waypoint(1, float(lat), float(lon), 20.0),) + far[2:]
        write_plan(path, MissionFile(items=near, home=GeoPoint(*home)))
        code, out, err = await _upload(capsys, fleet.connect(1), 1, path)
        assert code == 0, err
        code = await asyncio.to_thread(hazfleet_main, argv)
        out, err = capsys.readouterr()
        assert code == 0, err
        assert out.startswith("started the mission on vehicle 1") and "says" not in out


def test_sim_bad_scenario_is_one_line_and_exit_2(tmp_path, capsys):
    """A missing or invalid scenario file: one line on stderr, exit status 2, nothing on stdout."""
    assert hazfleet_main(["sim", str(tmp_path / "missing.toml")]) == 2
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[fleet]\nuavs = 0\n')
    assert hazfleet_main(["sim", str(bad), "--base-port", "0"]) == 2
    assert hazfleet_main(["sim", str(bad).replace("bad", "missing"), "--speedup", "5000"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and len(err.splitlines()) == 3
    assert all(line.startswith("error: ") for line in err.splitlines())


async def _start_sim(*args):
    proc = await asyncio.create_subprocess_exec(
        str(SCRIPT), "sim", *args, stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE)
    return proc


async def _lines(proc, n, timeout=20.0):
    lines = []
    async with asyncio.timeout(timeout):
        while len(lines) < n:
            raw = await proc.stdout.readline()
            if not raw:
                break
            lines.append(raw.decode().strip())
    return lines


def _parse(line):
    return dict(part.split("=", 1) for part in line.split())


@pytest.mark.asyncio
@pytest.mark.parametrize("sig,extra", [(signal.SIGINT, []), (signal.SIGTERM, ["--flavor", "ardupilot"])])
async def test_hazfleet_sim_process_serves_uploads_and_exits_cleanly(tmp_path, capsys, sig, extra):
    """``hazfleet sim SCENARIO --base-port 0`` prints one line per vehicle (sysid, kind,
    flavour, udpout address) and one for the world, serves ``hazfleet mission upload``,
    and exits 0 on SIGINT / SIGTERM."""
    sc = tmp_path / "s.toml"
    sc.write_text('name = "cli"\n[fleet]\nuavs = 2\nugvs = 1\n')
    proc = await _start_sim(str(sc), "--base-port", "0", "--speedup", "20", "--seed", "3", *extra)
    try:
        lines = await _lines(proc, 4)
        assert len(lines) == 4, lines
        rows = [_parse(line) for line in lines]
        want_flavor = "ardupilot" if extra else None
        assert [(r["sysid"], r["kind"]) for r in rows] == [
            ("1", "uav"), ("2", "uav"), ("3", "ugv"), ("250", "world")]
        for r in rows[:3]:
            expected = want_flavor or ("px4" if r["kind"] == "uav" else "ardupilot")
            assert r["flavor"] == expected
            assert r["connect"].startswith("udpout:127.0.0.1:")
        assert "flavor" not in rows[3]
        code, out, err = await _upload(capsys, rows[1]["connect"], 2,
                                       EXAMPLES / "uav_survey_px4.plan")
        assert code == 0, err
        code, out, err = await _upload(capsys, rows[2]["connect"], 3,
                                       EXAMPLES / "rover_cleaning.waypoints")
        assert code == 0, err
    finally:
        if proc.returncode is None:
            proc.send_signal(sig)
        try:
            async with asyncio.timeout(10):
                rc = await proc.wait()
        except TimeoutError:
            proc.kill()
            await proc.wait()
            raise
        with contextlib.suppress(Exception):
            stderr = (await proc.stderr.read()).decode()
    assert rc == 0, stderr


def test_sim_fence_action_goes_to_every_vehicle_and_a_value_its_firmware_lacks_is_refused(
        capsys):
    """``--fence-action N``: every vehicle's GF_ACTION / FENCE_ACTION; a value one of the
    fleet's firmwares has no action for is one line naming it, exit 2."""
    from hazmodel.scenario import load_scenario
    from sitl_sim.fleet import FleetOptions, vehicle_configs

    plant = str(ROOT / "missions" / "examples" / "plant.toml")
    sc = load_scenario(plant)
    configs = vehicle_configs(sc, FleetOptions(fence_action=2))
    assert [c.fence_action for c in configs] == [2] * 4
    actions = {(c.flavor, c.kind.name): c.sim_flavor().fence_response(2) for c in configs}
    assert actions == {("px4", "COPTER"): "hold", ("ardupilot", "ROVER"): "hold"}
    # PX4 has 3 (return), ArduPilot's rovers do not
    assert hazfleet_main(["sim", plant, "--base-port", "0", "--fence-action", "3"]) == 2
    assert hazfleet_main(["sim", plant, "--base-port", "0", "--flavor", "px4",
                          "--fence-action", "4"]) == 2
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert out == "" and len(lines) == 2
    assert lines[0].startswith("error: --fence-action 3: FENCE_ACTION 3 is not a ardupilot "
                               "fence action (0 report, 1 return, 2 hold)")
    assert lines[1].startswith("error: --fence-action 4: GF_ACTION 4 is not a px4 fence action")
