"""The pytest plugin (sitl_sim/testing.py) and the fleet it hands out (sitl_sim/harness.py).

* Found by pytest through the ``pytest11`` entry point of the *installed* distribution:
  the package is installed (not editable) into a temporary prefix, and a project outside
  the repository, with a fresh interpreter environment that sees no other copy of
  hazfleet, runs the documented example (tests/sitl_sim/test_plugin_example.py) there;
  the same run fails once the entry point, or the module, is taken out of that install.
* Eight vehicles start and stop leaving no thread, socket or process behind (counted in
  /proc), and the fixture stops every fleet at teardown, also after a failure or a
  pytest-timeout, in a pytest run of its own.
* The vehicle's own state, wait_for's failure, faults, signing, several fleets at once.
"""

from __future__ import annotations

import asyncio
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as m2

from sitl_sim.config import LinkFaults, VehicleFaults
from sitl_sim.errors import SimConfigError
from sitl_sim.harness import DEFAULT_HOME
from tests.sitl_sim.helpers import Ground
from tests.waiting import wait_until

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = Path(__file__).with_name("test_plugin_example.py")


# --------------------------------------------------------------------------- helpers
def _socket_inodes() -> set[str]:
    out = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:  # the directory's own descriptor, closed by now
            continue
        if target.startswith("socket:"):
            out.add(target)
    return out


def _udp_ports() -> dict[int, str]:
    """This process's bound UDP sockets (IPv4): local port -> ``socket:[inode]``."""
    mine = _socket_inodes()
    out = {}
    for line in Path("/proc/self/net/udp").read_text().splitlines()[1:]:
        fields = line.split()
        inode = f"socket:[{fields[9]}]"
        if inode in mine:
            out[int(fields[1].rpartition(":")[2], 16)] = inode
    return out


def _threads() -> set[str]:
    return set(os.listdir("/proc/self/task"))


def _children() -> set[int]:
    me, out = os.getpid(), set()
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
        except OSError:
            continue
        if int(stat.rpartition(")")[2].split()[1]) == me:
            out.add(int(pid))
    return out


def test_the_docs_show_the_example_word_for_word():
    """docs/sitl.md's example is this repository's tested file, not a copy that could drift."""
    text = (ROOT / "docs" / "sitl.md").read_text()
    marker = "<!-- example: tests/sitl_sim/test_plugin_example.py -->\n```python\n"
    assert text.count(marker) == 1
    shown = text.split(marker)[1].split("```\n")[0]
    assert shown == EXAMPLE.read_text()


# ----------------------------------------------------------------- resources, teardown
@pytest.mark.timeout(60)
def test_eight_vehicles_start_answer_and_stop_leaving_no_thread_socket_or_process(sitl_fleet):
    threads, sockets, children = _threads(), _socket_inodes(), _children()
    fleet = sitl_fleet(uavs=4, ugvs=4, ugv_flavor="px4")
    new_threads, new_sockets = _threads() - threads, _socket_inodes() - sockets
    assert len(new_threads) == 1  # the fleet's loop, and no other
    assert any(t.name.startswith("sitl-fleet-") for t in threading.enumerate())
    assert _children() == children  # no process
    ports = {v.port for v in fleet.vehicles}
    assert len(ports) == 8 and [v.sysid for v in fleet.vehicles] == list(range(1, 9))
    bound = _udp_ports()
    assert ports <= set(bound), (ports, bound)  # each vehicle's own UDP socket, ours
    vehicle_sockets = {bound[p] for p in ports}
    assert vehicle_sockets <= new_sockets and len(vehicle_sockets) == 8
    # and besides them only the loop's self-pipe (a socket pair)
    assert len(new_sockets - vehicle_sockets) == 2, new_sockets - vehicle_sockets
    g = Ground()
    try:
        for v in fleet.vehicles:
            g.hello(v.address)
        seen: set[int] = set()
        g.listen(lambda m: m.get_type() == "HEARTBEAT" and seen.add(m.get_srcSystem())
                 is None and len(seen) == 8)
    finally:
        g.close()
    assert seen == set(range(1, 9))
    fleet.stop()
    assert not (_socket_inodes() & new_sockets), "a socket of the fleet outlived stop()"
    assert not (ports & set(_udp_ports())), "a vehicle's port is still bound"
    assert not any(t.name.startswith("sitl-fleet-") for t in threading.enumerate())
    # joined; the OS thread itself ends a moment after its Python side has
    wait_until(lambda: not (_threads() & new_threads), 10.0, "the fleet's OS thread to end")
    assert _children() == children
    assert fleet.vehicles[0].mode == "POSCTL"  # the state stays readable


