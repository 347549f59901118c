"""Flying on packs, rehearsed (the simulated fleet, the planner service, the bus, one
process): scenario 2 on 4-minute packs equals its headless run, every sortie within its
pack, swapped and back, no failsafe; a pack that fails mid-sortie trips its failsafe, the
flight ends with its readings and the mission still ends."""

from __future__ import annotations

import asyncio
from pathlib import Path

from hazmodel.scenario import load_scenario
from planner.experiment.headless import run_episode_detail
from planner.metrics import routes_text
from planner.service.config import site_positions
from planner.service.rehearsal import RehearsalOptions, rehearse
from tests.planner.service.packs_journal import check_uploads_within_packs, in_order

ROOT = Path(__file__).resolve().parents[3]
PACKS = load_scenario(ROOT / "missions" / "scenario2_packs.toml")
SC1_PACKS = load_scenario(ROOT / "missions" / "scenario1.toml").with_overrides(
    fleet={"uav_endurance_min": 4, "battery_swap_min": 2})


def _routes(records):
    return [(routes_text(r.sensing_plan), routes_text(r.cleaning_plan)) for r in records]


def test_scenario2_on_packs_rehearsed_equals_headless(tmp_path):
    """Rehearsed at 500x with the preflight check: the same rounds and routes as headless,
    cleared, every UAV sortie within the pack it reported, packs swapped (the world's
    field team, 2 minutes each) and the UAVs back in the next round, no failsafe."""
    journal = tmp_path / "journal.sqlite"
    result = asyncio.run(rehearse(PACKS, RehearsalOptions(seed=0, speedup=500.0,
                                                         journal=journal)))
    head = run_episode_detail(PACKS, "bucb", 0)
    assert _routes(result.outcome.rounds) == _routes(head.records)
    s = result.summary
    assert s["cleared"] and s["termination_round"] == head.result.metrics.termination_round
    assert s["battery_failsafes"] == 0 and s["pack_swaps"] >= 4
    assert s["vehicles_aborted"] == 0 and s["vehicles_timed_out"] == 0
    checked = check_uploads_within_packs(journal, PACKS, site_positions(PACKS, 0))
    assert checked == sum(len([r for r in rec.sensing_plan.routes if r.sites])
                          for rec in result.outcome.rounds)
    rows = in_order(journal)
    kinds = [k for _w, k, _b, _s in rows]
    assert "preflight_table" in kinds and "swap_pack" in kinds
    fresh = [b for w, k, b, _s in rows if w == "event" and k == "battery" and b["pct"] == 100]
    assert {b["vehicle"] for b in fresh} >= {"uav1", "uav2"}  # the swaps reported done


def test_a_pack_that_fails_mid_sortie_trips_its_failsafe_and_the_mission_ends(tmp_path):
    """uav1's pack fails (the sim's battery fault) right after its second reading of
    round 2: its failsafe returns it, its flight ends there with the readings it sent,
    the rest is planned again, the pack is swapped and the mission ends."""
    journal = tmp_path / "journal.sqlite"
    failed: list[tuple[int, int]] = []

    def on_start(service, fleet, _bus):
        readings: list[int] = []

        def listen(kind, info):
            if kind == "reading" and info["vehicle"] == "uav1" and info["round"] == 2:
                readings.append(info["site"])
                if len(readings) == 2 and not failed:
                    fleet.fail_battery(1)
                    failed.append((info["round"], info["site"]))

        service.add_listener(listen)

    result = asyncio.run(rehearse(SC1_PACKS, RehearsalOptions(seed=1, speedup=300.0,
                                                              journal=journal),
                                  on_start=on_start))
    assert failed and result.outcome.ended is not None
    s = result.summary
    assert s["battery_failsafes"] == 1
    rec2 = result.outcome.rounds[1]
    got = [r.site for r in rec2.readings if r.site in rec2.sensing_plan.route_of("uav1").sites]
    planned = rec2.sensing_plan.route_of("uav1").sites
    assert got == list(planned[:len(got)]) and 2 <= len(got) < len(planned)
    (uav1,) = [o for o in rec2.sensing if o.vehicle == "uav1"]
    assert uav1.status == "aborted"
    rows = in_order(journal)
    swaps = [b["vehicle"] for w, k, b, _s in rows if k == "swap_pack"]
    assert "uav1" in swaps
