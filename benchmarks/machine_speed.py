"""This machine's speed now: the CPU time of one fixed planner workload, to read other timings by.

The virtual machine these benchmarks are measured on drifts in speed: the same full
Table 5 (byte-identical files) took 1,147 s of CPU in one session and 1,778 s a session
later, and one sensing solve's CPU time moved by 1.6x within an hour. A timing alone
therefore does not say whether code got faster. The reference here is fixed,
deterministic work of the same kind as everything else measured: BUCB's headless run of
scenario 2, seed 0 (both VRPPs every round, one solver thread; the sensing VRPP by PyVRP's
search of 400 iterations, the default until the team-orienteering search replaced it), its CPU time
(``time.process_time``), the median of ``--repeats`` runs. Only the machine changes it.
Printed before and after a measurement it brackets the machine's speed during it, and a
CPU time divided by it compares across sessions (as far as the drift is the same for all
of this kind of work). ``benchmarks/routing.py`` prints it at their start and end.

    python benchmarks/machine_speed.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

WORKLOAD = "BUCB, scenario 2 with PyVRP's sensing search, seed 0, headless, one solver thread"


@contextmanager
def one_solver_thread():
    """``HAZFLEET_SOLVER_THREADS=1`` inside the block (CPU time of one thread), as it was after."""
    saved = os.environ.get("HAZFLEET_SOLVER_THREADS")
    os.environ["HAZFLEET_SOLVER_THREADS"] = "1"
    try:
        yield
    finally:
        if saved is None:
            del os.environ["HAZFLEET_SOLVER_THREADS"]
        else:
            os.environ["HAZFLEET_SOLVER_THREADS"] = saved


def reference_seconds(repeats: int = 3) -> float:
    """The median CPU time (s) of :data:`WORKLOAD` over ``repeats`` runs."""
    from hazmodel.scenario import load_scenario
    from planner.experiment.headless import run_episode

    # pinned to the sensing search of the sessions before the team-orienteering default
    # (PyVRP, 400 iterations), so that the reference stays the same work across versions
    scenario = load_scenario(ROOT / "missions" / "scenario2.toml").with_overrides(
        routing={"sensing": {"solver": "pyvrp", "iterations": 400}})
    times = []
    with one_solver_thread():
        for _ in range(repeats):
            t0 = time.process_time()
            run_episode(scenario, "bucb", 0)
            times.append(time.process_time() - t0)
    return statistics.median(times)


def describe(repeats: int = 3) -> str:
    """One line for a benchmark's output: the reference and the load beside it."""
    seconds = reference_seconds(repeats)
    return (f"machine reference {seconds:.3f} s CPU ({WORKLOAD}, median of {repeats}; "
            f"load {os.getloadavg()[0]:.2f})")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error("--repeats must be >= 1")
    print(describe(args.repeats), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
