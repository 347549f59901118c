"""Signing in the simulator: a node with a key signs what it sends and takes only what is
signed with it (counted in EndpointCounters); SETUP_SIGNING provisions a node from a
ground station it trusts (signed with its key, or anything while it has none)."""

from __future__ import annotations

import asyncio
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as m2

from fleet_link.client import ClientConfig, VehicleClient
from fleet_link.endpoint import LinkConfig
from fleet_link.link import MavlinkLink, open_link
from fleet_link.mission.items import Timeouts
from fleet_link.signing import SigningConfig, passphrase_key, wall_timestamp
from sitl_sim.fleet import FleetOptions, SimFleet
from tests.processes import stop
from tests.sitl_sim.helpers import scenario, uav_mission
from tests.waiting import pending_datagrams

TWO = scenario("[fleet]\nuavs = 1\nugvs = 1\n")
KEY = passphrase_key("PASS")
NEW = passphrase_key("NEWPASS")
FAST = ClientConfig(mission=Timeouts(message=0.3, item=0.1, max_retries=3), command_timeout=0.2,
                    heartbeat_timeout=5.0)


def cfg(key: bytes = KEY) -> SigningConfig:
    return SigningConfig(key, time.time)


async def _until(cond, deadline_s: float = 15.0, what: str = "condition") -> None:
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        if cond():
            return
        await asyncio.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


class Tap:
    """Records every datagram a link sends (a sniffer on the wire)."""

    def __init__(self, link: MavlinkLink) -> None:
        self.sent: list[bytes] = []
        inner = link._sendto

        def sendto(buf: bytes, dest) -> None:
            self.sent.append(bytes(buf))
            inner(buf, dest)

        link._sendto = sendto  # type: ignore[method-assign]


def _raw_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    return sock


def _msg_id(buf: bytes) -> int:
    return buf[7] | (buf[8] << 8) | (buf[9] << 16)


@pytest.mark.asyncio
async def test_signed_fleet_uploads_and_refuses_unsigned_wrong_key_and_replayed():
    """A ground link with the fleet's key uploads a mission; an unsigned, a wrong-key and
    a replayed (sniffed, sent again from another port) MISSION_CLEAR_ALL each leave the
    mission in place and are counted by kind on the vehicle."""
    async with SimFleet(TWO, FleetOptions(speedup=5.0, signing=cfg())) as fleet:
        link = await open_link(fleet.connect(1), signing=cfg())
        tap = Tap(link)
        client = VehicleClient(link, 1, config=FAST)
        try:
            await client.connect(5.0)
            items = uav_mission([(50, 0), (0, 50)])
            res = await client.upload_mission(items)
            assert res.ok, res.error
            vehicle = fleet.vehicles[1]
            stored = len(vehicle.server.items())
            assert stored >= len(items)
            counters = fleet.counters(1)
            assert counters.signed_ok > 0 and link.counters.signed_ok > 0
            # a clear the ground sent and the vehicle took: its exact bytes, replayed
            clear = await client.clear_mission()
            assert clear.ok
            assert len(vehicle.server.items()) == 0
            res = await client.upload_mission(items)
            assert res.ok
            captured = [b for b in tap.sent if _msg_id(b) == 45]  # MISSION_CLEAR_ALL
            assert captured
            plain = m2.MAVLink(None, srcSystem=255, srcComponent=190)
            wrong = MavlinkLink("udpin:127.0.0.1:0", LinkConfig(), signing=cfg(NEW))
            attacks = [m2.MAVLink_mission_clear_all_message(1, 1, 0).pack(plain),
                       wrong.encode(m2.MAVLink_mission_clear_all_message(1, 1, 0)),
                       captured[0]]
            before = (counters.unsigned_dropped, counters.bad_signature, counters.replayed)
            with _raw_socket() as sock:
                for buf in attacks:
                    sock.sendto(buf, fleet.address(1))
                await _until(lambda: (counters.unsigned_dropped, counters.bad_signature,
                                      counters.replayed) == (before[0] + 1, before[1] + 1,
                                                             before[2] + 1), what="the drops")
            assert len(vehicle.server.items()) == stored
            down = await client.download_mission()
            assert down.ok and len(down.items) == len(items)
        finally:
            client.close()
            await link.close()


