"""The Zenoh bus: config, key space, payload models, and real planner/monitor sessions on loopback."""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import zenoh
from pydantic import ValidationError

from planner.bus.config import BusConfig, zenoh_config
from planner.bus.endpoints import (
    DEFAULT_ENDPOINT,
    default_or_free_endpoint,
    endpoint_host,
    free_local_endpoint,
)
from planner.bus.errors import BusClosedError, BusConfigError, BusConnectError, BusMessageError
from planner.bus.keys import KeySpace
from planner.bus.messages import (
    BeliefMessage,
    PayloadError,
    RouteMessage,
    SiteBelief,
    parse_payload,
)
from planner.bus.monitor_side import (
    LivelinessUpdate,
    MessageUpdate,
    MonitorBus,
    RejectedUpdate,
    SnapshotDone,
    decode_sample,
    discover_missions,
)
from planner.bus.options import add_zenoh_arguments, bus_config_from_args
from planner.bus.planner_side import PlannerBus
from planner.monitor.terminal import MonitorState
from tests.planner.bus.support import (
    MISSION,
    N_SITES,
    UAVS,
    UGVS,
    FakeClock,
    beliefs,
    follow,
    monitor_config,
    planner_config,
    publish_mission,
    publish_round,
    wait_for,
)

ROOT = Path(__file__).resolve().parents[3]


def _raw_client(cfg: BusConfig) -> zenoh.Session:
    return zenoh.open(zenoh_config(monitor_config(cfg)))


# ----------------------------------------------------------------------------- config


def test_config_defaults_are_loopback_without_scouting():
    """The planner listens on tcp/127.0.0.1:7447, a monitor connects there; no multicast."""
    peer = BusConfig("scenario1")
    assert peer.mode == "peer" and peer.listen == (DEFAULT_ENDPOINT,) and peer.connect == ()
    client = BusConfig("scenario1", "client")
    assert client.listen == () and client.connect == (DEFAULT_ENDPOINT,)
    z = zenoh_config(client)
    assert json.loads(z.get_json("mode")) == "client"
    assert json.loads(z.get_json("scouting/multicast/enabled")) is False
    assert json.loads(z.get_json("scouting/gossip/enabled")) is False
    assert json.loads(z.get_json("transport/shared_memory/enabled")) is False
    assert json.loads(z.get_json("connect/endpoints")) == [DEFAULT_ENDPOINT]
    assert json.loads(z.get_json("connect/timeout_ms")) == 3000
    assert json.loads(z.get_json("listen/endpoints")) == []
    assert json.loads(zenoh_config(peer).get_json("listen/endpoints")) == [DEFAULT_ENDPOINT]


def test_a_rehearsal_listens_where_monitors_look_unless_that_port_is_taken():
    """default_or_free_endpoint: the given port while nothing listens there, a free one
    (never the taken port) while something does. The port is one the OS picked, held by
    this test, so the check never touches 7447."""
    _proto, _host, port = endpoint_host(free_local_endpoint())
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as held:
        held.bind(("127.0.0.1", port))
        held.listen()
        taken = default_or_free_endpoint(port)
        assert taken.startswith("tcp/127.0.0.1:") and taken != f"tcp/127.0.0.1:{port}"
    assert default_or_free_endpoint(port) == f"tcp/127.0.0.1:{port}"
    assert DEFAULT_ENDPOINT == "tcp/127.0.0.1:7447"


@pytest.mark.parametrize("kwargs, needle", [
    (dict(mission="a/b"), "invalid mission name"),
    (dict(mission="x*"), "invalid mission name"),
    (dict(mission="m", connect=("127.0.0.1:7447",)), "did you mean tcp/127.0.0.1:7447"),
    (dict(mission="m", mode="client", listen=("tcp/127.0.0.1:1",)), "does not listen"),
    (dict(mission="m", listen=()), "sees nobody"),
    (dict(mission="m", mode="router"), "invalid bus mode"),
])
def test_config_rejects_bad_values(kwargs, needle):
    """Bad mission names, endpoints without a protocol, a listening client, no endpoint."""
    with pytest.raises(BusConfigError, match=needle.replace("*", r"\*")):
        BusConfig(**kwargs)