TEARDOWN_TESTS = '''
import os, time, pytest
import sitl_sim.harness  # what the simulator imports starts threads of its own (numpy's)

def _open():
    socks = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:"):
            socks.add(target)
    return socks, set(os.listdir("/proc/self/task"))

BEFORE = _open()  # at collection, before any fleet

def test_fails(sitl_fleet):
    sitl_fleet(uavs=2)
    sitl_fleet(ugvs=1)
    assert False, "failed on purpose"

@pytest.mark.timeout(3, method="signal")
def test_times_out(sitl_fleet):
    sitl_fleet(uavs=1)
    time.sleep(60)

def test_stops_its_own_fleet(sitl_fleet):
    sitl_fleet(uavs=1).stop()

def test_zz_nothing_is_left():
    sockets, threads = _open()
    assert sockets <= BEFORE[0], sockets - BEFORE[0]
    end = time.monotonic() + 10  # an OS thread ends a moment after it was joined
    while not threads <= BEFORE[1] and time.monotonic() < end:
        time.sleep(0.05)
        threads = _open()[1]
    assert threads <= BEFORE[1], threads - BEFORE[1]
'''


def _clean_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("PYTEST_", "PYTHON")) and k != "COV_CORE_SOURCE"}
    env.update(extra)
    return env


@pytest.mark.timeout(120)
def test_the_fixture_stops_every_fleet_after_a_failure_or_a_timeout(tmp_path):
    """In a pytest run of its own: a test that fails with two fleets up, one that
    pytest-timeout interrupts, one that stops its fleet itself; a last test then finds
    every socket and thread of theirs gone."""
    (tmp_path / "test_teardown.py").write_text(TEARDOWN_TESTS)
    run = subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider",
                          "-p", "no:xdist", "-rA", "test_teardown.py"],
                         cwd=tmp_path, env=_clean_env(), capture_output=True, text=True,
                         timeout=100)
    out = run.stdout
    assert "2 failed, 2 passed" in out, out[-3000:]
    assert "PASSED test_teardown.py::test_zz_nothing_is_left" in out, out[-3000:]
    assert "failed on purpose" in out and "Timeout" in out, out[-3000:]


# ------------------------------------------------------------- outside the repository
@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> dict[str, Path]:
    """The package built and installed, not editable, into a temporary prefix; and a fresh
    virtual environment (no pip, nothing of this repository) whose only extra paths are
    that prefix and the test dependencies, linked from this environment without any of
    hazfleet's own files (its editable install, dist-info and path hooks)."""
    base = tmp_path_factory.mktemp("installed")
    src = base / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    for pkg in ("planner", "fleet_link", "sitl_sim", "hazmodel"):
        shutil.copytree(ROOT / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    site = base / "site"
    done = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                           "--target", str(site), str(src)],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    deps = base / "deps"
    deps.mkdir()
    here = Path(__import__("pytest").__file__).resolve().parents[1]  # this site-packages
    for entry in here.iterdir():
        name = entry.name
        if (name.startswith(("hazfleet", "__editable__", "_hazfleet")) or name.endswith(".pth")
                or name in ("planner", "fleet_link", "sitl_sim", "hazmodel")):
            continue
        (deps / name).symlink_to(entry)
    venv = base / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True,
                   timeout=120)
    python = venv / "bin" / "python"
    purelib = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()"
                              "['purelib'])"], capture_output=True, text=True, check=True)
    Path(purelib.stdout.strip(), "hazfleet_test_paths.pth").write_text(f"{site}\n{deps}\n")
    project = base / "someone_elses_project"
    project.mkdir()
    shutil.copy(EXAMPLE, project / "test_my_ground_station.py")
    return {"python": python, "site": site, "project": project}


