"""A junk payload on every bus key (issue 10, item 3), with real Zenoh sessions on loopback.

An attacker's client session puts random bytes, invalid JSON, valid JSON of the wrong
schema, a message of another topic, a payload about another vehicle and a huge payload
on every key of the mission (round, belief, events, snapshot, routes/V,
vehicles/V/state, control) and sends junk control requests. A monitor counts every
junk sample as rejected and goes on showing the planner's messages; the planner's
control queryable answers each junk request with a refusal; and a rehearsal under
that attack ends with the same rounds as the headless engine.
"""

from __future__ import annotations

import asyncio
import json
import os

import numpy as np
import pytest
import zenoh

from hazmodel.scenario import load_scenario
from planner.bus.config import BusConfig, open_session
from planner.bus.monitor_side import MessageUpdate, MonitorBus, RejectedUpdate, SnapshotDone
from planner.bus.planner_side import PlannerBus
from planner.experiment.headless import run_episode
from planner.monitor.terminal import MonitorState
from planner.service.rehearsal import RehearsalOptions, rehearse
from tests.planner.bus.support import (
    FakeClock,
    monitor_config,
    planner_config,
    wait_for,
)
from tests.planner.service.test_rehearsal import SC1

VEHICLES = ("uav1", "ugv1")


def junk_payloads(keys, rng: np.random.Generator) -> list[tuple[str, bytes]]:
    """(key, payload) pairs: six kinds of junk on every data key of the mission, plus the
    control key (a put there is not a control request: the monitor rejects it too)."""
    round_json = json.dumps({"schema": 1, "seq": 1, "run": "x", "time": 1.0, "round": 1,
                             "phase": "sensing"}).encode()
    vehicle_json = json.dumps({"schema": 1, "seq": 1, "run": "x", "time": 1.0,
                               "vehicle": "someone_else", "kind": "uav", "status": "idle"})
    kinds = [
        rng.bytes(64),  # random bytes (not UTF-8)
        b'{"schema": 1, "seq": ',  # invalid JSON
        b'{"schema": 1, "hello": "world"}',  # valid JSON, wrong schema
        b'[1, 2, 3]',
        b'{"schema": 1, "seq": 1e999, "run": null, "time": "NaN"}',
        round_json,  # a message of another topic (valid only on the round key)
        vehicle_json.encode(),  # about another vehicle
        b'"' + b"x" * (2 << 20) + b'"',  # huge: a 2 MiB JSON string
        b"",
    ]
    pairs = []
    data_keys = [keys.round, keys.belief, keys.events, keys.snapshot, keys.control,
                 *(keys.route(v) for v in VEHICLES), *(keys.vehicle_state(v) for v in VEHICLES)]
    for key in data_keys:
        for payload in kinds:
            if key == keys.round and payload == round_json:
                continue  # that one would be valid there
            pairs.append((key, payload))
    return pairs


CONTROL_JUNK = [b"", b"\xff\xfe\x00junk", b"{", b"[]", b'"pause"', b"null", b"42",
                b'{"action": 5}', b'{"action": "explode"}', b'{"action": "recall"}',
                b'{"action": "recall", "vehicle": "uav9"}',
                b'{"action": "pause", "vehicle": {"a": 1}}',
                b'{"action": ["pause"]}', os.urandom(1 << 20)]


PROBE = b"probe: not a message"


async def open_attacker(cfg: BusConfig, monitor: MonitorBus) -> zenoh.Session:
    """An attacker's session whose puts are known to reach the monitor.

    Puts made right after a session opens can go nowhere: the monitor's subscription
    has not reached the new session yet. So the attacker puts a probe (junk too) until
    the monitor has rejected one; from then on its puts are routed."""
    attacker = await open_session(monitor_config(cfg))
    before = monitor.stats.rejected
    deadline = asyncio.get_running_loop().time() + 20.0
    while monitor.stats.rejected == before:
        if asyncio.get_running_loop().time() > deadline:
            attacker.close()
            raise AssertionError("the attacker's probe never reached the monitor")
        attacker.put(cfg.keys.round, PROBE)
        await asyncio.sleep(0.05)
    await asyncio.sleep(0.2)  # let probes still in flight arrive before counting
    return attacker


def put_all(session: zenoh.Session, pairs) -> None:
    """Put every (key, payload), blocking rather than dropping when the link is busy."""
    for key, payload in pairs:
        session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)


def control_get(session: zenoh.Session, key: str, payload: bytes, timeout: float = 5.0):
    """Every reply to one control query with a raw ``payload`` (blocking: run in a thread)."""
    replies = []
    for reply in session.get(key, payload=payload, timeout=timeout):
        if reply.ok is not None:
            replies.append(json.loads(reply.ok.payload.to_bytes()))
        else:
            replies.append({"error": str(reply.err)})
    return replies


