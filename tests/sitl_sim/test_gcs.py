"""One ground-station port for the whole fleet (sitl_sim/gcs.py): a bare pymavlink ground
station and MAVSDK each listen on one UDP port and see, command and fly every vehicle;
replies reach the right vehicle by target system; signing holds there; the ground station
is a destination, never a peer the vehicles would send to from their own sockets."""

from __future__ import annotations

import asyncio
import hashlib
import socket

import pytest
from pymavlink.dialects.v20 import common as m2

from planner.cli import main as hazfleet_main
from sitl_sim.errors import SimConfigError
from sitl_sim.gcs import GcsSpec, route
from tests.sitl_sim.helpers import Ground

NODES = {1: 1, 2: 1, 3: 1, 250: 1}


def _listening_ground(**kw) -> tuple[Ground, str]:
    """A ground station bound to a port the OS picked, and the --gcs that reaches it."""
    g = Ground(**kw)
    host, port = g.sock.getsockname()
    return g, f"udpout:{host}:{port}"


# ---------------------------------------------------------------------------- pure parts
def test_the_gcs_address_is_udpout_host_port():
    assert GcsSpec.parse("udpout:127.0.0.1:14550") == GcsSpec("127.0.0.1", 14550)
    assert GcsSpec.parse("udpout://localhost:14551") == GcsSpec("localhost", 14551)
    assert GcsSpec.parse("udpout:[::1]:14550") == GcsSpec("::1", 14550)
    assert GcsSpec("127.0.0.1", 14550).url == "udpout:127.0.0.1:14550"
    for bad, why in [("udpin:0.0.0.0:14550", "the simulated fleet sends"),
                     ("127.0.0.1:14550", "write udpout:HOST:PORT"),
                     ("udpout:127.0.0.1", "write udpout:HOST:PORT"),
                     ("udpout::14550", "write udpout:HOST:PORT"),
                     ("udpout:127.0.0.1:x", "write udpout:HOST:PORT"),
                     ("udpout:127.0.0.1:0", "port must be 1..65535"),
                     ("udpout:127.0.0.1:70000", "port must be 1..65535")]:
        with pytest.raises(SimConfigError, match=why):
            GcsSpec.parse(bad)


def test_packets_are_routed_by_target_as_mavlink_router_does():
    hb = m2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    assert route(hb, NODES) == [1, 2, 3, 250]  # no target: everyone

    def cmd(sysid, compid):
        return m2.MAVLink_command_long_message(sysid, compid, 400, 0, 1, 0, 0, 0, 0, 0, 0)

    assert route(cmd(0, 0), NODES) == [1, 2, 3, 250]  # system 0: broadcast
    assert route(cmd(2, 1), NODES) == [2]
    assert route(cmd(2, 0), NODES) == [2]  # any component of system 2
    assert route(cmd(2, 190), NODES) == []  # a component system 2 does not have
    assert route(cmd(9, 1), NODES) == []  # a system the fleet does not have
    mode = m2.MAVLink_set_mode_message(3, 1, 4)  # a target system and no component
    assert route(mode, NODES) == [3]


# ------------------------------------------------------------------ pymavlink, one port
@pytest.mark.timeout(60)
def test_one_pymavlink_port_hears_every_vehicle_from_one_address_and_commands_each(sitl_fleet):
    g, gcs = _listening_ground()
    try:
        fleet = sitl_fleet(uavs=2, ugvs=2, speedup=20.0, gcs=[gcs])
        [router] = fleet.gcs_addresses()
        seen: set[int] = set()

        def heard_all(msg) -> bool:
            if msg.get_type() == "HEARTBEAT":
                seen.add(msg.get_srcSystem())
            return seen == {1, 2, 3, 4}

        # the fleet sends first (udpout): nothing was sent to any vehicle yet
        g.listen(heard_all)
        g.command(router, 3, 400, 1)  # arm sysid 3 (a rover), through the one port
        ack = g.listen(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 400)
        assert ack.get_srcSystem() == 3 and ack.result == m2.MAV_RESULT_ACCEPTED
        fleet.wait_for(lambda: fleet.vehicle(3).armed)
        assert [v.armed for v in fleet.vehicles] == [False, False, True, False]
        # target system 0: every vehicle answers
        g.command(router, 0, 512, 148)  # REQUEST_MESSAGE AUTOPILOT_VERSION
        versions: set[int] = set()
        g.listen(lambda m: m.get_type() == "AUTOPILOT_VERSION"
                 and versions.add(m.get_srcSystem()) is None and versions == {1, 2, 3, 4})
        g.command(router, 9, 400, 1)  # no such vehicle
        fleet.wait_for(lambda: fleet.gcs_counters()[0].unroutable == 1)
        counters = fleet.gcs_counters()[0]
        assert counters.routed == 1 and counters.broadcast == 1 and counters.packets_in == 3
        g.listen(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 4)
        # every datagram came from the fleet's one ground-station socket: the routed
        # packets never made the ground station a peer the vehicles send to themselves
        assert g.sources == {router}
        assert all(v.counters().datagrams_in >= 1 for v in fleet.vehicles)
    finally:
        g.close()


