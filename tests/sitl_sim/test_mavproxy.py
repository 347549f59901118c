"""MAVProxy, ArduPilot's own ground station, against the simulated ArduPilot vehicles.

A real peer on both sides of the mission protocol and of the QGC WPL 110 file
format: MAVProxy uploads our example ``.waypoints`` file to a simulated
ArduPilot copter and rover (``wp load``), and downloads a mission that
``hazfleet mission upload`` put there into a file of its own (``wp save``),
which fleet_link reads back.

MAVProxy's wheel depends on vtk, OpenCV and matplotlib (for its map and 3D
modules), over 150 MB that a headless ``wp`` session never imports; so the
``test`` extra carries the three small libraries the ``wp`` module needs, and
the first run installs the pinned MAVProxy wheel alone (``--no-deps``) into
``.cache/`` at the repo root, reused from then on.
"""

from __future__ import annotations

import asyncio
import fcntl
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from fleet_link.firmware import ArduPilotFlavor
from fleet_link.mission.items import missions_equal
from fleet_link.mission_files import read_mission_file
from planner.cli import main as hazfleet_main
from sitl_sim.fleet import FleetOptions, SimFleet
from tests.sitl_sim.helpers import scenario

MAVPROXY = "MAVProxy==1.8.75"
ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "missions" / "examples"
CACHE = ROOT / ".cache" / "mavproxy-1.8.75"


@pytest.fixture(scope="module")
def mavproxy_env() -> dict[str, str]:
    """The environment in which ``python -m MAVProxy.mavproxy`` runs (installing it once).

    The suite runs on two pytest-xdist workers, and both MAVProxy modules use this
    fixture: the install is made under a file lock, so the second worker waits for the
    first one's and uses it."""
    CACHE.parent.mkdir(parents=True, exist_ok=True)
    with open(CACHE.parent / (CACHE.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if not (CACHE / "MAVProxy" / "mavproxy.py").exists():
            tmp = CACHE.with_name(CACHE.name + ".partial")
            shutil.rmtree(tmp, ignore_errors=True)  # what an interrupted install left
            done = subprocess.run(
                [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(tmp),
                 MAVPROXY],
                capture_output=True, text=True, timeout=240)
            assert done.returncode == 0, f"could not install {MAVPROXY}: {done.stderr[-2000:]}"
            tmp.rename(CACHE)  # only a whole install is ever used
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(CACHE), os.environ.get("PYTHONPATH", "")])}


async def _mavproxy(env, tmp_path: Path, connect: str, sysid: int, command: str,
                    until: str | None, timeout: float = 30.0, modules: str = "wp") -> list[str]:
    """Run MAVProxy headless with one startup command; stop it once a line contains ``until``.

    With ``until`` None it runs for ``timeout`` and returns every line (for a
    check that something never comes).

    The startup command runs before MAVProxy has heard the vehicle, so the
    target is named (``--target-system``): without it MAVProxy sends the upload
    to system 0 and files the loaded items under system 0, then cannot answer
    the vehicle's requests once it has learnt sysid 1 (seen: the vehicle
    re-requests item 0 until it cancels).

    Returns MAVProxy's output lines. MAVProxy never exits by itself, so it is
    always terminated (killed if it does not stop), whatever happens.
    """
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "MAVProxy.mavproxy", f"--master={connect}",
        f"--target-system={sysid}", "--target-component=1", "--non-interactive",
        f"--default-modules={modules}", f"--state-basedir={tmp_path}", f"--cmd={command}",
        cwd=tmp_path, env=env, stdin=asyncio.subprocess.DEVNULL,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT)
    lines: list[str] = []
    try:
        async with asyncio.timeout(timeout):
            while True:
                raw = await proc.stdout.readline()
                if not raw:
                    break
                lines.append(raw.decode(errors="replace").rstrip())
                if until is not None and until in lines[-1]:
                    return lines
    except TimeoutError:
        pass
    finally:
        if proc.returncode is None:
            proc.terminate()
            try:
                await asyncio.wait_for(proc.wait(), 5.0)
            except TimeoutError:
                proc.kill()
                await proc.wait()
    if until is None:
        return lines
    raise AssertionError(f"MAVProxy never printed {until!r}; its output:\n" + "\n".join(lines[-40:]))


@pytest.mark.asyncio
@pytest.mark.timeout(120)
@pytest.mark.parametrize("sysid,filename", [(1, "uav_survey.waypoints"), (2, "rover_cleaning.waypoints")])
async def test_mavproxy_uploads_our_waypoints_file_to_the_ardupilot_sim(
        tmp_path, mavproxy_env, sysid, filename):
    """``wp load`` of our example file: MAVProxy gets MISSION_ACK ACCEPTED, and the simulated
    ArduPilot vehicle (a copter, a rover) holds exactly the file's items after its home
    at seq 0."""
    path = EXAMPLES / filename
    async with SimFleet(scenario("[fleet]\nuavs = 1\nugvs = 1\n"),
                        FleetOptions(flavor="ardupilot", speedup=5.0)) as fleet:
        lines = await _mavproxy(mavproxy_env, tmp_path, fleet.connect(sysid), sysid,
                                f"wp load {path}", "Got MISSION_ACK")
        assert "Got MISSION_ACK: TYPE_MISSION: ACCEPTED" in lines[-1]
        stored = fleet.vehicles[sysid].server.items()
        assert missions_equal(read_mission_file(path).items, ArduPilotFlavor().strip_download(stored))


@pytest.mark.asyncio
@pytest.mark.timeout(120)
async def test_mavproxy_downloads_what_hazfleet_uploaded_into_a_file_we_read(
        tmp_path, capsys, mavproxy_env):
    """``hazfleet mission upload`` of a .plan, then MAVProxy's ``wp save``: the WPL file
    MAVProxy writes reads back (fleet_link.mission_files) as the same mission, to the
    resolution MAVProxy writes (six decimals of a degree, 10 units of 1e-7 degree; ~11 cm)."""
    plan = EXAMPLES / "uav_survey_px4.plan"
    async with SimFleet(scenario("[fleet]\nuavs = 1\nugvs = 1\n"),
                        FleetOptions(flavor="ardupilot", speedup=5.0)) as fleet:
        argv = ["mission", "upload", "--connect", fleet.connect(1), "--sysid", "1",
                "--heartbeat-timeout", "5", str(plan)]
        assert await asyncio.to_thread(hazfleet_main, argv) == 0, capsys.readouterr().err
        saved = tmp_path / "from_mavproxy.waypoints"
        lines = await _mavproxy(mavproxy_env, tmp_path, fleet.connect(1), 1,
                                f"wp save {saved}", "Saved ")
        assert f"to {saved}" in lines[-1]
    got = read_mission_file(saved)
    assert missions_equal(read_mission_file(plan).items, got.items, position_tolerance=10)
    assert got.home is not None  # ArduPilot's seq 0, kept as the file's home line
