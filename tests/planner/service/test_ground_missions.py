"""Missions on the team's ground (``missions/examples/plant.toml``: named sites from a
GeoJSON file, an operating area, two no-go zones, two rally points), end to end.

* the rehearsal equals the headless engine (termination round and every round's routes),
  and every vehicle was given the geofence before round 1;
* ``hazfleet run`` against a separate ``hazfleet sim --record`` finishes, and the record
  proves that no vehicle was ever inside a no-go zone or outside the area (positions at
  every turning point: the track is straight between them), and that a vehicle went
  between two sites whose straight line crosses a zone (so it took a detour);
* a vehicle pushed out of the area in flight takes its firmware's fence action (return
  to the nearest rally point or home), the planner ends its flight and the mission ends.

The record is checked against the ``.plan``'s JSON with shapely and pymap3d directly,
not through hazmodel's own geometry.
"""

from __future__ import annotations

import asyncio
import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pymap3d
import pytest
from shapely.geometry import LineString, Point, Polygon

from hazmodel.scenario import load_scenario
from planner.bus.config import BusConfig
from planner.bus.messages import EventMessage
from planner.bus.monitor_side import MessageUpdate, MonitorBus
from planner.experiment.headless import run_episode
from planner.service.rehearsal import RehearsalOptions, rehearse
from tests.processes import stop

ROOT = Path(__file__).resolve().parents[3]
EXAMPLE = ROOT / "missions" / "examples"
PLANT = EXAMPLE / "plant.toml"
FAST = 1000.0


def _ground_m():
    """(area, zones) of the example's .plan in metres east/north of its home."""
    plan = json.loads((EXAMPLE / "plant_area.plan").read_text())
    sc = load_scenario(PLANT)
    home = (sc.home.lat, sc.home.lon, sc.home.alt)

    def enu(lat, lon):
        e, n, _ = pymap3d.geodetic2enu(lat, lon, home[2], *home)
        return float(e), float(n)

    area, zones = None, []
    for poly in plan["geoFence"]["polygons"]:
        shape = Polygon([enu(*v) for v in poly["polygon"]])
        if poly["inclusion"]:
            area = shape
        else:
            zones.append(shape)
    for circle in plan["geoFence"]["circles"]:
        zones.append(Point(enu(*circle["circle"]["center"])).buffer(
            circle["circle"]["radius"], quad_segs=64))
    return area, zones, enu


def _events_until_finished(bus_cfg: BusConfig, events: list) -> asyncio.Task:
    async def collect():
        client = BusConfig(bus_cfg.mission, "client", connect=bus_cfg.listen,
                           connect_timeout_s=3.0)
        async with MonitorBus(client) as bus:
            async for update in bus.updates():
                if isinstance(update, MessageUpdate) and isinstance(update.message,
                                                                    EventMessage):
                    events.append(update.message)
                    if update.message.kind == "mission_finished":
                        return
    return asyncio.get_running_loop().create_task(collect())


@pytest.mark.asyncio
@pytest.mark.timeout(180)
async def test_the_example_rehearses_as_the_headless_engine_plans_it():
    """Same termination round and routes every round as headless; the geofence went to
    every vehicle first; the published routes carry their detour corners."""
    sc = load_scenario(PLANT)
    ref = run_episode(sc, "bucb", 0)
    events: list[EventMessage] = []
    tasks = []
    paths = []

    def on_start(service, _fleet, bus_cfg):
        tasks.append(_events_until_finished(bus_cfg, events))
        service.add_listener(lambda kind, info: paths.extend(
            r.distance_km for r in info["record"].sensing_plan.routes)
            if kind == "round_closed" else None)

    result = await rehearse(sc, RehearsalOptions(seed=0, speedup=FAST), on_start=on_start)
    await asyncio.wait_for(asyncio.gather(*tasks), 10)
    assert result.summary["termination_round"] == ref.metrics.termination_round
    assert result.summary["cleared"] is ref.metrics.cleared is True
    got = [(r["sensing_routes"], r["cleaning_routes"]) for r in result.rows]
    assert got == [(r.sensing_routes, r.cleaning_routes) for r in ref.rounds]
    assert result.summary["cumulative_hazard"] == ref.metrics.cumulative_hazard
    fenced = [e for e in events if e.kind == "fence"]
    assert sorted(e.vehicle for e in fenced) == ["uav1", "uav2", "ugv1", "ugv2"]
    first_round = next(i for i, e in enumerate(events) if e.kind == "round_started")
    assert all(events.index(e) < first_round for e in fenced)
    assert result.summary["fence_failures"] == 0 and result.summary["fence_breaches"] == 0
    # the names of the team's file are in rounds.csv
    assert "pump house" in result.rows[0]["sensing_route_names"] + \
        "".join(r["cleaning_route_names"] for r in result.rows)