def _pytest(installed) -> subprocess.CompletedProcess:
    return subprocess.run([str(installed["python"]), "-m", "pytest", "-p", "no:cacheprovider",
                           "-rA", "test_my_ground_station.py"], cwd=installed["project"],
                          env=_clean_env(), capture_output=True, text=True, timeout=300)


@pytest.mark.timeout(900)
def test_the_plugin_is_found_outside_the_repository_from_the_installed_package(installed):
    python, site = installed["python"], installed["site"]
    where = subprocess.run(
        [str(python), "-c", "import importlib.metadata as md, sitl_sim, sys; "
         "d = md.distribution('hazfleet'); "
         "print(sitl_sim.__file__); print(d.locate_file('')); "
         "print([ep.value for ep in d.entry_points if ep.group == 'pytest11']); "
         "print(len([x for x in md.distributions() if x.metadata['Name'] == 'hazfleet']))"],
        cwd=installed["project"], env=_clean_env(), capture_output=True, text=True, timeout=60)
    assert where.returncode == 0, where.stderr
    module, located, eps, copies = where.stdout.splitlines()
    assert Path(module).is_relative_to(site) and Path(located) == site, where.stdout
    assert eps == "['sitl_sim.testing']" and copies == "1", where.stdout
    assert not Path(module).is_relative_to(ROOT)

    run = _pytest(installed)
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-2000:]
    assert "3 passed" in run.stdout, run.stdout[-3000:]
    assert "hazfleet-0.1.0" in run.stdout  # pytest names the plugin's distribution

    # the same run fails without the entry point in the installed distribution...
    eps_file = next(site.glob("hazfleet-*.dist-info")) / "entry_points.txt"
    kept = eps_file.read_text()
    eps_file.write_text(kept.split("[pytest11]")[0])
    try:
        run = _pytest(installed)
    finally:
        eps_file.write_text(kept)
    assert run.returncode != 0 and "fixture 'sitl_fleet' not found" in run.stdout, run.stdout[-3000:]
    # ... and without the module
    module_file = site / "sitl_sim" / "testing.py"
    module_file.rename(module_file.with_suffix(".away"))
    try:
        run = _pytest(installed)
    finally:
        module_file.with_suffix(".away").rename(module_file)
    assert run.returncode != 0 and "sitl_sim.testing" in run.stdout + run.stderr, \
        run.stdout[-3000:] + run.stderr[-3000:]


# -------------------------------------------------------------------- what a test reads
@pytest.mark.timeout(120)
def test_the_vehicle_state_follows_a_mission_uploaded_over_pymavlink(sitl_fleet, ground):
    """A bare pymavlink ground station uploads MISSION_ITEM_INTs to an ArduPilot rover,
    arms it and switches to AUTO: mission_items() holds the wire's 1e7 integers, the mode
    and arming are the autopilot's, position() moves, reached() lists every item once."""
    fleet = sitl_fleet(uavs=1, ugvs=1, speedup=50.0)
    rover = fleet.vehicle(2)
    assert rover.name == "ugv1" and rover.kind == "ugv" and rover.flavor == "ardupilot"
    lat, lon, alt = rover.position()
    assert (lat, lon, alt) == pytest.approx(DEFAULT_HOME)
    points = [(lat, lon), (lat + 0.0002, lon), (lat + 0.0002, lon + 0.0003)]  # home first
    items = [m2.MAVLink_mission_item_int_message(2, 1, s, 0 if s == 0 else 6, 16, 0, 1, 0, 0, 0,
                                                 0, round(a * 1e7), round(b * 1e7), 0.0, 0)
             for s, (a, b) in enumerate(points)]
    g = ground()
    g.send(rover.address, g.mav.mission_count_encode(2, 1, len(items), 0))
    while True:
        msg = g.listen(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST",
                                                  "MISSION_ACK"))
        if msg.get_type() == "MISSION_ACK":
            break
        g.send(rover.address, items[msg.seq])
    assert msg.type == 0
    held = rover.mission_items()
    assert held[0][:3] == (0, 0, 16)  # ArduPilot's home
    assert held[1:] == tuple((s, 6, 16, it.x, it.y, 0.0) for s, it in enumerate(items) if s)
    assert all(isinstance(x, int) for it in held for x in it[3:5])
    assert rover.mission_items(1) == ()
    g.command(rover.address, 2, 400, 1)
    g.command(rover.address, 2, 176, 1, 10)  # DO_SET_MODE AUTO (10): ArduRover drives off
    fleet.wait_for(lambda: rover.mode == "AUTO" and rover.armed)
    fleet.wait_for(lambda: rover.position()[0] > lat + 0.0001, what="the rover moving north")
    fleet.wait_for(lambda: rover.reached() == [1, 2])
    assert rover.battery_pct < 100.0 and fleet.vehicle("uav1").reached() == []
    with pytest.raises(SimConfigError, match="mission_type"):
        rover.mission_items(7)


