"""Bus latency: PlannerBus put -> MonitorBus update on the asyncio loop, over loopback TCP.

The planner side runs in a spawned child process (as in the field: another
process, possibly another machine); this process runs a MonitorBus and
measures, for each message, the time from its ``time`` stamp (taken inside
``publish_*``, before validation and the put; the planner's clock is
``time.monotonic`` here) to the moment the validated update is taken off the
monitor's queue on its event loop (both processes read CLOCK_MONOTONIC, which
is shared on one machine).

Two payloads: a vehicle state (~400 B) and a 50-site belief (~4 KB), each at
``--rate`` Hz for ``--count`` messages.

Usage::

    python benchmarks/bus_latency.py [--count 1000] [--rate 200]
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing as mp
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner.bus.config import BusConfig
from planner.bus.endpoints import free_local_endpoint
from planner.bus.monitor_side import MessageUpdate, MonitorBus, SnapshotDone
from planner.bus.planner_side import PlannerBus

MISSION = "bench"


def _planner(endpoint: str, count: int, rate: float, ready, go) -> None:
    with PlannerBus(BusConfig(MISSION, listen=(endpoint,)), now=time.monotonic) as bus:
        bus.publish_round(0, "sensing")
        ready.set()
        go.wait(30)
        period = 1.0 / rate
        mu = [i / 10 for i in range(50)]
        sigma = [1.0] * 50
        resolved = [False] * 50
        for kind in ("vehicle", "belief"):
            start = time.monotonic()
            for i in range(count):
                target = start + i * period
                delay = target - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                if kind == "vehicle":
                    bus.publish_vehicle("uav1", sysid=1, kind="uav", status="active",
                                        task="sensing round 1", reached=i % 10, total=10,
                                        lat=47.0, lon=8.0, battery=80.0)
                else:
                    bus.publish_belief(1, mu, sigma, resolved)
            time.sleep(0.5)
        bus.publish_event("mission_finished", "benchmark done")
        time.sleep(1.0)


async def _monitor(endpoint: str, go) -> dict[str, list[float]]:
    latencies: dict[str, list[float]] = {"vehicle": [], "belief": []}
    cfg = BusConfig(MISSION, "client", connect=(endpoint,), connect_timeout_s=5)
    async with MonitorBus(cfg) as bus:
        async for update in bus.updates():
            if isinstance(update, SnapshotDone):
                go.set()
            if not isinstance(update, MessageUpdate):
                continue
            if update.topic in latencies:
                latencies[update.topic].append(time.monotonic() - update.message.time)
            elif update.topic == "event":
                break
    return latencies


def _pct(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=1000)
    parser.add_argument("--rate", type=float, default=200.0)
    args = parser.parse_args()
    endpoint = free_local_endpoint()
    ctx = mp.get_context("spawn")  # never fork a process that holds a Zenoh session
    ready, go = ctx.Event(), ctx.Event()
    child = ctx.Process(target=_planner, args=(endpoint, args.count, args.rate, ready, go))
    child.start()
    try:
        if not ready.wait(30):
            print("planner did not start", file=sys.stderr)
            return 1
        latencies = asyncio.run(_monitor(endpoint, go))
    finally:
        child.join(30)
        if child.is_alive():
            child.kill()
    print(f"{args.count} messages per payload at {args.rate:g} Hz, loopback TCP, two processes")
    print(f"{'payload':<10}{'received':>10}{'p50 ms':>10}{'p99 ms':>10}{'max ms':>10}")
    for kind, values in latencies.items():
        if not values:
            print(f"{kind:<10}{0:>10}")
            continue
        print(f"{kind:<10}{len(values):>10}{statistics.median(values) * 1e3:>10.2f}"
              f"{_pct(values, 0.99) * 1e3:>10.2f}{max(values) * 1e3:>10.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
