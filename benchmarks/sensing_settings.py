"""Sensing settings side by side: the gap and CPU time on captured instances, and the round.

Each ``--setting NAME=OVERRIDES`` is a set of scenario overrides (``hazfleet experiment
--set`` items, separated by ``;``), applied to ``--scenario`` (default scenario 2): an
empty one is the scenario as it is.

* With instance files (pickles written by ``benchmarks/routing.py --dump``), every
  setting solves every captured 50-site sensing instance, once per seed offset
  (``--offsets``: the captured seed plus 0, 7919, 104729, ...; so that no setting wins
  by one lucky seed), on one thread, and the benchmark prints the mean gap to the cached
  PyVRP reference of ``benchmarks/routing.py`` (``--reference-seconds``, default 30;
  instances without one are skipped and counted), the worst gap, the mean per offset and
  the CPU time of a solve. An infeasible plan counts as a 100% gap.
* With ``--rounds N``, the planner's whole round (the four RoundPlanner steps of BUCB
  runs, seeds ``0 .. --seeds - 1``) is timed for every setting, N passes interleaved, on
  the machine's solver threads as the planner runs: median and mean per pass. Only
  timings taken side by side compare on this machine (its speed drifts).

Usage::

    python benchmarks/routing.py --sizes 50 --phases sensing --dump out/sens0-9.pkl
    python benchmarks/sensing_settings.py out/sens0-9.pkl --rounds 2 \\
        --setting default= \\
        --setting "previous=routing.sensing.solver=pyvrp;routing.sensing.starts=2;routing.sensing.iterations=300;routing.sensing.penalty_scale=0"
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pickle
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import machine_speed  # noqa: E402
import routing as bench  # noqa: E402

from hazmodel.errors import ScenarioError  # noqa: E402
from hazmodel.scenario import load_scenario, parse_overrides  # noqa: E402
from planner.routing.sensing import solve_sensing  # noqa: E402
from planner.routing.starts import Seeded  # noqa: E402

OFFSETS = (0, 7919, 104729, 1299709, 15485863)


def _load(paths: list[Path], cache: Path, seconds: float) -> tuple[list, int]:
    """The captured 50-site sensing instances with a cached reference, and how many lack one."""
    import __main__

    __main__.Captured = bench.Captured  # the pickles name the class as routing.py's main
    items, missing = [], 0
    for path in paths:
        dump = pickle.loads(path.read_bytes())
        for i, captured in enumerate(dump.get("sensing50", [])):
            ref = cache / f"{bench.problem_key(captured.problem, seconds, i + 1)}.json"
            if ref.exists():
                items.append((captured, json.loads(ref.read_text())))
            else:
                missing += 1
    return items, missing


def _gaps(name: str, scenario, items: list, offsets: int) -> None:
    base = Seeded(scenario.routing.sensing)
    per_offset, times, worst = [], [], 0.0
    for off in OFFSETS[:offsets]:
        gaps = []
        for captured, ref in items:
            seed = (captured.args[0] if captured.args else captured.kwargs["solve"]).seed
            settings = dataclasses.replace(base, seed=seed + off)
            t0 = time.process_time()
            plan = solve_sensing(captured.problem, settings, 0)
            times.append(time.process_time() - t0)
            gaps.append(bench.gap(plan.objective, ref["objective"]) if plan.feasible else 1.0)
        per_offset.append(100 * float(np.mean(gaps)))
        worst = max(worst, 100 * max(gaps))
    print(f"{name:<12} gap {np.mean(per_offset):6.3f}% (worst {worst:6.3f}%; per offset "
          f"{', '.join(f'{g:.3f}' for g in per_offset)})  CPU {1000 * np.mean(times):6.1f} ms "
          "a solve", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("instances", nargs="*", type=Path, help="pickles of routing.py --dump")
    ap.add_argument("--setting", action="append", default=[], metavar="NAME=OVERRIDES",
                    help="a named setting: scenario overrides separated by ';' (repeatable)")
    ap.add_argument("--scenario", type=Path, default=ROOT / "missions" / "scenario2.toml")
    ap.add_argument("--offsets", type=int, default=3, choices=range(1, len(OFFSETS) + 1))
    ap.add_argument("--reference-seconds", type=float, default=30.0)
    ap.add_argument("--cache", type=Path, default=ROOT / "out" / "bench-cache")
    ap.add_argument("--rounds", type=int, default=0, metavar="N",
                    help="also time the round, N interleaved passes per setting")
    ap.add_argument("--seeds", type=int, default=10, help="BUCB runs timed per pass")
    args = ap.parse_args(argv)
    if not args.setting:
        ap.error("give at least one --setting NAME=OVERRIDES (default= for the scenario as is)")
    if not args.instances and not args.rounds:
        ap.error("give instance files, --rounds N, or both")
    base = load_scenario(args.scenario)
    settings = {}
    for item in args.setting:
        name, sep, text = item.partition("=")
        if not sep or not name:
            ap.error(f"--setting {item!r}: want NAME=OVERRIDES")
        try:
            overrides = parse_overrides([t for t in text.split(";") if t.strip()])
            settings[name] = base.with_overrides(**overrides) if overrides else base
        except ScenarioError as exc:
            ap.error(f"--setting {name}: {exc}")
    print(f"load average {os.getloadavg()[0]:.2f} at the start", flush=True)
    print(machine_speed.describe(), "(at the start)", flush=True)
    if args.instances:
        items, missing = _load(args.instances, args.cache, args.reference_seconds)
        print(f"{len(items)} sensing instances with a cached {args.reference_seconds:g}-s "
              f"reference ({missing} without, skipped); {args.offsets} seed offsets, one "
              "thread", flush=True)
        with machine_speed.one_solver_thread():
            for name, scenario in settings.items():
                _gaps(name, scenario, items, args.offsets)
    for rep in range(args.rounds):
        for name, scenario in settings.items():
            _, _, rounds = bench.capture(scenario, range(args.seeds))
            print(f"pass {rep + 1}: {name:<12} round median {1000 * statistics.median(rounds):6.1f}"
                  f" ms, mean {1000 * statistics.fmean(rounds):6.1f} ms over {len(rounds)} "
                  f"rounds (load {os.getloadavg()[0]:.2f})", flush=True)
    print(machine_speed.describe(), "(at the end)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