@pytest.mark.timeout(60)
def test_url_is_a_pymavlink_connection_string(sitl_fleet):
    """``v.url`` as it is: pymavlink's mavlink_connection reaches that vehicle and
    commands it; ``mavsdk_url`` names the same port for MAVSDK."""
    from pymavlink import mavutil

    fleet = sitl_fleet(uavs=1, ugvs=1)
    rover = fleet.vehicle("ugv1")
    assert rover.url == f"udpout:127.0.0.1:{rover.port}"
    assert rover.mavsdk_url == f"udpout://127.0.0.1:{rover.port}"
    conn = mavutil.mavlink_connection(rover.url, source_system=255, source_component=190)
    try:
        conn.mav.heartbeat_send(6, 8, 0, 0, 4)
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=30)
        assert hb is not None and hb.get_srcSystem() == 2
        conn.mav.command_long_send(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=30)
        assert ack is not None and ack.result == m2.MAV_RESULT_ACCEPTED
    finally:
        conn.close()
    assert rover.armed and not fleet.vehicle(1).armed


def test_wait_for_fails_naming_what_it_waited_for_and_every_vehicle(sitl_fleet):
    fleet = sitl_fleet(uavs=1, ugvs=1)
    uav = fleet.vehicles[0]
    with pytest.raises(AssertionError) as err:
        fleet.wait_for(lambda: uav.reached() == [1, 2], timeout=0.3)
    text = str(err.value)
    assert "timed out after 0.3 s waiting for lambda: uav.reached() == [1, 2] (last: False)" in text
    assert "uav1 sysid=1 px4 uav: mode=POSCTL disarmed" in text
    assert "ugv1 sysid=2 ardupilot ugv: mode=MANUAL disarmed" in text
    with pytest.raises(AssertionError, match="waiting for the rover armed"):
        fleet.wait_for(lambda: fleet.vehicle("ugv1").armed, timeout=0.1, what="the rover armed")
    assert fleet.wait_for(lambda: uav.position()) == pytest.approx(DEFAULT_HOME)  # the value
    fleet.stop()
    # a stopped fleet fails at once, saying so (waiting out the 600 s would trip the
    # suite's per-test timeout first)
    with pytest.raises(AssertionError, match="the fleet is stopped"):
        fleet.wait_for(lambda: uav.armed, timeout=600)


@pytest.mark.asyncio
async def test_wait_for_async_waits_on_the_callers_loop(sitl_fleet):
    fleet = sitl_fleet(uavs=1)
    uav = fleet.vehicles[0]
    ticks = 0

    async def tick():
        nonlocal ticks
        while True:
            ticks += 1
            await asyncio.sleep(0.01)

    task = asyncio.create_task(tick())
    try:
        with pytest.raises(AssertionError) as err:
            await fleet.wait_for_async(lambda: uav.armed, timeout=0.5)
        with pytest.raises(AssertionError, match="waiting for uav1 in the air"):
            await fleet.wait_for_async(lambda: uav.in_air, timeout=0.1, what="uav1 in the air")
        assert await fleet.wait_for_async(lambda: uav.mode) == "POSCTL"  # the value
    finally:
        task.cancel()
    text = str(err.value)
    assert "timed out after 0.5 s waiting for lambda: uav.armed (last: False)" in text, text
    assert "uav1 sysid=1 px4 uav: mode=POSCTL disarmed battery=100.0%" in text, text
    assert ticks > 1  # the caller's loop ran while it waited
    fleet.stop()
    with pytest.raises(AssertionError, match="the fleet is stopped"):
        await fleet.wait_for_async(lambda: uav.armed, timeout=600)


