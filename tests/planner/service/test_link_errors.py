"""Link errors that name the cause: ``hazfleet run`` against a separate ``hazfleet sim`` whose
signing does not match the planner's (the vehicles sign and the planner has no key; the
planner has a key and the vehicles do not sign). Each exits 1 within the discovery timeout
with one line that says "signing" and what to do, leaves no journal behind, and the same
command run again with the signing right completes the mission.

A planner listening without a key (``udpin``) that hears vehicles which sign is refused
too, naming their sysids (in process, with a simulated fleet that sends to it).
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fleet_link.link import open_link
from fleet_link.signing import SigningConfig, passphrase_key
from hazmodel.scenario import load_scenario
from planner.service.config import ServiceConfig, ServiceError
from planner.service.discovery import find_roles
from planner.service.wiring import mission_fleet
from sitl_sim.fleet import FleetOptions, SimFleet
from tests.processes import stop
from tests.waiting import wait_until

ROOT = Path(__file__).resolve().parents[3]
TINY = """name = "tiny"
[sites]
count = 8
[fleet]
uavs = 1
ugvs = 1
[run]
max_rounds = 2
[routing.sensing]
iterations = 60
[routing.cleaning]
iterations = 20
"""


def _hazfleet(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "planner.cli", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


class Sim:
    """``hazfleet sim`` of the tiny scenario in its own process (two vehicles, the world)."""

    def __init__(self, scenario: Path, *extra: str) -> None:
        self.proc = _hazfleet("sim", str(scenario), "--base-port", "0", "--speedup", "500",
                              "--telemetry-hz", "10", *extra)
        lines = [self.proc.stdout.readline().strip() for _ in range(3)]
        self.connects = [ln.split("connect=")[1] for ln in lines if "connect=" in ln]
        assert len(self.connects) == 3, lines

    def args(self) -> list[str]:
        return [a for c in self.connects for a in ("--connect", c)]

    def stop(self) -> None:
        stop(self.proc, grace_s=20)


def _run(sim: Sim, scenario: Path, out: Path, *extra: str) -> tuple[int, str, str]:
    proc = _hazfleet("run", str(scenario), *sim.args(), "--time-scale", "500",
                     "--discovery-timeout", "4", "--zenoh-listen", "tcp/127.0.0.1:0",
                     "--out", str(out), *extra)
    try:
        out_text, err = proc.communicate(timeout=240)
    except subprocess.TimeoutExpired:
        proc.kill()
        out_text, err = proc.communicate()
        raise AssertionError(f"the run did not end: {err[-2000:]}") from None
    return proc.returncode, out_text, err


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture()
def files(tmp_path: Path) -> tuple[Path, Path]:
    scenario = tmp_path / "tiny.toml"
    scenario.write_text(TINY)
    key = tmp_path / "fleet.key"
    key.write_text("PASS\n")
    return scenario, key


@pytest.mark.timeout(400)
@pytest.mark.parametrize("who_signs", ["vehicles", "planner"])
def test_a_signing_mismatch_says_signing_leaves_no_journal_and_the_rerun_works(
        tmp_path, files, who_signs):
    """Vehicles signed, planner without a key: they answer nothing it sends, and it says
    nothing was heard and that signed vehicles need their key. Planner with a key, vehicles
    unsigned: it drops their packets and says so, by sysid. Either way exit 1, one line
    with "signing", no journal; then the same command with the signing right (the key
    added; --signing-key dropped) finishes the mission (exit 0)."""
    scenario, key = files
    keyed = ("--signing-key", str(key))
    sim = Sim(scenario, *(keyed if who_signs == "vehicles" else ()))
    out = tmp_path / "out"
    try:
        wrong, right = ((), keyed) if who_signs == "vehicles" else (keyed, ())
        code, _out, err = _run(sim, scenario, out, *wrong)
        assert code == 1, err
        line = _one_line(err)
        assert "found 0 UAV(s) and 0 rover(s) within 4 s" in line and "signing" in line
        if who_signs == "vehicles":
            assert "nothing heard on" in line and "pass the vehicles' --signing-key" in line
        else:
            assert "unsigned packets from sysids 1-2, 250 were dropped" in line
            assert "the vehicles do not sign" in line and "drop --signing-key" in line
        assert not out.exists() or not list(out.glob("journal.sqlite*")), list(out.iterdir())
        code, text, err = _run(sim, scenario, out, *right)
        assert code == 0, err[-2000:]
        assert "mission ended after round" in text
        assert (out / "journal.sqlite").exists()
        assert subprocess.run([sys.executable, "-m", "planner.cli", "replay",
                               str(out / "journal.sqlite"), *right], cwd=ROOT,
                              capture_output=True, timeout=120).returncode == 0
    finally:
        sim.stop()


@pytest.mark.asyncio
async def test_a_planner_without_a_key_that_hears_signing_vehicles_is_refused(tmp_path, files):
    """Vehicles that sign and send to a listening planner link without a key: they are
    heard (their packets taken unverified), but would drop every command it sends; discovery
    refuses at once, naming their sysids and the fix."""
    scenario_path, _key = files
    scenario = load_scenario(scenario_path)
    link = await open_link("udpin:127.0.0.1:0")
    signing = SigningConfig(passphrase_key("PASS"), time.time)
    try:
        opts = FleetOptions(speedup=50.0, signing=signing, remote=link.local_address)
        async with SimFleet(scenario, opts) as sim:
            positions = sim.world.world.positions_km
            config = ServiceConfig(world_sysid=250, discovery_timeout_s=20.0)
            fleet = mission_fleet(scenario, positions, [link], config)
            with pytest.raises(ServiceError) as caught:
                await find_roles(fleet, config, scenario)
            line = str(caught.value)
            assert "signed packets from sysids 1-2 that no key verifies" in line
            assert "signing" in line and "pass the vehicles' --signing-key" in line
            assert "\n" not in line
    finally:
        await link.close()


@pytest.mark.timeout(200)
def test_a_run_stopped_while_finding_its_fleet_leaves_no_journal(tmp_path, files):
    """Ctrl-C while ``hazfleet run`` still waits for its fleet (its journal created, no
    event in it; a discovery timeout of 120 s): it stops at once, exit 130, says where, and
    the journal and its -wal, -shm and -head are gone, so the same command can be run
    again."""
    scenario, _key = files
    out = tmp_path / "out"
    proc = _hazfleet("run", str(scenario), "--connect", "udpout:127.0.0.1:9",
                     "--discovery-timeout", "120", "--zenoh-listen", "tcp/127.0.0.1:0",
                     "--out", str(out))
    try:
        wait_until(lambda: (out / "journal.sqlite-head").exists(), 60.0, "the journal",
                   alive=lambda: None if proc.poll() is None else f"exit {proc.returncode}")
        proc.send_signal(signal.SIGINT)
        text, err = proc.communicate(timeout=60)
    finally:
        stop(proc)
    assert proc.returncode == 130, err[-2000:]
    assert "Traceback" not in err and "SIGINT: stopping" in err
    assert "interrupted in round 0, finding the fleet" in text
    assert "no journal: the mission never began" in text
    assert not list(out.glob("journal.sqlite*")), list(out.iterdir())
