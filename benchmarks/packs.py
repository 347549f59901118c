"""Packs benchmark: scenario 2 headless on 4-minute UAV packs (missions/scenario2_packs.toml)
beside scenario 2 without them (the previous default), in the same run.

For each seed (default 0-4, bucb): the termination round, whether it cleared, the
longest UAV route planned, the packs swapped, the failsafes tripped, and the wall time
of the headless run. Usage: ``python benchmarks/packs.py [--seeds N] [--strategy NAME]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from hazmodel.scenario import load_scenario
from hazmodel.world_params import world_params
from planner.experiment.headless import InstantFleet
from planner.mission.data import MissionConfig
from planner.mission.machine import MissionRun
from planner.strategies.registry import make_strategy
from sitl_sim.world import HazardWorld

ROOT = Path(__file__).resolve().parents[1]


def episode(scenario, strategy: str, seed: int) -> tuple[MissionRun, object, float]:
    """The headless run (as :func:`planner.experiment.headless.run_episode_detail`), its
    machine kept for its counters."""
    world = HazardWorld.draw(scenario.sites.count, world_params(scenario), seed)
    machine = MissionRun(scenario, world.positions_km,
                         MissionConfig(strategy=strategy, seed=seed, world=True,
                                       stop_rule="external"), strategy=make_strategy(strategy))
    t0 = time.perf_counter()
    ended = InstantFleet(machine, world).run()
    return machine, ended, time.perf_counter() - t0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--strategy", default="bucb")
    args = p.parse_args()
    print("scenario          seed  T   cleared  longest km  swaps  failsafes  wall s")
    for name in ("scenario2", "scenario2_packs"):
        scenario = load_scenario(ROOT / "missions" / f"{name}.toml")
        for seed in range(args.seeds):
            machine, ended, wall = episode(scenario, args.strategy, seed)
            km = max(r.distance_km for rec in machine.records for r in rec.sensing_plan.routes)
            c = machine.counters
            print(f"{name:<17} {seed:>4}  {ended.termination_round:<3} {str(ended.finished):<8} "
                  f"{km:>10.3f}  {c.pack_swaps:>5}  {c.battery_failsafes:>9}  {wall:>6.1f}")


if __name__ == "__main__":
    main()