def test_several_fleets_in_one_test_are_apart(sitl_fleet, ground):
    one = sitl_fleet(uavs=1)
    elsewhere = (-35.363262, 149.165237, 584.0)  # ArduPilot SITL's home (Canberra)
    two = sitl_fleet(uavs=1, uav_flavor="ardupilot", home=elsewhere)
    assert one.vehicles[0].port != two.vehicles[0].port
    assert one.vehicles[0].position() == pytest.approx(DEFAULT_HOME)
    assert two.vehicles[0].position() == pytest.approx(elsewhere)
    g = ground()
    g.command(two.vehicles[0].address, 1, 400, 1)
    two.wait_for(lambda: two.vehicles[0].armed)
    assert not one.vehicles[0].armed and two.vehicles[0].mode == "STABILIZE"


def test_bad_options_are_one_clear_error(sitl_fleet):
    for kwargs, message in [
        ({"uavs": 0}, "at least one vehicle"),
        ({"uavs": 65}, "uavs must be an integer 0..64"),
        ({"uav_flavor": "inav"}, "uav_flavor must be px4 or ardupilot"),
        ({"speedup": 0.5}, "speedup must be in 1..1000"),
        ({"faults": {"uav9": VehicleFaults(dies_at=1)}}, "no vehicle named 'uav9'"),
        ({"faults": {1: "soon"}}, "faults\\[1\\]"),
        ({"signing_key": b"short"}, "signing_key is a passphrase"),
        ({"gcs": ["udpin:127.0.0.1:14550"]}, "write udpout:HOST:PORT"),
    ]:
        with pytest.raises(SimConfigError, match=message):
            sitl_fleet(**kwargs)
    with pytest.raises(TypeError, match="uav"):
        sitl_fleet(uav=1)


# -------------------------------------------------------------------------------- faults
@pytest.mark.timeout(120)
def test_injected_faults_kill_fail_the_battery_cut_the_link_and_lose_gps(sitl_fleet, ground):
    fleet = sitl_fleet(uavs=3, ugvs=1, speedup=50.0)
    g = ground()
    for v in fleet.vehicles:
        g.command(v.address, v.sysid, 400, 1)
    fleet.wait_for(lambda: all(v.armed for v in fleet.vehicles))
    uav1, uav2, uav3, ugv1 = fleet.vehicles
    for v in (uav1, uav2, uav3):
        g.command(v.address, v.sysid, 22, 0, 0, 0, 0, 0, 0, float("nan"))  # take off
    fleet.wait_for(lambda: all(v.in_air for v in (uav1, uav2, uav3)))

    fleet.inject(uav1, "kill")
    assert not uav1.alive
    fleet.inject("uav2", "battery")
    fleet.wait_for(lambda: uav2.mode == "AUTO.RTL")
    fleet.wait_for(lambda: not uav2.in_air and not uav2.armed)

    fleet.inject(uav3, "gps_loss")
    assert not uav3.gps_ok
    fleet.wait_for(lambda: uav3.mode == "AUTO.LAND")
    fleet.wait_for(lambda: not uav3.in_air and not uav3.armed)
    g.drain()
    g.command(uav3.address, 3, 400, 1)  # re-arming without a fix is refused
    ack = g.listen(lambda m: m.get_type() == "COMMAND_ACK" and m.get_srcSystem() == 3
                   and m.command == 400)
    assert ack.result == m2.MAV_RESULT_DENIED and not uav3.armed
    status = g.listen(lambda m: m.get_type() == "SYS_STATUS" and m.get_srcSystem() == 3)
    assert not status.onboard_control_sensors_health & m2.MAV_SYS_STATUS_SENSOR_GPS

    fleet.inject(4, "link_loss")  # the radio cut: nothing heard, nothing sent
    heard = ugv1.counters().datagrams_in
    sent = ugv1.counters().datagrams_out
    g.command(ugv1.address, 4, 400, 0)  # disarm: not heard
    fleet.wait_for(lambda: ugv1.counters().datagrams_in > heard)
    assert ugv1.armed and ugv1.counters().datagrams_out == sent
    fleet.inject(4, "link_loss", loss=0.0)  # back
    fleet.wait_for(lambda: (g.command(ugv1.address, 4, 400, 0), not ugv1.armed)[1],
                   what="the rover disarmed once its link is back")
    fleet.inject(4, "link_loss", duration_s=25.0)  # half a real second at 50x, then back
    fleet.wait_for(lambda: (g.command(ugv1.address, 4, 400, 1), ugv1.armed)[1],
                   what="the rover armed once the timed link loss is over")
    with pytest.raises(SimConfigError, match="unknown fault 'gsp_loss'"):
        fleet.inject(ugv1, "gsp_loss")
    with pytest.raises(TypeError, match="los"):
        fleet.inject(ugv1, "link_loss", los=1)
    with pytest.raises(SimConfigError, match="loss must be in"):
        fleet.inject(ugv1, "link_loss", loss=2.0)


