"""MAVProxy on one port hears a whole ``hazfleet sim --gcs`` fleet and uploads to the second vehicle.

``hazfleet sim`` (ArduPilot: two copters and a rover) runs with two ``--gcs`` ports:
MAVProxy listens on the first (``--master udpin:127.0.0.1:P``, as it listens for a
vehicle) and is driven on its stdin as a person would: it reports every vehicle
("Detected vehicle N:1"), ``vehicle 2`` picks the second one and ``wp load`` uploads our
example file to it. hazfleet's own ``mission download``, listening on the second port,
then finds the file's items on vehicle 2 and nothing on vehicle 1. With ``--signing-key``
the same holds for a MAVProxy given the passphrase, and a MAVProxy without it is answered
by nobody.

MAVProxy is installed as tests/sitl_sim/test_mavproxy.py does (its fixture).
"""

from __future__ import annotations

import asyncio
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from fleet_link.mission.items import missions_equal
from fleet_link.mission_files import read_mission_file
from tests.processes import stop
from tests.sitl_sim.test_mavproxy import EXAMPLES, mavproxy_env  # noqa: F401 (fixture)

SCRIPT = Path(sys.executable).with_name("hazfleet")
WAYPOINTS = EXAMPLES / "uav_survey.waypoints"


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class Sim:
    """``hazfleet sim`` of two ArduPilot copters and a rover, sending to two --gcs ports."""

    def __init__(self, tmp: Path, *extra: str) -> None:
        sc = tmp / "s.toml"
        sc.write_text('name = "s"\n[fleet]\nuavs = 2\nugvs = 1\n')
        self.ports = [_free_udp_port(), _free_udp_port()]
        self.proc = subprocess.Popen(
            [str(SCRIPT), "sim", str(sc), "--flavor", "ardupilot", "--base-port", "0",
             "--speedup", "5", *(f"--gcs=udpout:127.0.0.1:{p}" for p in self.ports), *extra],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines = [self.proc.stdout.readline().strip() for _ in range(6)]

    def stop(self) -> list[str]:
        out, err = stop(self.proc)
        assert self.proc.returncode == 0, err
        return out.splitlines()


class MAVProxy:
    """MAVProxy listening on one port, driven through its stdin; always stopped."""

    def __init__(self, env, tmp: Path, port: int, modules: str) -> None:
        self.args = (sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{port}",
                     f"--default-modules={modules}", f"--state-basedir={tmp}")
        self.env, self.tmp = env, tmp
        self.lines: list[str] = []

    async def __aenter__(self) -> MAVProxy:
        self.proc = await asyncio.create_subprocess_exec(
            *self.args, cwd=self.tmp, env=self.env, stdin=asyncio.subprocess.PIPE,
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT)
        return self

    async def __aexit__(self, *exc) -> None:
        proc = self.proc
        if proc.returncode is None:
            proc.stdin.close()  # end of input: MAVProxy exits
            try:
                await asyncio.wait_for(proc.wait(), 10.0)
            except TimeoutError:
                proc.kill()
                await proc.wait()

    async def type(self, line: str) -> None:
        self.proc.stdin.write(line.encode() + b"\n")
        await self.proc.stdin.drain()

    async def expect(self, *texts: str, timeout: float = 60.0) -> list[str]:
        """Read lines until each of ``texts`` has appeared in one; those lines."""
        found: dict[str, str] = {}
        try:
            async with asyncio.timeout(timeout):
                while len(found) < len(texts):
                    raw = await self.proc.stdout.readline()
                    if not raw:
                        break
                    line = raw.decode(errors="replace").rstrip()
                    self.lines.append(line)
                    found.update({t: line for t in texts if t in line and t not in found})
        except TimeoutError:
            pass
        missing = [t for t in texts if t not in found]
        assert not missing, f"MAVProxy never printed {missing}; its output:\n" + "\n".join(
            self.lines[-40:])
        return [found[t] for t in texts]

    async def lines_for(self, seconds: float) -> list[str]:
        """Everything it prints in the next ``seconds``."""
        out: list[str] = []
        try:
            async with asyncio.timeout(seconds):
                while raw := await self.proc.stdout.readline():
                    out.append(raw.decode(errors="replace").rstrip())
        except TimeoutError:
            pass
        self.lines += out
        return out


def _download(port: int, sysid: int, path: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(SCRIPT), "mission", "download", "--connect",
                           f"udpin:127.0.0.1:{port}", "--sysid", str(sysid), *extra, str(path)],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.asyncio
@pytest.mark.timeout(240)
async def test_mavproxy_on_one_port_lists_every_vehicle_and_uploads_to_the_second(
        tmp_path, mavproxy_env):  # noqa: F811
    sim = Sim(tmp_path)
    try:
        assert [line.split()[0] for line in sim.lines[4:]] == [
            f"gcs=udpout:127.0.0.1:{p}" for p in sim.ports], sim.lines
        assert all(" from=127.0.0.1:" in line for line in sim.lines[4:]), sim.lines
        async with MAVProxy(mavproxy_env, tmp_path, sim.ports[0], "wp") as mavproxy:
            detected = await mavproxy.expect("Detected vehicle 1:1", "Detected vehicle 2:1",
                                             "Detected vehicle 3:1")
            assert all(line.endswith("on link 0") for line in detected)  # one link, one port
            await mavproxy.type("vehicle 2")
            await mavproxy.expect("Set vehicle 2")
            await mavproxy.type(f"wp load {WAYPOINTS}")
            [ack] = await mavproxy.expect("Got MISSION_ACK")
            assert ack.endswith("TYPE_MISSION: ACCEPTED"), ack
        down = _download(sim.ports[1], 2, tmp_path / "two.waypoints")
        assert down.returncode == 0, down.stderr
        assert missions_equal(read_mission_file(WAYPOINTS).items,
                              read_mission_file(tmp_path / "two.waypoints").items,
                              position_tolerance=10)
        down = _download(sim.ports[1], 1, tmp_path / "one.waypoints")
        assert down.returncode == 0, down.stderr
        assert read_mission_file(tmp_path / "one.waypoints").items == ()  # untouched
    finally:
        out = sim.stop()
    counters = {line.split()[0]: dict(kv.split("=") for kv in line.split()[1:])
                for line in out if line.startswith("gcs=")}
    first = counters[f"gcs=udpout:127.0.0.1:{sim.ports[0]}"]
    assert int(first["routed"]) >= 8 and int(first["parse_errors"]) == 0, first


@pytest.mark.asyncio
@pytest.mark.timeout(240)
async def test_signing_holds_for_mavproxy_on_the_gcs_port(tmp_path, mavproxy_env):  # noqa: F811
    key = tmp_path / "fleet.key"
    key.write_text("PASS\n")
    sim = Sim(tmp_path, "--signing-key", str(key))
    try:
        async with MAVProxy(mavproxy_env, tmp_path, sim.ports[0], "wp,signing") as mavproxy:
            await mavproxy.expect("Detected vehicle 1:1", "Detected vehicle 2:1")
            await mavproxy.type("signing key PASS")
            await mavproxy.type("vehicle 2")
            await mavproxy.type(f"wp load {WAYPOINTS}")
            [ack] = await mavproxy.expect("Got MISSION_ACK")
            assert ack.endswith("TYPE_MISSION: ACCEPTED"), ack
        # without the key MAVProxy still hears the fleet, but nobody answers it
        async with MAVProxy(mavproxy_env, tmp_path, sim.ports[0], "wp") as mavproxy:
            await mavproxy.expect("Detected vehicle 2:1")
            await mavproxy.type("vehicle 2")
            await mavproxy.type("wp list")
            lines = await mavproxy.lines_for(8.0)
            assert not any("Requesting" in ln or ln.startswith("Saved ") for ln in lines), lines
        down = _download(sim.ports[1], 2, tmp_path / "two.waypoints", "--signing-key", str(key))
        assert down.returncode == 0, down.stderr
        assert len(read_mission_file(tmp_path / "two.waypoints").items) == len(
            read_mission_file(WAYPOINTS).items)
    finally:
        out = sim.stop()
    two = next(line for line in out if line.startswith("signing sysid=2 "))
    fields = dict(kv.split("=") for kv in two.split()[2:])
    assert int(fields["signed_ok"]) > 0 and int(fields["unsigned_dropped"]) > 0, two