def test_cli_options_build_the_config():
    """--zenoh-connect/--zenoh-listen repeat; a monitor falls back to the default endpoint.
    (Listening beyond loopback takes --zenoh-auth, or --zenoh-insecure as here:
    tests/planner/bus/test_bus_auth.py.)"""
    parser = argparse.ArgumentParser()
    add_zenoh_arguments(parser)
    args = parser.parse_args(["--zenoh-listen", "tcp/0.0.0.0:7447", "--zenoh-insecure",
                              "--zenoh-connect", "tcp/10.0.0.2:7447",
                              "--zenoh-connect", "tcp/10.0.0.3:7447"])
    cfg = bus_config_from_args(args, "m1", "peer")
    assert cfg.listen == ("tcp/0.0.0.0:7447",)
    assert cfg.connect == ("tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447")
    client = bus_config_from_args(parser.parse_args([]), "m1", "client")
    assert client.connect == (DEFAULT_ENDPOINT,) and not client.multicast_scouting
    with pytest.raises(SystemExit):
        parser.parse_args(["--zenoh-connect", "localhost"])


def test_key_space_round_trips():
    """Every documented key classifies back to its topic and vehicle; others do not."""
    ks = KeySpace("scenario1")
    assert ks.round == "hazfleet/scenario1/round"
    assert ks.classify(ks.round) == ("round", None)
    assert ks.classify(ks.belief) == ("belief", None)
    assert ks.classify(ks.events) == ("event", None)
    assert ks.classify(ks.route("uav1")) == ("route", "uav1")
    assert ks.classify(ks.vehicle_state("ugv2")) == ("vehicle", "ugv2")
    assert ks.classify("hazfleet/scenario1/vehicles/ugv2") is None
    assert ks.classify("hazfleet/other/round") is None
    assert ks.classify_alive(ks.alive_planner) == ("planner", "planner")
    assert ks.classify_alive(ks.alive_link("uav1")) == ("link", "uav1")
    assert ks.classify_alive(ks.alive_monitor("abc")) == ("monitor", "abc")
    with pytest.raises(BusConfigError):
        ks.route("uav/1")


# ----------------------------------------------------------------------------- models


def _belief_json(**over) -> str:
    body = dict(schema=1, seq=3, run="r", time=1.0, round=2,
                sites=[dict(id=0, mu=2.0, sigma=1.0, resolved=False),
                       dict(id=1, mu=5.0, sigma=0.5, resolved=True)],
                remaining=2.0)
    body.update(over)
    return json.dumps(body)


def test_models_round_trip_with_a_schema_field():
    """A payload serializes with "schema": 1 and parses back equal; models are frozen."""
    message = parse_payload("belief", _belief_json())
    assert isinstance(message, BeliefMessage)
    data = json.loads(message.to_json())
    assert data["schema"] == 1 and "schema_version" not in data
    assert parse_payload("belief", message.to_json()) == message
    with pytest.raises(ValidationError):
        message.round = 5  # type: ignore[misc]


@pytest.mark.parametrize("payload, needle", [
    (_belief_json(extra=1), "extra"),
    (_belief_json(schema=2), "schema"),
    (_belief_json(remaining=3.0), "remaining"),
    (_belief_json(time="NaN"), "time"),
    (_belief_json(sites=[dict(id=0, mu=1.0, sigma=-1.0, resolved=False)], remaining=1.0),
     "sigma"),
    ("{not json", "payload"),
    (b"\xff\xfe", "payload"),
])
def test_invalid_payloads_raise_one_line_errors(payload, needle):
    """Unknown fields, another schema, an inconsistent sum, NaN, bad JSON: PayloadError."""
    with pytest.raises(PayloadError, match=needle) as info:
        parse_payload("belief", payload)
    assert "\n" not in str(info.value)


def test_route_loads_must_match_sites_and_keys_must_match_payloads():
    """A route's loads align with its sites; a payload about uav2 on uav1's key is rejected."""
    with pytest.raises(ValidationError, match="2 loads for 1 sites"):
        RouteMessage(seq=1, run="r", time=0.0, vehicle="ugv1", round=1, phase="cleaning",
                     sites=(3,), distance_km=1.0, loads=(1.0, 2.0))
    ks = KeySpace(MISSION)
    route = RouteMessage(seq=1, run="r", time=0.0, vehicle="uav2", round=1, phase="sensing",
                         sites=(3, 4), distance_km=1.0)
    update = decode_sample(ks, ks.route("uav1"), route.to_json())
    assert isinstance(update, RejectedUpdate) and "uav2" in update.reason
    assert isinstance(decode_sample(ks, ks.route("uav2"), route.to_json()), MessageUpdate)


# ----------------------------------------------------------------------------- planner side