@pytest.mark.timeout(60)
def test_scheduled_faults_given_to_the_fixture(sitl_fleet, ground):
    fleet = sitl_fleet(uavs=2, speedup=50.0, faults={
        "uav1": VehicleFaults(dies_at=0.0), 2: LinkFaults(loss_to_vehicle=0.999999)})
    g = ground()
    g.hello(fleet.vehicles[0].address)
    g.hello(fleet.vehicles[1].address)
    fleet.wait_for(lambda: not fleet.vehicles[0].alive)
    fleet.wait_for(lambda: fleet.vehicles[1].counters().lost_in >= 1)
    assert fleet.vehicles[1].counters().messages_in == 0


# ------------------------------------------------------------------------------- signing
@pytest.mark.timeout(60)
def test_a_signing_key_makes_every_vehicle_sign_and_refuse_unsigned(sitl_fleet, ground):
    import hashlib

    fleet = sitl_fleet(uavs=1, ugvs=1, signing_key="PASS")  # a passphrase, as MAVProxy's
    uav = fleet.vehicles[0]
    plain = ground()
    plain.command(uav.address, 1, 400, 1)
    fleet.wait_for(lambda: uav.counters().unsigned_dropped >= 1)
    assert not uav.armed
    signed = ground(signing_key=hashlib.sha256(b"PASS").digest())
    signed.command(uav.address, 1, 400, 1)
    fleet.wait_for(lambda: uav.armed)
    ack = signed.listen(lambda m: m.get_type() == "COMMAND_ACK")
    assert ack._signed and uav.counters().signed_ok >= 1


@pytest.mark.timeout(60)
def test_injected_latency_delays_both_ways_until_it_is_taken_off(sitl_fleet, ground):
    fleet = sitl_fleet(uavs=1)
    uav = fleet.vehicles[0]
    g = ground()
    fleet.inject(uav, "latency", latency_s=0.3)
    before = uav.counters()
    sent = time.monotonic()
    g.command(uav.address, 1, 400, 1)
    g.listen(lambda m: m.get_type() == "COMMAND_ACK")
    # a lower bound only (load can only add to it): 0.3 s to the vehicle, 0.3 s back
    assert time.monotonic() - sent >= 0.6
    during = uav.counters()
    assert during.delayed_in > before.delayed_in and during.delayed_out > before.delayed_out
    fleet.inject(uav, "latency", latency_s=0.0)
    assert uav.armed
    off = uav.counters()
    g.command(uav.address, 1, 400, 1)
    g.listen(lambda m: m.get_type() == "COMMAND_ACK")
    after = uav.counters()
    assert (after.delayed_in, after.delayed_out) == (off.delayed_in, off.delayed_out)
    assert after.datagrams_in > off.datagrams_in  # the command came, undelayed
    with pytest.raises(SimConfigError, match="duration_s must be positive"):
        fleet.inject(uav, "latency", latency_s=0.1, duration_s=0)