@pytest.mark.asyncio
async def test_sim_signs_what_it_sends_and_radio_status_passes_unsigned():
    """The vehicle's heartbeats are signed with its key: a link with the key counts them
    as signed_ok. A link with another key is never answered (the vehicle cannot verify
    its heartbeats, so it never becomes a peer), and the vehicle's packets, fed to it,
    are all dropped as bad signatures. RADIO_STATUS passes unsigned."""
    async with SimFleet(TWO, FleetOptions(speedup=5.0, signing=cfg())) as fleet:
        good = await open_link(fleet.connect(1), signing=cfg())
        bad = await open_link(fleet.connect(1), signing=cfg(NEW))
        heard: list[bytes] = []
        feed = good.feed_datagram
        good.feed_datagram = lambda data, peer: (heard.append(bytes(data)), feed(data, peer))[1]
        try:
            await good.wait_for_vehicle(1, 5.0)
            await _until(lambda: fleet.counters(1).bad_signature > 2,
                         what="the wrong key's heartbeats dropped by the vehicle")
            assert bad.counters.datagrams_received == 0 and not list(bad.vehicles())
            await _until(lambda: len(heard) > 3, what="the vehicle's datagrams")
            for data in list(heard):
                bad.feed_datagram(data, fleet.address(1))
            assert bad.counters.bad_signature >= len(heard) > 3
            assert not list(bad.vehicles()) and bad.counters.signed_ok == 0
            plain = m2.MAVLink(None, srcSystem=51, srcComponent=68)
            with _raw_socket() as sock:
                sock.sendto(m2.MAVLink_radio_status_message(200, 190, 90, 10, 8, 0, 0).pack(plain),
                            fleet.address(1))
                await _until(lambda: fleet.counters(1).unsigned_allowed == 1, what="radio status")
        finally:
            await good.close()
            await bad.close()


def _setup_signing(key: bytes, target: int = 1, ts: int | None = None):
    return m2.MAVLink_setup_signing_message(target, 1, list(key),
                                            wall_timestamp(time.time) if ts is None else ts)


def _send(msg, dest, signing: SigningConfig | None = None) -> None:
    """Encode ``msg`` as a ground station (255/190; signed with ``signing``) and send it
    from a socket of its own (fleet_link's links refuse to send SETUP_SIGNING)."""
    encoder = MavlinkLink("udpin:127.0.0.1:0", LinkConfig(), signing=signing)
    with _raw_socket() as sock:
        sock.sendto(encoder.encode(msg), dest)


@pytest.mark.asyncio
async def test_setup_signing_provisions_a_keyless_vehicle_from_any_ground_station():
    """No key yet: an unsigned SETUP_SIGNING sets one (as MAVProxy's ``signing setup``);
    then unsigned packets are dropped and signed ones taken. One for another sysid is
    ignored."""
    async with SimFleet(TWO, FleetOptions(speedup=5.0)) as fleet:
        assert fleet.runtime.signing_of(1) is None
        plain = await open_link(fleet.connect(1))
        try:
            await plain.wait_for_vehicle(1, 5.0)
            _send(_setup_signing(KEY, target=2), fleet.address(1))
            _send(_setup_signing(KEY), fleet.address(1))
            await _until(lambda: fleet.runtime.signing_of(1) is not None, what="provisioning")
            c = fleet.counters(1)
            assert c.keys_provisioned == 1 and c.setup_signing_ignored == 1
            assert fleet.runtime.signing_of(1).key == KEY
            assert fleet.runtime.signing_of(2) is None  # only the addressed vehicle
            await _until(lambda: c.unsigned_dropped > 0, what="the plain link's heartbeats dropped")
        finally:
            await plain.close()
        signed = await open_link(fleet.connect(1), signing=cfg())
        client = VehicleClient(signed, 1, config=FAST)
        try:
            await client.connect(5.0)
            assert (await client.upload_mission(uav_mission([(30, 0)]))).ok
            assert fleet.counters(1).signed_ok > 0
        finally:
            client.close()
            await signed.close()


@pytest.mark.asyncio
async def test_setup_signing_from_an_untrusted_station_is_refused():
    """A keyed vehicle ignores a SETUP_SIGNING that is unsigned or signed with another key
    (both dropped and counted); one signed with its key changes it; an all-zero key with
    timestamp 0 turns signing off."""
    async with SimFleet(TWO, FleetOptions(speedup=5.0, signing=cfg())) as fleet:
        c = fleet.counters(1)
        plain = m2.MAVLink(None, srcSystem=255, srcComponent=190)
        wrong = MavlinkLink("udpin:127.0.0.1:0", LinkConfig(), signing=cfg(NEW))
        with _raw_socket() as sock:
            sock.sendto(_setup_signing(NEW).pack(plain), fleet.address(1))
            sock.sendto(wrong.encode(_setup_signing(NEW)), fleet.address(1))
            await _until(lambda: c.unsigned_dropped == 1 and c.bad_signature == 1,
                         what="the refusals")
        assert fleet.runtime.signing_of(1).key == KEY and c.keys_provisioned == 0
        trusted = await open_link(fleet.connect(1), signing=cfg())
        try:
            await trusted.wait_for_vehicle(1, 5.0)
            _send(_setup_signing(NEW), fleet.address(1), cfg())
            await _until(lambda: fleet.runtime.signing_of(1).key == NEW, what="the new key")
            assert c.keys_provisioned == 1
            # the old key is refused from now on
            await _until(lambda: c.bad_signature > 1, what="the old key's heartbeats dropped")
        finally:
            await trusted.close()
        renewed = await open_link(fleet.connect(1), signing=cfg(NEW))
        try:
            await renewed.wait_for_vehicle(1, 5.0)
            _send(_setup_signing(bytes(32), ts=0), fleet.address(1), cfg(NEW))
            await _until(lambda: fleet.runtime.signing_of(1) is None, what="signing off")
            assert c.keys_provisioned == 2
        finally:
            await renewed.close()