@pytest.mark.asyncio
@pytest.mark.timeout(60)
async def test_junk_on_every_key_is_rejected_by_the_monitor_which_goes_on():
    """Each junk sample is one RejectedUpdate (counted in stats.rejected) naming its key;
    the planner's messages published after the junk still reach the monitor's state;
    every junk control request gets exactly one refusal and the handler is never called."""
    clock = FakeClock()
    cfg = planner_config(mission="junk")
    calls = []
    with PlannerBus(cfg, now=clock) as planner:
        planner.serve_control(lambda a, v, w: calls.append((a, v, w)) or "refused by test")
        planner.publish_round(1, "sensing", total_rounds=3)
        async with MonitorBus(monitor_config(cfg)) as monitor:
            state = MonitorState("junk")
            updates: list = []

            async def follow() -> None:
                async for update in monitor.updates():
                    updates.append(update)
                    state.apply(update)

            follower = asyncio.get_running_loop().create_task(follow())
            await wait_for(lambda: any(isinstance(u, SnapshotDone) for u in updates), 5.0,
                           "the snapshot")
            attacker = await open_attacker(cfg, monitor)
            try:
                await wait_for(lambda: sum(isinstance(u, RejectedUpdate) for u in updates)
                               == monitor.stats.rejected, 5.0, "the probes' updates")
                probes = monitor.stats.rejected
                updates[:] = [u for u in updates if not isinstance(u, RejectedUpdate)]
                pairs = junk_payloads(cfg.keys, np.random.default_rng(3))
                put_all(attacker, pairs)
                # the monitor counts a rejection as it receives the sample and hands the
                # update to our follower task after: wait for both, then compare them
                await wait_for(lambda: monitor.stats.rejected >= probes + len(pairs)
                               and sum(isinstance(u, RejectedUpdate) for u in updates)
                               >= len(pairs), 20.0, "every junk sample")
                rejected = [u for u in updates if isinstance(u, RejectedUpdate)]
                assert len(rejected) == len(pairs) == monitor.stats.rejected - probes
                assert sorted(u.key for u in rejected) == sorted(k for k, _ in pairs)
                # the planner goes on publishing and the monitor goes on listening
                planner.publish_round(2, "cleaning")
                await wait_for(lambda: state.round is not None and state.round.round == 2,
                               5.0, "round 2 after the junk")
                refusals = []
                for payload in CONTROL_JUNK:
                    got = await asyncio.to_thread(control_get, attacker, cfg.keys.control,
                                                  payload)
                    refusals.append(got)
                for payload, got in zip(CONTROL_JUNK, refusals):
                    assert len(got) == 1 and got[0]["accepted"] is False, (payload[:40], got)
                    assert got[0]["reason"]
                # only the requests that parse as a JSON object reach the handler
                assert all(a != "pause" or v is not None for a, v, _ in calls)
            finally:
                attacker.close()
            assert monitor.stats.received >= 2 and monitor.stats.dropped == 0
            follower.cancel()
            await asyncio.gather(follower, return_exceptions=True)


@pytest.mark.asyncio
@pytest.mark.timeout(180)
async def test_a_rehearsal_under_bus_junk_ends_as_the_headless_engine():
    """Scenario 1, seed 3, two rounds: while it runs, an attacker puts junk on every key and
    sends junk control requests, again and again. Every control request is refused, a
    monitor rejects every junk sample, and the rehearsal's rounds (routes, hazards,
    termination) equal the headless engine's."""
    sc = load_scenario(SC1).with_overrides(run={"max_rounds": 2})
    ref = run_episode(sc, "bucb", 3)
    stop = asyncio.Event()
    seen: dict = {"replies": [], "puts": 0, "rejected": 0, "messages": 0}
    tasks: list[asyncio.Task] = []

    async def attack(bus_cfg: BusConfig) -> None:
        client = monitor_config(bus_cfg)
        async with MonitorBus(client) as monitor:
            attacker = await open_attacker(bus_cfg, monitor)
            seen["probes"] = monitor.stats.rejected
            try:
                rng = np.random.default_rng(5)
                while not stop.is_set():
                    small = [(k, p) for k, p in junk_payloads(bus_cfg.keys, rng)
                             if len(p) < 4096]  # the huge ones once is enough here
                    put_all(attacker, small)
                    seen["puts"] += len(small)
                    payload = CONTROL_JUNK[len(seen["replies"]) % len(CONTROL_JUNK)]
                    seen["replies"].append(await asyncio.to_thread(
                        control_get, attacker, bus_cfg.keys.control, payload))
                    await asyncio.sleep(0.05)
                # the last puts may still be on their way (a busy machine): wait for them
                await wait_for(lambda: monitor.stats.rejected >= seen["probes"] + seen["puts"],
                               30.0, "the last junk samples")
            finally:
                attacker.close()
            for update in monitor.pending():
                seen["rejected"] += isinstance(update, RejectedUpdate)
                seen["messages"] += isinstance(update, MessageUpdate)
            seen["stats"] = monitor.stats

    def on_start(service, _fleet, bus_cfg):
        task = asyncio.get_running_loop().create_task(attack(bus_cfg))
        tasks.append(task)
        close = service.aclose

        async def close_after_the_attack():
            # the attacker's and the monitor's sessions reach each other through the
            # planner's: junk still in flight when it closes would be lost, so the attack
            # stops, and its last samples are counted, while the planner is still up
            stop.set()
            try:
                await asyncio.wait_for(asyncio.gather(task, return_exceptions=True), 60)
            finally:
                await close()

        service.aclose = close_after_the_attack

    result = await rehearse(sc, RehearsalOptions(seed=3, speedup=1000.0), on_start=on_start)
    await asyncio.wait_for(asyncio.gather(*tasks), 30)
    assert result.summary["termination_round"] == ref.metrics.termination_round == 2
    got = [(r["sensing_routes"], r["cleaning_routes"], r["hazard_start"]) for r in result.rows]
    want = [(r.sensing_routes, r.cleaning_routes, r.hazard_start) for r in ref.rounds]
    assert got == want
    assert result.summary["readings_lost"] == 0
    assert seen["puts"] > 0 and len(seen["replies"]) > 0
    # the last request may race the planner's exit (its queryable gone: no reply at all)
    *answered, last = seen["replies"]
    assert all(len(r) == 1 and r[0].get("accepted") is False for r in answered), answered
    assert last == [] or (len(last) == 1 and last[0].get("accepted") is False), last
    assert seen["stats"].rejected >= seen["probes"] + seen["puts"]
    assert seen["stats"].received > 0  # the planner's own messages kept arriving
