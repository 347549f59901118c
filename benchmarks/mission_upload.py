"""Benchmark: upload a 50-item mission to each of 8 vehicles at once on loopback UDP.

The vehicles are helper-1's pure ``VehicleMissionServer`` (PX4 or ArduPilot
behaviour) behind a small asyncio UDP shim that heartbeats and drops packets
with a seeded RNG, in both directions. The ground side is one
``fleet_link`` link (``udpin:127.0.0.1:0``) and a ``FleetClient`` fanning out
to all 8 vehicles at once. Each scenario is run for a few seeds; figures are
printed, nothing is asserted.

Run: ``.venv/bin/python benchmarks/mission_upload.py [--vehicles 8] [--items 50]``
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import random
import statistics
import time
from typing import Any

from pymavlink.dialects.v20 import common as m2

from fleet_link.client import ClientConfig, FleetClient
from fleet_link.firmware import ArduPilotFlavor, Flavor, PX4Flavor
from fleet_link.link import open_link
from fleet_link.mission import MissionItem, VehicleMissionServer, missions_equal


class _Proto(asyncio.DatagramProtocol):
    def __init__(self, vehicle: ShimVehicle) -> None:
        self.vehicle = vehicle

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.vehicle.on_datagram(data)


class ShimVehicle:
    """VehicleMissionServer on a UDP socket, heartbeating to ``gcs``, with seeded loss."""

    def __init__(self, sysid: int, flavor: Flavor, gcs: tuple[str, int], loss: float, seed: int):
        self.sysid = sysid
        self.flavor = flavor
        self.gcs = gcs
        self.loss = loss
        self.rng = random.Random(seed)
        self.server = VehicleMissionServer(sysid, 1, flavor)
        self.codec = m2.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.parser = m2.MAVLink(None)
        self.parser.robust_parsing = True
        self.transport: asyncio.DatagramTransport | None = None
        self.timer: asyncio.TimerHandle | None = None
        self.task: asyncio.Task | None = None
        self.loop = asyncio.get_running_loop()

    async def start(self) -> None:
        self.transport, _ = await self.loop.create_datagram_endpoint(
            lambda: _Proto(self), local_addr=("127.0.0.1", 0)
        )
        self.task = asyncio.create_task(self._heartbeat())

    async def stop(self) -> None:
        if self.task is not None:
            self.task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self.task
        if self.timer is not None:
            self.timer.cancel()
        if self.transport is not None:
            self.transport.close()

    def send(self, msg: Any) -> None:
        buf = msg.pack(self.codec)
        self.codec.seq = (self.codec.seq + 1) % 256
        if self.transport is not None and self.rng.random() >= self.loss:
            self.transport.sendto(buf, self.gcs)

    async def _heartbeat(self) -> None:
        while True:
            self.send(m2.MAVLink_heartbeat_message(2, self.flavor.autopilot, 0, 0, 4, 3))
            await asyncio.sleep(0.2)

    def on_datagram(self, data: bytes) -> None:
        if self.rng.random() < self.loss:
            return
        for msg in self.parser.parse_buffer(data) or []:
            if msg.get_type() != "BAD_DATA":
                self.server.receive(msg, self.loop.time())
        self.pump()

    def pump(self) -> None:
        for out in self.server.drain():
            self.send(out)
        if self.timer is not None:
            self.timer.cancel()
            self.timer = None
        due = self.server.next_timer()
        if due is not None:
            self.timer = self.loop.call_later(max(0.0, due - self.loop.time()), self.on_timer)

    def on_timer(self) -> None:
        self.timer = None
        self.server.handle_timer(self.loop.time())
        self.pump()


def mission(n: int, sysid: int) -> tuple[MissionItem, ...]:
    """``n`` waypoints, distinct per vehicle."""
    return tuple(
        MissionItem.waypoint(i, 47.0 + sysid * 0.01 + i * 1e-4, 8.5 + i * 1e-4, 20.0 + i % 7)
        for i in range(n)
    )


async def run_once(
    n_vehicles: int, n_items: int, loss: float, seed: int, flavor_cls: type[Flavor]
) -> tuple[float, int, int]:
    """Upload to all vehicles at once; return (seconds, vehicles ok, total retries)."""
    link = await open_link("udpin:127.0.0.1:0")
    vehicles = [
        ShimVehicle(s, flavor_cls(), link.local_address, loss, seed * 1000 + s)
        for s in range(1, n_vehicles + 1)
    ]
    for v in vehicles:
        await v.start()
    fleet = FleetClient(link, max_concurrency=n_vehicles, config=ClientConfig())
    try:
        await asyncio.gather(*(fleet.vehicle(v.sysid).connect(10.0) for v in vehicles))
        missions = {v.sysid: mission(n_items, v.sysid) for v in vehicles}
        t0 = time.perf_counter()
        results = await fleet.upload_many(missions)
        elapsed = time.perf_counter() - t0
        ok = 0
        retries = 0
        for v in vehicles:
            r = results[v.sysid]
            retries += getattr(r, "retries", 0)
            stored = v.server.items()
            if getattr(r, "ok", False) and missions_equal(
                v.flavor.prepare_upload(missions[v.sysid]), stored
            ):
                ok += 1
        return elapsed, ok, retries
    finally:
        fleet.close()
        for v in vehicles:
            await v.stop()
        await link.close()


async def main(n_vehicles: int, n_items: int, seeds: int) -> None:
    logging.basicConfig(level=logging.ERROR)
    print(f"mission upload benchmark: {n_vehicles} vehicles x {n_items} items, loopback UDP")
    print("loss applies to each direction; ok = uploads confirmed identical on the vehicle")
    print(f"{'firmware':10} {'loss':>5} {'seed':>4} {'seconds':>8} {'ok':>5} {'retries':>7}")
    for flavor_cls in (PX4Flavor, ArduPilotFlavor):
        for loss in (0.0, 0.2):
            times = []
            for seed in range(seeds):
                elapsed, ok, retries = await run_once(n_vehicles, n_items, loss, seed, flavor_cls)
                times.append(elapsed)
                print(
                    f"{flavor_cls.name:10} {loss:5.0%} {seed:4d} {elapsed:8.3f} "
                    f"{ok:>2}/{n_vehicles:<2} {retries:7d}"
                )
            print(
                f"{flavor_cls.name:10} {loss:5.0%}  all median {statistics.median(times):.3f} s, "
                f"max {max(times):.3f} s"
            )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicles", type=int, default=8)
    parser.add_argument("--items", type=int, default=50)
    parser.add_argument("--seeds", type=int, default=3)
    ns = parser.parse_args()
    asyncio.run(main(ns.vehicles, ns.items, ns.seeds))