@pytest.mark.asyncio
async def test_provisioning_never_logs_the_key(caplog):
    """The runtime logs that a key was provisioned (and its fingerprint), never the key."""
    caplog.set_level("DEBUG")
    async with SimFleet(TWO, FleetOptions(speedup=5.0)) as fleet:
        plain = await open_link(fleet.connect(1))
        try:
            await plain.wait_for_vehicle(1, 5.0)
            _send(_setup_signing(KEY), fleet.address(1))
            await _until(lambda: fleet.runtime.signing_of(1) is not None, what="provisioning")
        finally:
            await plain.close()
    text = caplog.text
    assert "provisioned" in text and cfg().fingerprint in text
    assert KEY.hex() not in text and str(list(KEY)) not in text and repr(KEY) not in text


# ------------------------------------------------------------------ command lines


async def _cli(capsys, *argv: str) -> tuple[int, list[str], list[str]]:
    from planner.cli import main as hazfleet_main

    code = await asyncio.to_thread(hazfleet_main, list(argv))
    out, err = capsys.readouterr()
    return code, out.splitlines(), err.splitlines()


@pytest.mark.asyncio
async def test_mission_commands_with_signing_key(tmp_path, capsys, monkeypatch):
    """``hazfleet mission upload|download|clear|start --signing-key FILE`` work on a signed
    sim and say what signing counted; ``$HAZFLEET_SIGNING_KEY`` serves too; without the
    key the vehicle never answers, not even with its heartbeats (it sends nothing to a
    station it cannot verify): exit 1."""
    from tests.sitl_sim.test_cli import EXAMPLES

    key = tmp_path / "fleet.key"
    key.write_text("PASS\n")
    plan = EXAMPLES / "uav_survey_px4.plan"
    async with SimFleet(TWO, FleetOptions(flavor="px4", speedup=10.0, signing=cfg())) as fleet:
        common = ["--connect", fleet.connect(1), "--sysid", "1", "--heartbeat-timeout", "5"]
        code, out, err = await _cli(capsys, "mission", "upload", *common, "--signing-key",
                                    str(key), "--verify", str(plan))
        assert code == 0, err
        assert len(out) == 1 and "verified" in out[0] and "signing: " in out[0]
        assert "0 dropped" in out[0]
        down = tmp_path / "down.plan"
        code, out, err = await _cli(capsys, "mission", "download", *common, "--signing-key",
                                    str(key), str(down))
        assert code == 0 and down.exists(), err
        code, out, err = await _cli(capsys, "mission", "start", *common, "--signing-key",
                                    str(key))
        assert code == 0, err
        monkeypatch.setenv("HAZFLEET_SIGNING_KEY", "PASS")
        code, out, err = await _cli(capsys, "mission", "clear", *common[:-1], "5")
        assert code == 0 and "signing: " in out[0], err
        monkeypatch.delenv("HAZFLEET_SIGNING_KEY")
        code, out, err = await _cli(capsys, "mission", "clear", "--connect", fleet.connect(1),
                                    "--sysid", "1", "--heartbeat-timeout", "3", "--timeout",
                                    "0.3", "--retries", "1")
        assert code == 1 and err and "signing" not in err[0]
        assert len(fleet.vehicles[1].server.items()) == 0  # cleared (by the signed one)


@pytest.mark.asyncio
@pytest.mark.parametrize("content,error", [(None, "no such file"), ("", "is empty"),
                                           ("\n", "is empty")])
async def test_mission_command_bad_key_file_exits_2_naming_the_file(tmp_path, capsys, content,
                                                                    error):
    key = tmp_path / "k.key"
    if content is not None:
        key.write_text(content)
    code, out, err = await _cli(capsys, "mission", "clear", "--connect", "udpout:127.0.0.1:9",
                                "--signing-key", str(key))
    assert code == 2 and out == [] and len(err) == 1
    assert error in err[0] and str(key) in err[0]


