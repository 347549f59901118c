"""Fuzz: the CI fuzzers of hostile input (issue 10, item 3) with a longer budget.

Runs the fuzzers of :mod:`tests.fuzzers` -- the same ones the tests run with a few
thousand cases -- and prints, per target, the cases tried (by kind of input) and
every failure found:

* ``link``: random and mutated bytes into ``MavlinkLink.feed_datagram``;
* ``sim_vehicle``: random decodable messages of every type into ``SimVehicle.receive``;
* ``sim_runtime``: junk datagrams over loopback UDP into a ``SimRuntime``;
* ``planner``: junk on every link of a running rehearsal (scenario 1); the mission
  must end with the headless engine's rounds.

``--seconds N`` gives each target N seconds (the planner target runs rehearsals of
``--rounds`` rounds until its time is up); ``--cases N`` gives each target N cases
instead (the planner: N junk datagrams per rehearsal, one rehearsal). ``--seed S``
starts the seeds at S (each further rehearsal or repetition takes the next seed).

Run: ``.venv/bin/python benchmarks/fuzz.py --seconds 60 [--targets link,sim_vehicle]``.
Exit status 1 when any failure was found.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.fuzzers import (  # noqa: E402  (after the path is set)
    Budget,
    FuzzReport,
    fuzz_link,
    fuzz_planner,
    fuzz_sim_runtime,
    fuzz_vehicle,
)

TARGETS = ("link", "sim_vehicle", "sim_runtime", "planner")


def _merge(into: FuzzReport, part: FuzzReport) -> None:
    into.cases += part.cases
    into.kinds.update(part.kinds)
    into.failures.extend(part.failures)
    into.seconds += part.seconds
    for k, v in part.counters.items():
        into.counters[k] = into.counters.get(k, 0) + v


def run_target(target: str, args: argparse.Namespace) -> FuzzReport:
    if target == "planner":
        total = FuzzReport("planner")
        seed = args.seed
        started = time.monotonic()
        while True:
            budget = Budget(cases=args.cases if args.cases else 1_000_000)
            part = asyncio.run(fuzz_planner(budget, seed, rounds=args.rounds))
            _merge(total, part)
            seed += 1
            if args.cases or time.monotonic() - started >= args.seconds:
                return total
    budget = Budget(cases=args.cases) if args.cases else Budget(seconds=args.seconds)
    if target == "link":
        return fuzz_link(budget, args.seed)
    if target == "sim_vehicle":
        return fuzz_vehicle(budget, args.seed)
    return asyncio.run(fuzz_sim_runtime(budget, args.seed))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--seconds", type=float, default=30.0,
                       help="time budget per target (default 30)")
    group.add_argument("--cases", type=int, default=None, help="case budget per target")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rounds", type=int, default=2,
                        help="rounds of each planner rehearsal (default 2)")
    parser.add_argument("--targets", default=",".join(TARGETS),
                        help=f"comma-separated subset of {','.join(TARGETS)}")
    parser.add_argument("--json", action="store_true", help="one JSON object per target")
    args = parser.parse_args(argv)
    targets = [t.strip() for t in args.targets.split(",") if t.strip()]
    unknown = [t for t in targets if t not in TARGETS]
    if unknown:
        parser.error(f"unknown target(s) {', '.join(unknown)}")
    failed = 0
    for target in targets:
        report = run_target(target, args)
        failed += len(report.failures)
        if args.json:
            print(json.dumps({"target": report.target, "cases": report.cases,
                              "seconds": round(report.seconds, 2), "kinds": report.kinds,
                              "failures": report.failures, "counters": report.counters}))
        else:
            print(report.line())
            for line in report.failures:
                print(f"  FAIL {line}")
        sys.stdout.flush()
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
