"""MAVProxy's signing against ``hazfleet sim``: one passphrase serves both.

* ``signing key PASS`` in MAVProxy and ``hazfleet sim --signing-key FILE`` holding
  ``PASS``: MAVProxy loads a mission (``wp load``) and lists it (``wp list``);
  without the key its requests are dropped and it gets no answer (the vehicle sends
  nothing to a station it cannot verify).
* ``signing setup PASS`` provisions a keyless simulated vehicle (SETUP_SIGNING),
  after which MAVProxy's signed ``wp list`` is answered.

MAVProxy is installed as tests/sitl_sim/test_mavproxy.py does (its fixture).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.processes import stop
from tests.sitl_sim.test_mavproxy import EXAMPLES, mavproxy_env  # noqa: F401 (fixture)
from tests.sitl_sim.test_mavproxy import _mavproxy as mavproxy

SCRIPT = Path(sys.executable).with_name("hazfleet")
WAYPOINTS = EXAMPLES / "uav_survey.waypoints"


async def _mavproxy(env, tmp_path: Path, connect: str, command: str, until: str | None,
                    timeout: float = 30.0) -> list[str]:
    """MAVProxy headless with modules wp and signing, talking to system 1 (see
    test_mavproxy's helper: ``until`` None returns every line at ``timeout``)."""
    return await mavproxy(env, tmp_path, connect, 1, command, until, timeout,
                          modules="wp,signing")


class Sim:
    """``hazfleet sim`` (ArduPilot vehicles) in its own process."""

    def __init__(self, tmp: Path, *extra: str) -> None:
        sc = tmp / "s.toml"
        sc.write_text('name = "s"\n[fleet]\nuavs = 1\nugvs = 1\n')
        self.proc = subprocess.Popen(
            [str(SCRIPT), "sim", str(sc), "--flavor", "ardupilot", "--base-port", "0",
             "--speedup", "5", *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True)
        lines = [self.proc.stdout.readline().strip() for _ in range(3)]
        self.connect = lines[0].split("connect=")[1]

    def stop(self) -> dict[str, int]:
        """Stop it; the signing counters of sysid 1 it printed on exit."""
        out, err = stop(self.proc)
        assert self.proc.returncode == 0, err
        for line in out.splitlines():
            if line.startswith("signing sysid=1 "):
                return {k: int(v) for k, v in (kv.split("=") for kv in line.split()[2:])}
        return {}


@pytest.mark.asyncio
@pytest.mark.timeout(180)
async def test_mavproxy_with_the_passphrase_loads_and_lists_and_without_it_gets_nothing(
        tmp_path, mavproxy_env):  # noqa: F811
    key = tmp_path / "fleet.key"
    key.write_text("PASS\n")
    sim = Sim(tmp_path, "--signing-key", str(key))
    counts: dict[str, int] = {}
    try:
        lines = await _mavproxy(mavproxy_env, tmp_path, sim.connect,
                                f"signing key PASS;wp load {WAYPOINTS}", "Got MISSION_ACK")
        assert "Got MISSION_ACK: TYPE_MISSION: ACCEPTED" in lines[-1]
        lines = await _mavproxy(mavproxy_env, tmp_path, sim.connect, "signing key PASS;wp list",
                                "Saved ")
        n_items = len(WAYPOINTS.read_text().splitlines()) - 1  # QGC WPL header, home + items
        assert any(f"Requesting {n_items} waypoints" in ln for ln in lines), lines[-20:]
        # without the key: its requests are dropped (and it is sent nothing); it is given
        # the time of several heartbeats and re-requests
        lines = await _mavproxy(mavproxy_env, tmp_path, sim.connect, "wp list", None,
                                timeout=8.0)
        assert not any("Requesting" in ln for ln in lines), lines[-20:]
        assert not any(ln.startswith("Saved ") for ln in lines)
    finally:
        counts = sim.stop()
    assert counts["signed_ok"] > 0 and counts["unsigned_dropped"] > 0, counts


@pytest.mark.asyncio
@pytest.mark.timeout(180)
async def test_mavproxy_signing_setup_provisions_a_keyless_sim_vehicle(tmp_path, mavproxy_env):  # noqa: F811
    sim = Sim(tmp_path)
    counts: dict[str, int] = {}
    try:
        lines = await _mavproxy(mavproxy_env, tmp_path, sim.connect,
                                f"signing setup PASS;wp load {WAYPOINTS}", "Got MISSION_ACK")
        assert any("Sent secret_key" in ln for ln in lines)
        assert "ACCEPTED" in lines[-1]
        # from now on the vehicle holds the key: an unsigned MAVProxy gets no answer
        lines = await _mavproxy(mavproxy_env, tmp_path, sim.connect, "wp list", None,
                                timeout=8.0)
        assert not any("Requesting" in ln for ln in lines), lines[-20:]
        lines = await _mavproxy(mavproxy_env, tmp_path, sim.connect, "signing key PASS;wp list",
                                "Saved ")
    finally:
        counts = sim.stop()
    assert counts["keys_provisioned"] == 1 and counts["signed_ok"] > 0, counts
    assert counts["unsigned_dropped"] > 0, counts