def test_sim_command_with_signing_key_answers_only_signed(tmp_path):
    """``hazfleet sim --signing-key FILE``: a signed download works, the sim's stderr names
    the key's file and fingerprint (never the key) and on exit it prints its nodes'
    signing counters; a bad key file exits 2."""
    import subprocess

    from tests.sitl_sim.test_cli import SCRIPT

    key = tmp_path / "fleet.key"
    key.write_text("PASS\n")
    sc = tmp_path / "s.toml"
    sc.write_text('name = "s"\n[fleet]\nuavs = 1\nugvs = 1\n')
    bad = subprocess.run([str(SCRIPT), "sim", str(sc), "--signing-key", str(tmp_path / "nope")],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "nope" in bad.stderr
    proc = subprocess.Popen([str(SCRIPT), "sim", str(sc), "--base-port", "0", "--speedup", "10",
                             "--signing-key", str(key)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        lines = [proc.stdout.readline().strip() for _ in range(3)]
        connect = lines[0].split("connect=")[1]
        down = tmp_path / "d.plan"
        ok = subprocess.run([str(SCRIPT), "mission", "download", "--connect", connect, "--sysid",
                             "1", "--heartbeat-timeout", "10", "--signing-key", str(key),
                             str(down)], capture_output=True, text=True, timeout=60)
        assert ok.returncode == 0, ok.stderr
        plain = subprocess.run([str(SCRIPT), "mission", "download", "--connect", connect,
                                "--sysid", "1", "--heartbeat-timeout", "5", "--timeout", "0.3",
                                "--retries", "1", str(down)],
                               capture_output=True, text=True, timeout=60)
        assert plain.returncode == 1
    finally:
        out, err = stop(proc)
    assert proc.returncode == 0, err
    assert f"signing: key from file {key} (fingerprint {cfg().fingerprint})" in err
    counts = [ln for ln in out.splitlines() if ln.startswith("signing sysid=1 ")]
    assert counts, out
    fields = dict(kv.split("=") for kv in counts[0].split()[1:])
    assert int(fields["signed_ok"]) > 0 and int(fields["unsigned_dropped"]) > 0
    assert "PASS" not in err and KEY.hex() not in out + err


@pytest.mark.asyncio
async def test_a_signed_vehicle_answers_no_sender_it_cannot_verify():
    """A signed simulated vehicle: an unsigned heartbeat from a stranger, and one signed with
    another key, get no datagram back in 3 s (the vehicle counted them as dropped); a
    heartbeat signed with its key gets the usual stream (heartbeats, telemetry), signed. An
    unsigned vehicle answers the unsigned heartbeat (a ground station is learnt from what
    it sends)."""
    plain = m2.MAVLink(None, srcSystem=200, srcComponent=190)
    hb = m2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)  # a GCS
    async with SimFleet(TWO, FleetOptions(speedup=5.0, signing=cfg())) as fleet:
        c = fleet.counters(1)
        with _raw_socket() as sock:
            sock.setblocking(False)
            sock.sendto(hb.pack(plain), fleet.address(1))
            wrong = MavlinkLink("udpin:127.0.0.1:0", LinkConfig(source_system=201),
                                signing=cfg(NEW))
            sock.sendto(wrong.encode(hb), fleet.address(1))
            await _until(lambda: c.unsigned_dropped == 1 and c.bad_signature == 1,
                         what="the vehicle's drops")
            await asyncio.sleep(3.0)  # the window the stranger listens
            assert pending_datagrams(sock) == []
            signed = MavlinkLink("udpin:127.0.0.1:0", LinkConfig(source_system=202),
                                 signing=cfg())
            sock.sendto(signed.encode(hb), fleet.address(1))
            got: list[bytes] = []
            await _until(lambda: bool(got.extend(pending_datagrams(sock))) or len(got) >= 10,
                         what="the vehicle's stream")
            for data in got:  # fed to a link with the key: all authentic, from sysid 1
                signed.feed_datagram(data, fleet.address(1))
            assert signed.counters.signed_ok >= len(got) and signed.counters.signing_dropped == 0
            assert [v.sysid for v in signed.vehicles()] == [1]
    async with SimFleet(TWO, FleetOptions(speedup=5.0)) as fleet:
        with _raw_socket() as sock:
            sock.setblocking(False)
            sock.sendto(hb.pack(plain), fleet.address(1))
            got = []
            await _until(lambda: bool(got.extend(pending_datagrams(sock))) or len(got) >= 10,
                         what="the unsigned vehicle's stream")
