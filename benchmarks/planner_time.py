"""Planner time per round: the CPU time of the four RoundPlanner steps, per strategy.

Runs each strategy headless on scenarios 1-3 (seeds ``--seed-start`` ..
``--seed-start + --seeds - 1``, one solver thread) and prints, per scenario and
strategy, the CPU time (``time.process_time``) of the planner's own steps --
sensing scores and solve, reading ingest, cleaning plan, report ingest -- summed
over the runs and divided by their rounds, and its ratio to BUCB's (issue 13's
limit for ``best``: 3x). A name may be a registered strategy or a parameter set of
the ablation (``benchmarks/ablation.py``, e.g. ``best_v3``). The simulated world's time
is left out. Timings move with the machine's load and speed: compare only figures
printed by one run.

    python benchmarks/planner_time.py --strategies best,bucb,oracle_plus,best_v3 --seeds 5
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STEPS = ("sensing_plan", "ingest_readings", "cleaning_plan", "ingest_reports")


def time_steps(spent: dict, key: str) -> dict:
    """Add the CPU time of each step of every RoundPlanner built from now on to
    ``spent[key]``; returns ``spent``."""
    import planner.core as core

    for name in STEPS:
        real = getattr(core.RoundPlanner, name)

        def step(self, *a, _real=real, **k):
            t0 = time.process_time()
            try:
                return _real(self, *a, **k)
            finally:
                spent[key] += time.process_time() - t0

        setattr(core.RoundPlanner, name, step)
    return spent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--strategies", default="best,bucb")
    parser.add_argument("--scenarios", default="1,2,3", help="scenario numbers")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--seed-start", type=int, default=0)
    args = parser.parse_args()
    os.environ["HAZFLEET_SOLVER_THREADS"] = "1"  # CPU time of one thread, no pool

    sys.path.insert(0, str(ROOT))  # for benchmarks.ablation
    from benchmarks.ablation import SETS
    from hazmodel.scenario import load_scenario
    from planner.experiment.headless import run_episode

    spent = time_steps({"s": 0.0}, "s")

    strategies = [s.strip() for s in args.strategies.split(",") if s.strip()]
    seeds = range(args.seed_start, args.seed_start + args.seeds)
    for number in args.scenarios.split(","):
        sc = load_scenario(ROOT / "missions" / f"scenario{number.strip()}.toml")
        per_round = {}
        for strategy in strategies:
            spent["s"], rounds = 0.0, 0
            for seed in seeds:
                rounds += run_episode(sc, strategy, seed,
                                      policy=SETS.get(strategy)).metrics.termination_round
            per_round[strategy] = 1000.0 * spent["s"] / max(rounds, 1)
        base = per_round.get("bucb")
        cells = [f"{k} {v:.1f} ms/round" + (f" ({v / base:.2f}x bucb)" if base else "")
                 for k, v in per_round.items()]
        print(f"scenario{number.strip()}: " + "  ".join(cells), flush=True)


if __name__ == "__main__":
    main()