def test_planner_bus_validates_and_closes_idempotently(planner):
    """Bad content raises BusMessageError without using a seq; close twice is fine."""
    bus, clock = planner
    with pytest.raises(BusMessageError, match="phase"):
        bus.publish_round(1, "flying")  # type: ignore[arg-type]
    with pytest.raises(BusMessageError, match="differ in length"):
        bus.publish_belief(1, [1.0], [1.0, 2.0], [False])
    with pytest.raises(BusMessageError, match="vehicle name"):
        bus.publish_route("uav 1", 1, "sensing", [1], 1.0)
    with pytest.raises(BusMessageError, match="reached 3 of only 2"):
        bus.publish_vehicle("uav1", sysid=1, kind="uav", status="active", progress=1.0,
                            reached=3, total=2)
    assert bus.seq == 0
    message = bus.publish_belief(1, [1.0, math.pi], [0.1, 0.2], [False, False])
    assert message.seq == 1 and message.time == clock.t and message.run == bus.run
    assert message.remaining == pytest.approx(1.0 + math.pi)
    bus.close()
    bus.close()
    with pytest.raises(BusClosedError):
        bus.publish_event("plan", "after close")


def test_round_defaults_carry_timestamps_and_plans(planner):
    """started_at stays for the round, phase_started_at per phase, plans carry over in a round."""
    bus, clock = planner
    first = bus.publish_round(1, "sensing", sensing={"objective": 3.0, "feasible": True})
    clock.advance(5)
    second = bus.publish_round(1, "cleaning", cleaning={"objective": 1.0, "feasible": False})
    assert second.started_at == first.started_at == 1000.0
    assert second.phase_started_at == 1005.0
    assert second.sensing == first.sensing and second.cleaning.feasible is False
    clock.advance(5)
    third = bus.publish_round(2, "sensing")
    assert third.started_at == 1010.0 and third.sensing is None and third.cleaning is None
    assert bus.publish_event("plan").round == 2


def test_listening_on_a_taken_port_is_a_connect_error(planner):
    """A second planner on the same endpoint fails with BusConnectError, one line."""
    bus, _ = planner
    other = PlannerBus(BusConfig(MISSION, listen=bus.cfg.listen))
    with pytest.raises(BusConnectError, match="Address already in use"):
        other.open()
    other.close()


# ----------------------------------------------------------------------------- real sessions


@pytest.mark.asyncio
async def test_late_monitor_gets_round_3_from_the_snapshot_then_live_updates(planner):
    """A monitor joining in round 3 shows round 3's belief, routes, vehicles within 1 s, then live."""
    bus, clock = planner
    publish_mission(bus, clock, range(1, 4))
    state = MonitorState(MISSION)
    started = time.monotonic()
    async with MonitorBus(monitor_config(bus.cfg)) as mon:
        task = asyncio.create_task(follow(mon, state))
        try:
            await wait_for(lambda: state.snapshot_received, 1.0, "the snapshot")
            assert time.monotonic() - started < 1.0
            assert state.round.round == 3 and state.round.phase == "cleaning"
            assert state.round.sensing.objective == 13.0
            assert state.belief.round == 3 and len(state.belief.sites) == N_SITES
            assert [s.mu for s in state.belief.sites] == beliefs(3)[0]
            assert state.remaining == pytest.approx(sum(beliefs(3)[0][3:]))
            assert set(state.routes) == {*UAVS, *UGVS}
            assert all(r.round == 3 for r in state.routes.values())
            assert state.routes["ugv1"].loads == (1.0, 1.5)
            assert state.vehicles["uav2"].task == "sensing round 3"
            assert [e.message for e in state.events] == ["round 1", "round 2", "round 3"]
            await wait_for(lambda: state.links.get("uav1") is True, 1.0, "link tokens")
            # live: round 4 arrives as puts
            publish_round(bus, clock, 4)
            await wait_for(lambda: state.belief is not None and state.belief.round == 4
                           and state.routes["ugv2"].round == 4, 1.0, "round 4")
            assert state.round.round == 4 and state.vehicles["ugv2"].task == "cleaning round 4"
            assert state.rejected == 0 and mon.stats.dropped == 0
        finally:
            task.cancel()
    assert bus.queries_answered == 1