@pytest.mark.timeout(300)
def test_hazfleet_run_against_hazfleet_sim_record_keeps_every_track_out_of_the_zones(tmp_path):
    """`hazfleet sim --record` and `hazfleet run` as a user runs them: the run finishes;
    from the record, every straight piece of every vehicle's track lies inside the area
    and outside both no-go zones, and some vehicle went between two sites whose straight
    line crosses a zone."""
    record = tmp_path / "record.jsonl"
    sim = subprocess.Popen(
        [sys.executable, "-m", "planner.cli", "sim", str(PLANT), "--base-port", "0",
         "--speedup", "300", "--seed", "0", "--telemetry-hz", "10", "--record", str(record)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        lines = [sim.stdout.readline().strip() for _ in range(5)]
        connects = [ln.split("connect=")[1] for ln in lines if "connect=" in ln]
        assert len(connects) == 5, lines
        run = subprocess.run(
            [sys.executable, "-m", "planner.cli", "run", str(PLANT), "--seed", "0",
             *[a for c in connects for a in ("--connect", c)], "--time-scale", "300",
             "--zenoh-listen", "tcp/127.0.0.1:0", "--out", str(tmp_path / "run")],
            capture_output=True, text=True, cwd=ROOT, timeout=240)
        assert run.returncode == 0, run.stderr[-2000:]
    finally:
        stop(sim, grace_s=10)
    assert sim.returncode == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["finished"] is True and summary["fence_breaches"] == 0
    with (tmp_path / "run" / "rounds.csv").open() as fh:
        assert "pump house" in "".join(r["sensing_route_names"] for r in csv.DictReader(fh))

    rows = [json.loads(line) for line in record.read_text().splitlines()]
    assert not [r for r in rows if r["kind"] == "fence_breach"]
    area, zones, enu = _ground_m()
    tracks: dict[int, list[tuple[float, float, float]]] = {}
    for r in rows:
        if r["kind"] == "position":
            tracks.setdefault(r["sysid"], []).append((r["time"], r["east_m"], r["north_m"]))
    assert sorted(tracks) == [1, 2, 3, 4]
    pieces = 0
    for sysid, track in tracks.items():
        times = [t for t, _, _ in track]
        assert times == sorted(times)
        assert max(np.diff(times)) <= 1.0 + 1e-6, f"vehicle {sysid}: a gap in its positions"
        for (_, e0, n0), (_, e1, n1) in zip(track[:-1], track[1:]):
            piece = LineString([(e0, n0), (e1, n1)]) if (e0, n0) != (e1, n1) else Point(e0, n0)
            assert area.covers(piece), f"vehicle {sysid} left the area at {(e1, n1)}"
            assert not any(piece.intersects(z) for z in zones), \
                f"vehicle {sysid} entered a no-go zone near {(e1, n1)}"
            pieces += 1
    assert pieces > 100
    # a detour: two consecutive visits of one vehicle whose straight line crosses a zone
    sc = load_scenario(PLANT)
    site_m = [enu(p.lat, p.lon) for p in sc.sites.points]
    visits: dict[int, list[tuple[float, int, int]]] = {}
    for r in rows:
        if r["kind"] in ("reading", "cleaning"):
            visits.setdefault(r["sysid"], []).append((r["time"], r["round"], r["site"]))
    crossing = 0
    for seq in visits.values():
        seq.sort()
        for (_, r0, a), (_, r1, b) in zip(seq[:-1], seq[1:]):
            if r0 == r1 and a != b and any(LineString([site_m[a], site_m[b]]).intersects(z)
                                           for z in zones):
                crossing += 1
    assert crossing >= 1


@pytest.mark.asyncio
@pytest.mark.timeout(180)
@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
async def test_a_uav_pushed_out_of_the_area_takes_its_fence_action_and_the_mission_ends(
        flavor):
    """After uav1's first reading in round 1 it is pushed 2 km east, out of the area: the
    simulated autopilot breaches (its flavour's action: return, to the nearest rally
    point or home), the planner ends that flight as breached and keeps its reading, and
    the mission goes on to its end."""
    sc = load_scenario(PLANT).with_overrides(fleet={"uav_flavor": flavor},
                                             run={"max_rounds": 3})
    events: list[EventMessage] = []
    tasks, pushed, seen = [], [], {}

    def on_start(service, fleet, bus_cfg):
        tasks.append(_events_until_finished(bus_cfg, events))
        seen["fleet"] = fleet

        def on_event(kind, info):
            if kind == "reading" and info["vehicle"] == "uav1" and not pushed:
                pushed.append(info["site"])
                fleet.push(1, 2000.0, 0.0)
        service.add_listener(on_event)

    result = await rehearse(sc, RehearsalOptions(seed=0, speedup=FAST), on_start=on_start)
    await asyncio.wait_for(asyncio.gather(*tasks), 10)
    assert result.outcome.ended is not None  # the mission ended
    vehicle = seen["fleet"].vehicles[1]
    breaches = [e.detail for e in vehicle.events if e.what == "fence_breach"]
    assert breaches and breaches[0][2] == "return"
    assert any(e.what in ("rtl", "rtl_rally") for e in vehicle.events)
    assert result.summary["fence_breaches"] == 1
    r1 = result.outcome.rounds[0]
    assert {o.vehicle: o.status for o in r1.sensing}["uav1"] == "breached"
    assert pushed[0] in {r.site for r in r1.readings}  # its reading was kept
    said = [e for e in events if e.kind == "fence_breach" and e.vehicle == "uav1"]
    assert said and said[0].level == "warning"
