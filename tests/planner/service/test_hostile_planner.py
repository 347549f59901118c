"""A running planner under hostile input on its links (issue 10, item 3).

* The fuzzer of :mod:`tests.fuzzers` (``fuzz_planner``): while a two-round rehearsal of
  scenario 1 flies, every link of the planner gets junk datagrams over UDP from an
  attacker's socket (random and mutated bytes, CRC-valid random messages, spoofed
  heartbeats, acks, progress, readings and failsafe texts in the fleet's names) and, as
  a broken radio, corrupt bytes in the vehicles' own names. The mission ends with the
  headless engine's rounds, no reading lost, no callback failed, no error logged.
* A fleet member's sysid spoofed on *another* member's link (each simulated node has
  its own link, so a sysid's owner is per link): the planner believes a vehicle only
  on its own link, so neither a spoofed failsafe text nor the spoofer falling silent
  (a "lost" vehicle on the wrong link) reaches the mission.
"""

from __future__ import annotations

import asyncio
import socket

import pytest
from pymavlink.dialects.v20 import common as m2

from hazmodel.scenario import load_scenario
from planner.bus.messages import EventMessage
from planner.experiment.headless import run_episode
from planner.service.rehearsal import RehearsalOptions, rehearse
from tests.fuzzers import Budget, fuzz_planner
from tests.planner.service.test_rehearsal import SC1, _collect_events


@pytest.mark.asyncio
@pytest.mark.timeout(120)
async def test_junk_on_every_link_of_a_running_planner_changes_nothing():
    report = await fuzz_planner(Budget(cases=2500), seed=0, rounds=2)
    assert report.failures == [], "\n".join(report.failures[:20])
    assert report.cases > 0 and report.counters["rounds"] == 2
    assert report.counters["parse_errors"] > 0
    assert report.counters["registry_clash_messages_dropped"] \
        + report.counters["registry_unknown_source_dropped"] > 0
    assert report.kinds["udp_spoofed_sysid"] > 0


def _pack(msg, sysid: int) -> bytes:
    return msg.pack(m2.MAVLink(None, srcSystem=sysid, srcComponent=1))


@pytest.mark.asyncio
@pytest.mark.timeout(120)
async def test_a_vehicles_sysid_spoofed_on_another_link_never_reaches_the_mission():
    """Scenario 1, seed 3, three rounds (longer than the links' 3 s loss timeout): at the
    start an attacker heartbeats as uav1 on the world component's link and the rovers'
    links, and sends a failsafe STATUSTEXT and readings in uav1's name there, then falls
    silent. No ``vehicle_says`` nor ``vehicle_lost`` for uav1 reaches the events topic,
    nothing is lost, and the rounds equal the headless engine's."""
    sc = load_scenario(SC1).with_overrides(run={"max_rounds": 3})
    ref = run_episode(sc, "bucb", 3)
    events: list[EventMessage] = []
    tasks: list[asyncio.Task] = []
    sent = {"n": 0}

    async def attack(service) -> None:
        uav1 = service.slots["uav1"]
        targets = [link for link in service.links
                   if link is not service.fleet.link_of(uav1.role.sysid)]
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        try:
            sysid = uav1.role.sysid
            data = [0.0] * 58
            data[:7] = [1.0, 12345.0, 1.0, 0.0, 1.0, 150.0, 0.0]
            bad = [_pack(m2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3), sysid),
                   _pack(m2.MAVLink_statustext_message(2, b"Spoofed: failsafe, landing"), sysid),
                   _pack(m2.MAVLink_debug_float_array_message(0, b"HZFLEET", 1, data), sysid),
                   _pack(m2.MAVLink_mission_current_message(7, 9, 5), sysid)]
            for _ in range(3):
                for link in targets:
                    for packet in bad:
                        sock.sendto(packet, link.local_address)
                        sent["n"] += 1
                await asyncio.sleep(0.05)
        finally:
            sock.close()

    def on_start(service, _fleet, bus_cfg):
        loop = asyncio.get_running_loop()
        tasks.append(loop.create_task(_collect_events(bus_cfg, events)))
        tasks.append(loop.create_task(attack(service)))

    result = await rehearse(sc, RehearsalOptions(seed=3, speedup=1000.0), on_start=on_start)
    await asyncio.wait_for(asyncio.gather(*tasks), 10)
    assert sent["n"] > 0
    said = [e for e in events if e.kind == "vehicle_says"]
    lost = [e for e in events if e.kind in ("vehicle_lost", "vehicle_returned")]
    assert lost == [], lost
    assert said == [], said
    s = result.summary
    assert s["vehicles_lost"] == 0 and s["readings_lost"] == 0
    assert s["termination_round"] == ref.metrics.termination_round
    got = [(r["sensing_routes"], r["cleaning_routes"]) for r in result.rows]
    assert got == [(r.sensing_routes, r.cleaning_routes) for r in ref.rounds]