@pytest.mark.asyncio
async def test_two_monitors_see_the_same_state_and_one_leaving_disturbs_nothing(planner):
    """Two monitors converge on one state; after one leaves the planner and the other go on."""
    bus, clock = planner
    publish_mission(bus, clock, range(1, 3))
    a, b = MonitorState(MISSION), MonitorState(MISSION)
    async with MonitorBus(monitor_config(bus.cfg)) as mon_a:
        task_a = asyncio.create_task(follow(mon_a, a))
        try:
            async with MonitorBus(monitor_config(bus.cfg)) as mon_b:
                task_b = asyncio.create_task(follow(mon_b, b))
                try:
                    await wait_for(lambda: a.snapshot_received and b.snapshot_received, 1.0)
                    await wait_for(lambda: len(a.monitors) == 2 and len(b.monitors) == 2, 1.0,
                                   "both monitor tokens")
                    publish_round(bus, clock, 3)
                    await wait_for(lambda: a.belief.round == b.belief.round == 3, 1.0)
                    await wait_for(lambda: a.vehicles == b.vehicles and a.routes == b.routes, 1.0)
                    assert (a.round, a.belief, a.events) == (b.round, b.belief, b.events)
                finally:
                    task_b.cancel()
            # b left: a sees its token vanish, the planner keeps publishing to a
            await wait_for(lambda: len(a.monitors) == 1, 1.0, "b's token to vanish")
            publish_round(bus, clock, 4)
            await wait_for(lambda: a.belief.round == 4 and a.routes["ugv2"].round == 4, 1.0)
        finally:
            task_a.cancel()
    assert bus.is_open and bus.seq > 0


@pytest.mark.asyncio
async def test_liveliness_shows_planner_and_links_appearing_and_vanishing():
    """link_alive/link_lost and the planner's close show up as liveliness updates."""
    clock = FakeClock()
    cfg = planner_config()
    bus = PlannerBus(cfg, now=clock).open()
    try:
        state = MonitorState(MISSION)
        seen: list[LivelinessUpdate] = []
        async with MonitorBus(monitor_config(cfg)) as mon:
            async def watch():
                async for update in mon.updates():
                    state.apply(update)
                    if isinstance(update, LivelinessUpdate):
                        seen.append(update)
            task = asyncio.create_task(watch())
            try:
                await wait_for(lambda: state.planner_alive is True, 1.0, "planner token")
                bus.link_alive("uav1")
                bus.link_alive("ugv1")
                await wait_for(lambda: state.links == {"uav1": True, "ugv1": True}, 1.0)
                bus.link_lost("uav1")
                await wait_for(lambda: state.links["uav1"] is False, 1.0, "uav1 lost")
                assert state.links["ugv1"] is True
                bus.link_alive("uav1")  # a vehicle that returns
                await wait_for(lambda: state.links["uav1"] is True, 1.0, "uav1 back")
                bus.close()
                await wait_for(lambda: state.planner_alive is False, 2.0, "planner gone")
                await wait_for(lambda: not any(state.links.values()), 1.0, "links gone")
            finally:
                task.cancel()
        links = [(u.name, u.alive) for u in seen if u.role == "link"]
        assert ("uav1", False) in links and links[-1][1] is False
    finally:
        bus.close()


@pytest.mark.asyncio
async def test_malformed_payloads_are_counted_and_ignored(planner):
    """Garbage, a wrong schema, a mismatched vehicle and an unknown key never crash a monitor."""
    bus, clock = planner
    publish_mission(bus, clock, range(1, 2))
    state = MonitorState(MISSION)
    raw = _raw_client(bus.cfg)
    try:
        async with MonitorBus(monitor_config(bus.cfg)) as mon:
            task = asyncio.create_task(follow(mon, state))
            try:
                await wait_for(lambda: state.snapshot_received, 1.0)
                ks = bus.keys
                good = bus.snapshot().belief
                raw.put(ks.belief, b"{not json")
                raw.put(ks.belief, _belief_json(schema=99))
                raw.put(ks.round, b"[]")
                raw.put(ks.route("uav1"), bus.snapshot().routes["uav2"].to_json())
                raw.put(f"{ks.prefix}/nonsense", b"{}")
                raw.put(ks.events, "x" * 10_000)
                await wait_for(lambda: state.rejected == 6, 2.0, "6 rejections")
                assert mon.stats.rejected == 6
                assert state.belief == good and state.routes["uav1"].vehicle == "uav1"
                publish_round(bus, clock, 2)  # still alive and following
                await wait_for(lambda: state.belief.round == 2, 1.0)
            finally:
                task.cancel()
    finally:
        raw.close()