@pytest.mark.timeout(60)
def test_signing_holds_on_the_gcs_port(sitl_fleet):
    key = hashlib.sha256(b"PASS").digest()
    signed, gcs_a = _listening_ground(signing_key=key)
    plain, gcs_b = _listening_ground()
    try:
        fleet = sitl_fleet(uavs=2, signing_key="PASS", gcs=[gcs_a, gcs_b])
        router_a, router_b = fleet.gcs_addresses()
        hb = signed.listen(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 2)
        assert hb._signed  # the vehicles' own signatures, through the router unchanged
        plain.command(router_b, 2, 400, 1)  # unsigned: the vehicle drops it
        fleet.wait_for(lambda: fleet.vehicle(2).counters().unsigned_dropped >= 1)
        assert not fleet.vehicle(2).armed
        signed.command(router_a, 2, 400, 1)
        ack = signed.listen(lambda m: m.get_type() == "COMMAND_ACK" and m.get_srcSystem() == 2)
        assert ack._signed and ack.result == m2.MAV_RESULT_ACCEPTED
        assert fleet.vehicle(2).armed and not fleet.vehicle(1).armed
        assert fleet.vehicle(2).counters().signed_ok >= 1
    finally:
        signed.close()
        plain.close()


@pytest.mark.timeout(60)
def test_an_injected_link_loss_silences_that_vehicle_on_the_gcs_port_too(sitl_fleet):
    """A cut radio is cut on every path: the ground station on the fleet's one port stops
    hearing that vehicle (and still hears the other), and what it sends there is not
    acted on, until the link is back."""
    g, gcs = _listening_ground()
    try:
        fleet = sitl_fleet(uavs=2, speedup=20.0, gcs=[gcs])
        [router] = fleet.gcs_addresses()
        two = fleet.vehicle(2)
        g.listen(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 2)
        fleet.inject(two, "link_loss")
        g.drain()  # what it sent before the cut
        mark = len(g.heard)
        ones = 0

        def five_from_one(msg) -> bool:
            nonlocal ones
            ones += msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 1
            return ones >= 5

        heard_in = two.counters().datagrams_in
        g.command(router, 2, 400, 1)  # arm: routed to it, not heard
        g.listen(five_from_one)
        assert {m.get_srcSystem() for m in g.heard[mark:]} == {1}
        assert two.counters().datagrams_in > heard_in and not two.armed
        fleet.inject(two, "link_loss", loss=0.0)  # back
        g.command(router, 2, 400, 1)
        ack = g.listen(lambda m: m.get_type() == "COMMAND_ACK" and m.get_srcSystem() == 2)
        assert ack.result == m2.MAV_RESULT_ACCEPTED and two.armed
        assert not fleet.vehicle(1).armed
    finally:
        g.close()


# ---------------------------------------------------------------------- MAVSDK, one port
@pytest.mark.asyncio
@pytest.mark.timeout(120)
async def test_mavsdk_on_one_port_sees_every_vehicle_and_flies_the_second(sitl_fleet):
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync

    from tests.sitl_sim.test_plugin_example import item

    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()  # MAVSDK binds it below; the fleet sends there from the start
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    plugins = []
    try:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        fleet = sitl_fleet(uavs=2, ugvs=1, speedup=20.0, gcs=[f"udpout:127.0.0.1:{port}"])
        systems: dict[int, object] = {}

        async def discovered() -> bool:
            for system in await sdk.get_systems():
                systems[await system.get_system_id()] = system
            return set(systems) >= {1, 2, 3}

        for _ in range(3000):
            if await discovered():
                break
            await asyncio.sleep(0.01)
        assert set(systems) == {1, 2, 3}, systems
        second = fleet.vehicle(2)
        lat, lon, _ = second.position()
        mission = [item(0, 22, lat, lon, 15.0), item(1, 16, lat + 0.0005, lon, 15.0),
                   item(2, 20, frame=2)]
        mission_raw, action = MissionRawAsync(systems[2]), ActionAsync(systems[2])
        plugins += [mission_raw, action]
        await mission_raw.upload_mission(mission)
        assert len(second.mission_items()) == 3 and fleet.vehicle(1).mission_items() == ()
        await action.arm()
        await mission_raw.start_mission()
        await fleet.wait_for_async(lambda: second.reached() == [0, 1, 2] and not second.armed,
                                   timeout=60)
        assert fleet.vehicle(1).reached() == [] and not fleet.vehicle(1).armed
        assert fleet.gcs_counters()[0].unroutable == 0
    finally:
        for plugin in plugins:
            plugin.destroy()
        sdk.destroy()


# ------------------------------------------------------------------------ hazfleet sim
def test_hazfleet_sim_refuses_a_bad_gcs_in_one_line(tmp_path, capsys):
    sc = tmp_path / "s.toml"
    sc.write_text('name = "s"\n[fleet]\nuavs = 1\nugvs = 1\n')
    assert hazfleet_main(["sim", str(sc), "--base-port", "0", "--gcs", "udpin:0.0.0.0:14550"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err == ["error: --gcs udpin:0.0.0.0:14550: write udpout:HOST:PORT (the simulated "
                   "fleet sends to the ground station, which listens there)"]
    assert hazfleet_main(["sim", str(sc), "--base-port", "0", "--gcs", "udpout:127.0.0.1:14550",
                          "--gcs", "udpout:127.0.0.1:14550"]) == 2
    assert capsys.readouterr().err == "error: --gcs: the same ground station twice\n"
    assert hazfleet_main(["sim", str(sc), "--base-port", "0", "--gcs",
                          "udpout:no-such-host.invalid:14550"]) == 1
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(
        "failed: --gcs udpout:no-such-host.invalid:14550: cannot open a socket to it: "), err
