"""Round latency of the planner service: its own time per round, and reading -> belief on the bus.

Rehearses scenario 2 (50 sites, 2 UAVs, 2 rovers) in-process -- SimFleet over
loopback UDP, the service, a PlannerBus -- with a MonitorBus in the same
process timing every belief message it takes off its queue (all clocks are
``time.monotonic``). Per round it prints:

* the planner's own time: the two PyVRP solves, the protocol time of both
  phases (mission build, upload + verify, arm, start of every vehicle: the
  slowest vehicle counts, as the phase waits for all), the belief updates and
  the round signal -- vehicle travel excluded;
* end of sensing -> belief at the monitor: from the moment the last UAV's
  mission is over (its last event arrived) to the updated belief taken off the
  monitor's queue: the service's own reading-to-belief latency (ingest, publish,
  Zenoh transport);
* last reading -> belief at the monitor: from the arrival of the round's last
  reading; this includes the UAV's flight home and landing after its last
  site (the phase waits for the mission to end), so it is mostly travel; and
  the same from every reading (includes the other UAV's remaining route).

Usage::

    python benchmarks/round_latency.py [--rounds 4] [--speedup 1000] [--seed 0] [--loss 0]
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner.bus import BusConfig, MessageUpdate, MonitorBus  # noqa: E402
from planner.bus_messages import BeliefMessage  # noqa: E402
from planner.rehearsal import RehearsalOptions, rehearse  # noqa: E402
from planner.scenario import load_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


async def main(args: argparse.Namespace) -> None:
    sc = load_scenario(ROOT / "missions" / "scenario2.toml")
    beliefs: list[tuple[float, int, int]] = []  # (arrival at the monitor, round, seq)
    tasks: list[asyncio.Task] = []

    async def watch(bus_cfg: BusConfig) -> None:
        client = BusConfig(bus_cfg.mission, "client", connect=bus_cfg.listen)
        loop = asyncio.get_running_loop()
        async with MonitorBus(client) as bus:
            async for update in bus.updates():
                if isinstance(update, MessageUpdate) and isinstance(update.message,
                                                                    BeliefMessage):
                    beliefs.append((loop.time(), update.message.round, update.message.seq))

    def on_start(_service, _fleet, bus_cfg: BusConfig) -> None:
        tasks.append(asyncio.get_running_loop().create_task(watch(bus_cfg)))

    opts = RehearsalOptions(seed=args.seed, speedup=args.speedup, loss=args.loss,
                            max_rounds=args.rounds)
    result = await rehearse(sc, opts, on_start=on_start)
    for task in tasks:
        task.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)

    print(f"scenario 2 ({sc.sites.count} sites), seed {args.seed}, {args.speedup:g}x, "
          f"loss {args.loss:g}: {len(result.outcome.rounds)} rounds in {result.wall_s:.1f} s")
    print(f"{'round':>5} {'solve s':>8} {'solve c':>8} {'proto s':>8} {'proto c':>8} "
          f"{'update':>7} {'signal':>7} {'own ms':>8} {'travel':>7} "
          f"{'end->bus':>9} {'last rd->bus':>12} {'every rd->bus p50/max':>22}")
    own_all, last_all, end_all = [], [], []
    for rec in result.outcome.rounds:
        tm = rec.timings
        own = (tm["sensing_solve"] + tm["cleaning_solve"] + tm["sensing_protocol"]
               + tm["cleaning_protocol"] + tm["sensing_update"] + tm["cleaning_update"]
               + tm.get("round_signal", 0.0))
        travel = tm["sensing_travel"] + tm["cleaning_travel"]
        arrivals = [a for out in rec.sensing for a in out.arrivals.values()]
        first = min((t for t, r, _ in beliefs if r == rec.round), default=None)
        last_ms = every = end_ms = "-"
        if first is not None:
            end = (first - rec.sensing_closed_at) * 1000
            end_all.append(end)
            end_ms = f"{end:.1f} ms"
        if arrivals and first is not None:
            lat = (first - max(arrivals)) * 1000
            last_all.append(lat)
            last_ms = f"{lat:.1f} ms"
            per = sorted((first - a) * 1000 for a in arrivals)
            every = f"{statistics.median(per):.0f} / {per[-1]:.0f} ms"
        own_all.append(own * 1000)
        print(f"{rec.round:>5} {tm['sensing_solve'] * 1000:>6.0f}ms {tm['cleaning_solve'] * 1000:>6.0f}ms "
              f"{tm['sensing_protocol'] * 1000:>6.0f}ms {tm['cleaning_protocol'] * 1000:>6.0f}ms "
              f"{(tm['sensing_update'] + tm['cleaning_update']) * 1000:>5.1f}ms "
              f"{tm.get('round_signal', 0.0) * 1000:>5.1f}ms {own * 1000:>6.0f}ms "
              f"{travel:>6.2f}s {end_ms:>9} {last_ms:>12} {every:>22}")
    if own_all:
        print(f"planner's own time per round: median {statistics.median(own_all):.0f} ms, "
              f"max {max(own_all):.0f} ms (vehicle travel excluded)")
    if end_all:
        print(f"end of sensing -> updated belief at the monitor: median "
              f"{statistics.median(end_all):.1f} ms, max {max(end_all):.1f} ms")
    if last_all:
        print(f"last reading -> updated belief at the monitor (incl. the flight home): median "
              f"{statistics.median(last_all):.1f} ms, max {max(last_all):.1f} ms")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--speedup", type=float, default=1000.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--loss", type=float, default=0.0)
    logging.basicConfig(level=logging.WARNING)
    asyncio.run(main(parser.parse_args()))