@pytest.mark.asyncio
async def test_restarted_planner_is_followed_with_a_fresh_snapshot():
    """The planner closes and a new run opens on the same endpoint: the monitor shows the new run."""
    cfg = planner_config()
    clock = FakeClock()
    state = MonitorState(MISSION)
    first = PlannerBus(cfg, now=clock).open()
    try:
        publish_mission(first, clock, range(1, 4))
        async with MonitorBus(monitor_config(cfg)) as mon:
            task = asyncio.create_task(follow(mon, state))
            try:
                await wait_for(lambda: state.snapshot_received, 1.0)
                old_run = state.run
                first.close()
                await wait_for(lambda: state.planner_alive is False, 2.0)
                with PlannerBus(cfg, now=clock) as second:
                    publish_mission(second, clock, range(1, 2))
                    await wait_for(lambda: state.run == second.run and state.round is not None
                                   and state.belief is not None, 5.0, "the new run")
                    assert state.run != old_run and state.round.round == 1
                    assert mon.stats.snapshots == 2
            finally:
                task.cancel()
    finally:
        first.close()


@pytest.mark.asyncio
async def test_monitor_without_planner_fails_fast_and_discovery_finds_missions():
    """No listener: BusConnectError within the timeout; with one, discovery names its mission."""
    cfg = planner_config()
    started = time.monotonic()
    with pytest.raises(BusConnectError, match="no Zenoh session"):
        async with MonitorBus(monitor_config(cfg, connect_timeout_s=0.5)):
            pass
    assert time.monotonic() - started < 2.0
    with PlannerBus(cfg):
        assert await discover_missions(cfg.listen, timeout_s=1.0) == [MISSION]
    # a mission nobody plans: the snapshot query ends at once without a reply
    with PlannerBus(cfg):
        async with MonitorBus(monitor_config(BusConfig("other", listen=cfg.listen))) as mon:
            async with asyncio.timeout(2.0):
                async for update in mon.updates():
                    if isinstance(update, SnapshotDone):
                        assert update.received is False
                        break


_STALLED_MONITOR = textwrap.dedent("""
    import asyncio, sys
    from planner.bus.config import BusConfig
    from planner.bus.monitor_side import MonitorBus
    async def main():
        cfg = BusConfig(sys.argv[1], "client", connect=(sys.argv[2],))
        async with MonitorBus(cfg) as bus:
            async for update in bus.updates():
                print(type(update).__name__, flush=True)
    asyncio.run(main())
""")


def test_a_stalled_monitor_blocks_a_put_for_at_most_block_timeout(planner):
    """A SIGSTOPped monitor process blocks planner puts for ~block_timeout_s (0.5 s), not 5 s."""
    bus, clock = planner
    proc = subprocess.Popen([sys.executable, "-c", _STALLED_MONITOR, MISSION, bus.cfg.listen[0]],
                            cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip()  # joined
        deadline = time.monotonic() + 5
        while bus.queries_answered == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        proc.send_signal(signal.SIGSTOP)
        mu, sigma, resolved = beliefs(1, n=2000)  # ~100 KB a message fills the pipes fast
        worst, started = 0.0, time.monotonic()
        while time.monotonic() - started < 1.5:
            t = time.monotonic()
            bus.publish_belief(1, mu, sigma, resolved)
            worst = max(worst, time.monotonic() - t)
        # Zenoh's default would block 5 s; ours closes the stalled link after 0.5 s
        assert 0.2 < worst < bus.cfg.block_timeout_s + 0.5, worst
        bus.publish_event("plan", "still publishing")
    finally:
        proc.send_signal(signal.SIGCONT)
        proc.kill()
        proc.wait(5)
        proc.stdout.close()


_OPEN_AND_CLOSE = textwrap.dedent("""
    import asyncio, sys
    from planner.bus.config import BusConfig
    from planner.bus.endpoints import free_local_endpoint
    from planner.bus.monitor_side import MonitorBus
    from planner.bus.planner_side import PlannerBus
    async def main():
        cfg = BusConfig("exit-test", listen=(free_local_endpoint(),))
        with PlannerBus(cfg) as bus:
            bus.publish_round(1, "sensing")
            bus.link_alive("uav1")
            mcfg = BusConfig("exit-test", "client", connect=cfg.listen)
            async with MonitorBus(mcfg) as mon:
                async for update in mon.updates():
                    if type(update).__name__ == "SnapshotDone":
                        break
        print("closed", flush=True)
    asyncio.run(main())
""")


def test_no_hang_at_interpreter_exit():
    """A process that opens and closes a PlannerBus and a MonitorBus exits within seconds."""
    started = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", _OPEN_AND_CLOSE], cwd=ROOT, capture_output=True,
                          text=True, timeout=15)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "closed"
    assert time.monotonic() - started < 8


def test_site_belief_rejects_negative_ids():
    """Site ids are array indices: negative ids are refused."""
    with pytest.raises(ValidationError):
        SiteBelief(id=-1, mu=0.0, sigma=0.0, resolved=False)
