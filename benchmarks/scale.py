"""Scale benchmark: the planner's time per round and its route quality at 50, 200 and 500 sites.

For each size (scenario 2: 50 sites, 2 UAVs, 2 UGVs; ``missions/scenario200.toml``:
200 sites, 8 and 8; ``missions/scenario500.toml``: 500 sites, 20 and 20 -- the map
and the UAV range grown with the site count, so the density and the reach of every
site stay scenario 2's), BUCB runs headless for ``--rounds`` rounds from ``--seeds``
seeds. Those runs give

* the planner's time per round: the four :class:`~planner.core.RoundPlanner` steps
  (scoring and the sensing solve, the belief update, the cleaning solve, the cleaning
  reports), median over every round;
* the sensing and cleaning instances the planner met, of which ``--instances`` per
  phase (spread over the rounds) are solved again with the planner's own call (timed)
  and with plain PyVRP (default parameters, no warm start, one instance for the whole
  fleet) for ``--reference-seconds`` (default 60); the gap is (ref - ours) / ref with
  the better of the two as the reference, so it is never negative.

Reference solves run ``--jobs`` at a time after every timing, and are cached in
``--cache`` (see benchmarks/routing.py). Print the load average with the figures:
timings on a shared machine are pessimistic.

Usage::

    python benchmarks/scale.py [--sizes 50,200,500] [--rounds 6] [--seeds 1]
        [--instances 3] [--reference-seconds 60] [--jobs 2]
"""

from __future__ import annotations

import argparse
import os
import random
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from routing import capture, gap, ours, problem_key, references  # noqa: E402

from hazmodel.scenario import load_scenario  # noqa: E402

SIZES = {50: "scenario2.toml", 200: "scenario200.toml", 500: "scenario500.toml"}


def spread(items: list, k: int, rng: random.Random) -> list:
    """``k`` of ``items``, one from each of ``k`` equal stretches (the rounds in order)."""
    if len(items) <= k:
        return list(items)
    edges = np.linspace(0, len(items), k + 1).astype(int)
    return [items[rng.randrange(a, b)] for a, b in zip(edges[:-1], edges[1:])]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="50,200,500")
    ap.add_argument("--rounds", type=int, default=6, help="rounds per run (max_rounds)")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--instances", type=int, default=3, help="instances per size and phase")
    ap.add_argument("--reference-seconds", type=float, default=60.0)
    ap.add_argument("--jobs", type=int, default=1, help="reference solves at a time")
    ap.add_argument("--cache", type=Path, default=ROOT / "out" / "bench-cache")
    args = ap.parse_args(argv)
    rng = random.Random(0)
    rows, jobs = [], []
    for n in (int(s) for s in args.sizes.split(",")):
        sc = load_scenario(ROOT / "missions" / SIZES[n])
        sc = sc.with_overrides(run={"max_rounds": args.rounds})
        t0 = time.perf_counter()
        sensing, cleaning, rounds = capture(sc, range(args.seeds))
        row = {"n": n, "uavs": sc.fleet.uavs, "ugvs": sc.fleet.ugvs, "rounds": rounds,
               "round_load": os.getloadavg()[0], "capture_s": time.perf_counter() - t0}
        for phase, pool in (("sensing", [c for c in sensing if (c.problem.values > 0).any()]),
                            ("cleaning", [c for c in cleaning if c.problem.copies])):
            items = spread(pool, args.instances, rng)
            times, objectives = [], []
            for item in items:
                t1 = time.perf_counter()
                plan = ours(item)
                times.append(time.perf_counter() - t1)
                assert plan.feasible, f"{n} sites, {phase}: infeasible plan"
                objectives.append(plan.objective)
            keys = [problem_key(c.problem, args.reference_seconds, i + 1)
                    for i, c in enumerate(items)]
            jobs += [(k, c.problem, args.reference_seconds, i + 1)
                     for i, (k, c) in enumerate(zip(keys, items))]
            row[phase] = {"times": times, "objectives": objectives, "keys": keys,
                          "load": os.getloadavg()[0]}
        rows.append(row)
        print(f"{n} sites: {len(rounds)} rounds captured in {row['capture_s']:.1f} s "
              f"(load {row['round_load']:.2f})", flush=True)
    refs = references(jobs, args.cache, args.jobs)
    print("\n| sites | UAVs / UGVs | round median (load) | sensing solve | sensing gap mean "
          "(worst) | cleaning solve | cleaning gap mean (worst) | reference |")
    print("|---|---|---|---|---|---|---|---|")
    for row in rows:
        cells = []
        for phase in ("sensing", "cleaning"):
            r = row[phase]
            gaps = [gap(o, refs[k]["objective"] if refs[k]["feasible"] else -np.inf)
                    for k, o in zip(r["keys"], r["objectives"])]
            cells.append(f"{1000 * statistics.median(r['times']):.0f} ms")
            cells.append(f"{100 * np.mean(gaps):.3f}% ({100 * max(gaps):.3f}%)")
        ref_iters = [refs[k]["iterations"] for p in ("sensing", "cleaning")
                     for k in row[p]["keys"]]
        ref_load = statistics.fmean(refs[k]["load"] for p in ("sensing", "cleaning")
                                    for k in row[p]["keys"])
        print(f"| {row['n']} | {row['uavs']} / {row['ugvs']} | "
              f"{1000 * statistics.median(row['rounds']):.0f} ms ({row['round_load']:.1f}) | "
              + " | ".join(cells)
              + f" | PyVRP {args.reference_seconds:g} s, {len(row['sensing']['keys'])}+"
                f"{len(row['cleaning']['keys'])} instances, {min(ref_iters)}-{max(ref_iters)} "
                f"iterations, load {ref_load:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
