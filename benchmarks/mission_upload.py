"""Benchmark: upload a 50-item mission to each of 8 vehicles at once on loopback UDP.

The vehicles are the simulator's (``sitl_sim.fleet.SimFleet``: PX4 or ArduPilot
behaviour, heartbeats and telemetry as an autopilot sends them), pointed at
one ground link (``udpin:127.0.0.1:0``) the way SITL vehicles are pointed at
a ground station, with the simulator's seeded packet loss in both
directions. A ``FleetClient`` fans out to all 8 at once. Each scenario is run
for a few seeds, unsigned and with MAVLink 2 signing on both sides (the ground
link and every simulated vehicle holding one key), side by side: the ratio
signed/unsigned is the cost of signing. Figures are printed, nothing is asserted.

Run: ``.venv/bin/python benchmarks/mission_upload.py [--vehicles 8] [--items 50] [--seeds 3]``
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import statistics
import time

from fleet_link.client import ClientConfig
from fleet_link.fleet_client import FleetClient
from fleet_link.link import open_link
from fleet_link.mission.items import MissionItem, missions_equal
from fleet_link.signing import SigningConfig, passphrase_key
from hazmodel.scenario import parse_scenario
from sitl_sim.fleet import FleetOptions, SimFleet

FLAVORS = ("px4", "ardupilot")


def mission(n: int, sysid: int) -> tuple[MissionItem, ...]:
    """``n`` waypoints, distinct per vehicle."""
    return tuple(
        MissionItem.waypoint(i, 47.0 + sysid * 0.01 + i * 1e-4, 8.5 + i * 1e-4, 20.0 + i % 7)
        for i in range(n)
    )


KEY = passphrase_key("benchmark")


async def run_once(
    n_vehicles: int, n_items: int, loss: float, seed: int, flavor: str, signed: bool = False
) -> tuple[float, int, int]:
    """Upload to all vehicles at once; return (seconds, vehicles ok, total retries)."""
    uavs = max(1, n_vehicles // 2)
    sc = parse_scenario(f'name = "upload"\n[fleet]\nuavs = {uavs}\nugvs = {n_vehicles - uavs}\n')
    ground_key = SigningConfig(KEY, time.time) if signed else None
    link = await open_link("udpin:127.0.0.1:0", signing=ground_key)
    opts = FleetOptions(flavor=flavor, loss=loss, seed=seed, remote=link.local_address,
                        signing=SigningConfig(KEY, time.time) if signed else None)
    fleet = FleetClient(link, max_concurrency=n_vehicles, config=ClientConfig())
    try:
        async with SimFleet(sc, opts) as sim:
            sysids = sorted(sim.vehicles)
            await asyncio.gather(*(fleet.vehicle(s).connect(10.0) for s in sysids))
            missions = {s: mission(n_items, s) for s in sysids}
            t0 = time.perf_counter()
            results = await fleet.upload_many(missions)
            elapsed = time.perf_counter() - t0
            ok = 0
            retries = 0
            for s in sysids:
                r = results[s]
                retries += getattr(r, "retries", 0)
                vehicle = sim.vehicles[s]
                stored = vehicle.server.items()
                # in user terms: ArduPilot keeps its own home at seq 0
                if getattr(r, "ok", False) and missions_equal(
                    missions[s], vehicle.flavor.strip_download(stored)
                ):
                    ok += 1
            if signed:
                assert link.counters.signing_dropped == 0 and link.counters.signed_ok > 0
            return elapsed, ok, retries
    finally:
        fleet.close()
        await link.close()


async def main(n_vehicles: int, n_items: int, seeds: int) -> None:
    logging.basicConfig(level=logging.ERROR)
    print(f"mission upload benchmark: {n_vehicles} simulated vehicles x {n_items} items, loopback UDP")
    print("loss applies to each direction; ok = uploads confirmed identical on the vehicle;")
    print("unsigned vs MAVLink 2 signed (every packet both ways), ratio = signed / unsigned")
    print(f"{'firmware':10} {'loss':>5} {'seed':>4} {'unsigned s':>10} {'signed s':>9} {'ratio':>6} "
          f"{'ok (u, s)':>11} {'retries u s':>11}")
    for flavor in FLAVORS:
        for loss in (0.0, 0.2):
            plain_t, signed_t = [], []
            for seed in range(seeds):
                t0, ok0, r0 = await run_once(n_vehicles, n_items, loss, seed, flavor, False)
                t1, ok1, r1 = await run_once(n_vehicles, n_items, loss, seed, flavor, True)
                plain_t.append(t0)
                signed_t.append(t1)
                print(
                    f"{flavor:10} {loss:5.0%} {seed:4d} {t0:10.3f} {t1:9.3f} {t1 / t0:6.2f} "
                    f"{ok0:>2}/{n_vehicles:<2} {ok1:>2}/{n_vehicles:<2} {r0:4d} {r1:4d}"
                )
            m0, m1 = statistics.median(plain_t), statistics.median(signed_t)
            print(
                f"{flavor:10} {loss:5.0%}  median {m0:10.3f} {m1:9.3f} {m1 / m0:6.2f}   "
                f"(max {max(plain_t):.3f} / {max(signed_t):.3f} s)"
            )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicles", type=int, default=8)
    parser.add_argument("--items", type=int, default=50)
    parser.add_argument("--seeds", type=int, default=3)
    ns = parser.parse_args()
    asyncio.run(main(ns.vehicles, ns.items, ns.seeds))
