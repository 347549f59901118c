"""A seeded run over UDP: two UAVs sense 10 sites through fleet_link, readings are
attributed by ReadingCollector, and their noise is the scenario's (statistically).

Each UAV's route visits its 5 sites, each 6 times in a row (the world's visit
counter gives every pass its own noise draw), in round 1, then again after
the round signal (MAV_CMD_USER_1 to the world component, via fleet_link's
CommandTransaction) in round 2. Readings are not clipped in this scenario, so
``reading - true hazard`` must be N(0, noise_std^2).
"""

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as m2

from fleet_link.client import ClientConfig, VehicleClient
from fleet_link.commands import CommandTransaction
from fleet_link.driver import attach_reading_collector, run_machine
from fleet_link.firmware import VehicleKind
from fleet_link.geo import GeoPoint, Site
from fleet_link.link import open_link
from fleet_link.readings import ReadingCollector, ReadingKind
from fleet_link.routes import RouteConfig, route_to_mission
from sitl_sim.fleet import FleetOptions, SimFleet, telemetry_rates
from sitl_sim.truth import ROUND_COMMAND
from tests.sitl_sim.helpers import scenario
from tests.waiting import wait_until_async

pytestmark = pytest.mark.asyncio

SCENARIO = """
[sites]
count = 10
[fleet]
uavs = 2
ugvs = 1
uav_max_distance_km = 20.0
uav_speed_mps = 15.0
[hazard]
noise_std = 5.0
clip_readings = false
growth_rate_max = 0.2
"""
REPEATS = 6


async def _fly(fleet, clients, routes, collector):
    """Upload and start both routes, then wait (a generous real-time deadline, never a
    fixed sleep) until both missions are complete and disarmed and this flight's readings
    have all arrived; fail naming what is missing if the deadline passes."""
    expected = len(collector.readings) + sum(len(r.seq_to_site) for r in routes.values())
    for sysid, client in clients.items():
        result = await client.upload_route(routes[sysid], collector=collector)
        assert result.ok, result.error
        assert (await client.start_mission()).ok

    def done() -> bool:
        return (all(fleet.vehicles[s].mission_state == m2.MISSION_STATE_COMPLETE
                    and not fleet.vehicles[s].armed for s in clients)
                and len(collector.readings) >= expected)

    await wait_until_async(done, 50.0, lambda: (
        f"both missions and every reading: {len(collector.readings)} of {expected} readings, "
        f"mission states { {s: fleet.vehicles[s].mission_state for s in clients} }, counters "
        f"{collector.counters}"), interval=0.02)


async def test_two_uavs_sense_ten_sites_with_the_scenario_noise():
    """Every reading arrives attributed to the right site (collector: nothing dropped),
    equals the world's record, and reading - truth has mean ~0 and std ~noise_std over
    120 readings in two rounds; round 2 readings carry round 2 and the evolved truth."""
    sc = scenario(SCENARIO)
    link = await open_link("udpin:127.0.0.1:0")
    try:
        # telemetry at most 20 datagrams a stream per real second: at 100x the sim's
        # default 10-Hz position stream is 1,000 a second per vehicle, which fills the
        # ground socket's buffer in a stall of the test's loop and drops readings with it
        opts = FleetOptions(seed=42, speedup=100.0, remote=link.local_address,
                            **telemetry_rates(100.0, 20.0))
        async with SimFleet(sc, opts) as fleet:
            world = fleet.world
            home = GeoPoint(sc.home.lat, sc.home.lon, sc.home.alt)
            sites = {i: Site(i, p) for i, p in world.sites_geodetic().items()}
            cfg = RouteConfig(survey_alt_m=30.0, sensing_dwell_s=0.5)
            routes = {}
            for sysid, own in ((1, range(0, 5)), (2, range(5, 10))):
                route = [s for s in own for _ in range(REPEATS)]
                flavor = fleet.vehicles[sysid].flavor
                routes[sysid] = route_to_mission(route, sites, home, VehicleKind.COPTER,
                                                 config=cfg, flavor=flavor)
            collector = ReadingCollector()
            sub = attach_reading_collector(link, collector)
            clients = {s: VehicleClient(link, s, config=ClientConfig(heartbeat_timeout=5.0))
                       for s in (1, 2)}
            try:
                for c in clients.values():
                    await c.connect()
                truth1 = world.truth().hazard
                await _fly(fleet, clients, routes, collector)
                # the round signal, over MAVLink, twice (the retry is harmless)
                for _ in range(2):
                    res = await run_machine(link, 250, CommandTransaction(
                        250, 1, ROUND_COMMAND, (2,), timeout=0.3, retries=5))
                    assert res.ok and res.result_param2 == 2
                assert world.round == 2 and world.evolutions == 1
                truth2 = world.truth().hazard
                await _fly(fleet, clients, routes, collector)
            finally:
                for c in clients.values():
                    c.close()
                sub.close()
    finally:
        await link.close()

    got = collector.readings
    assert len(got) == 2 * 2 * 5 * REPEATS
    assert collector.counters.dropped == 0
    assert all(a.reading.kind is ReadingKind.HAZARD for a in got)
    for a in got:  # attributed to the site of its seq, by the sending UAV's own mission
        assert routes[a.sysid].seq_to_site[a.reading.seq] == a.site_id
    # the values are the world's draws for (site, round, world visit)
    records: dict[tuple, list[float]] = {}
    for r in world.readings:
        records.setdefault((r.sysid, r.site, r.round), []).append(r.value)
    for a in got:
        values = records[(a.sysid, a.site_id, a.reading.round)]
        assert any(abs(v - a.reading.value) <= 1e-4 * max(1.0, abs(v)) for v in values)
    residuals = []
    for a in got:
        truth = truth1 if a.reading.round == 1 else truth2
        residuals.append(a.reading.value - truth[a.site_id])
    residuals = np.asarray(residuals)
    n = len(residuals)
    assert abs(residuals.mean()) < 3 * 5.0 / np.sqrt(n)
    assert 0.75 * 5.0 < residuals.std(ddof=1) < 1.25 * 5.0
    # each site: 6 passes per round, each its own seq (reading visit 0) and its own noise
    by_site = collector.by_site()
    assert sorted(by_site) == list(range(10))
    for readings in by_site.values():
        r1 = [a.reading for a in readings if a.reading.round == 1]
        assert len(r1) == REPEATS and {r.visit for r in r1} == {0}
        assert len({r.value for r in r1}) == REPEATS
    assert not np.array_equal(truth1, truth2)
