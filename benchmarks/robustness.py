"""The robustness study (issue 27, item 3): planners that guess the world wrong.

Every strategy plans with the paper's values (the scenario's ``[hazard]`` and
``[belief]``) while the simulated world has its own (the scenario's ``[truth]``,
docs/scenarios.md), one key changed at a time and one cell with three at once:

=================  ==========================================================
cell               the world's values (the planner keeps the paper's)
=================  ==========================================================
paper              none: the world is as the planner assumes
growth 0.05 ...    ``growth_rate_max`` 0.05, 0.15, 0.2 (paper 0.1)
spread 0.005 ...   ``spread_coefficient`` 0.005, 0.02 (paper 0.01)
noise 2.5, 10      ``noise_std`` 2.5, 10 (paper 5)
initial 50, 150    ``initial_max`` 50, 150 (paper 100)
all                growth 0.15, spread 0.02 and noise 10 at once
=================  ==========================================================

In each cell run ``best``, ``bucb`` and ``oracle`` with the wrong values, and
``best`` told the truth (``best_told``: its ``[hazard]`` set to the world's values
and, for the noise, also its ``belief.noise_std``, the noise the belief assumes; the
reference of the cell). Per cell and strategy it prints the mean termination round, the
mean cumulative hazard and the fraction of runs cleared; then how much sooner ``best``
ends than BUCB, how far it is from ``best`` told the truth, and the issue's goal for the
cell (at least 10% sooner than BUCB, within 3% of told, every run cleared).

    python benchmarks/robustness.py --scenarios missions/scenario1.toml --seeds 5 --workers 2
    python benchmarks/robustness.py --seeds 100 --out out/robustness   # scenarios 1-3

``--out DIR`` also writes ``DIR/robustness.csv`` (one row per cell and strategy).
"""

from __future__ import annotations

import argparse
import csv
import logging
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from hazmodel.errors import ScenarioError
from hazmodel.scenario import Scenario, load_scenario
from planner.experiment.runner import Task, run_tasks
from planner.strategies.model import BEST

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SCENARIOS = [ROOT / "missions" / f"scenario{i}.toml" for i in (1, 2, 3)]

#: the study's cells: name -> the world's values ([truth]); the planner keeps the paper's
CELLS: dict[str, dict[str, float]] = {
    "paper": {},
    "growth 0.05": {"growth_rate_max": 0.05},
    "growth 0.15": {"growth_rate_max": 0.15},
    "growth 0.2": {"growth_rate_max": 0.2},
    "spread 0.005": {"spread_coefficient": 0.005},
    "spread 0.02": {"spread_coefficient": 0.02},
    "noise 2.5": {"noise_std": 2.5},
    "noise 10": {"noise_std": 10.0},
    "initial 50": {"initial_max": 50.0},
    "initial 150": {"initial_max": 150.0},
    "all": {"growth_rate_max": 0.15, "spread_coefficient": 0.02, "noise_std": 10.0},
}
#: the strategies with the wrong values, then ``best`` told the truth
WRONG = ("best", "bucb", "oracle")
TOLD = "best_told"
#: the previous default beside it: ``best`` taking the configured values as the truth (no
#: learning), with the wrong values
FIXED = "best_fixed"
FIXED_POLICY = replace(BEST, learning=None)


def told(scenario: Scenario, truth: dict[str, float]) -> Scenario:
    """``scenario`` with the planner told the world's values: ``[hazard]`` set to them (and
    the belief's assumed noise to the sensors' when the noise is one of them), no
    ``[truth]`` (the world is then what the planner assumes)."""
    sections: dict[str, dict[str, Any]] = {"hazard": dict(truth)}
    if "noise_std" in truth:
        sections["belief"] = {"noise_std": truth["noise_std"]}
    return scenario.assumed().with_overrides(**sections)


def study_tasks(scenarios: list[Scenario], cells: dict[str, dict[str, float]],
                seeds: range) -> list[tuple[str, str, str, Task]]:
    """Every run of the study as (scenario, cell, strategy, task)."""
    out = []
    for sc in scenarios:
        for cell, truth in cells.items():
            world = sc.with_overrides(truth=truth) if truth else sc
            named = tuple(truth.items()) if truth else None
            for strategy in WRONG:
                out.extend((sc.name, cell, strategy, Task(world, strategy, seed, None,
                                                          truth=named)) for seed in seeds)
            out.extend((sc.name, cell, FIXED, Task(world, FIXED, seed, None, policy=FIXED_POLICY,
                                                   truth=named)) for seed in seeds)
            if truth:  # in the paper's cell best is told the truth already
                ref = told(sc, truth)
                out.extend((sc.name, cell, TOLD, Task(ref, "best", seed, None)) for seed in seeds)
    return out


def summarise(rows: list[tuple[str, str, str, Any]]) -> list[dict[str, Any]]:
    """Per (scenario, cell, strategy): runs, mean termination round, mean cumulative hazard,
    cleared fraction."""
    groups: dict[tuple[str, str, str], list] = {}
    for scenario, cell, strategy, result in rows:
        groups.setdefault((scenario, cell, strategy), []).append(result.metrics)
    return [{"scenario": s, "cell": c, "strategy": k, "n": len(ms),
             "termination_round": statistics.fmean(m.termination_round for m in ms),
             "cumulative_hazard": statistics.fmean(m.cumulative_hazard for m in ms),
             "cleared": sum(m.cleared for m in ms) / len(ms)}
            for (s, c, k), ms in groups.items()]


def table(summary: list[dict[str, Any]]) -> str:
    """The study as one Markdown table: a row per (scenario, cell)."""
    by = {(e["scenario"], e["cell"], e["strategy"]): e for e in summary}
    head = ("| scenario | cell | best | BUCB | Oracle | best told | best vs BUCB | "
            "best vs told | goal | best before (no learning) | before vs told |")
    lines = [head, "|---|---|---|---|---|---|---|---|---|---|---|"]

    def cellfmt(e: dict[str, Any] | None) -> str:
        if e is None:
            return "–"
        return (f"{e['termination_round']:.2f} / {e['cumulative_hazard']:.0f} / "
                f"{100 * e['cleared']:.0f}%")

    for scenario, cell in dict.fromkeys((e["scenario"], e["cell"]) for e in summary):
        best, bucb = by.get((scenario, cell, "best")), by.get((scenario, cell, "bucb"))
        oracle = by.get((scenario, cell, "oracle"))
        ref = by.get((scenario, cell, TOLD)) or best  # the paper's cell: best is told
        vs_bucb = vs_told = goal = "–"
        if best and bucb and ref:
            sooner = 1 - best["termination_round"] / bucb["termination_round"]
            off = best["termination_round"] / ref["termination_round"] - 1
            vs_bucb, vs_told = f"{100 * sooner:+.1f}%", f"{100 * off:+.1f}%"
            goal = "met" if sooner >= 0.10 and off <= 0.03 and best["cleared"] == 1 else "not met"
        told_text = cellfmt(by.get((scenario, cell, TOLD))) if cell != "paper" else "(= best)"
        fixed = by.get((scenario, cell, FIXED))
        fixed_off = ("–" if not (fixed and ref) else
                     f"{100 * (fixed['termination_round'] / ref['termination_round'] - 1):+.1f}%")
        lines.append(f"| {scenario} | {cell} | {cellfmt(best)} | {cellfmt(bucb)} | "
                     f"{cellfmt(oracle)} | {told_text} | {vs_bucb} | {vs_told} | {goal} | "
                     f"{cellfmt(fixed)} | {fixed_off} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", type=Path, default=DEFAULT_SCENARIOS,
                    metavar="SCENARIO", help="scenario files (default: scenarios 1-3)")
    ap.add_argument("--seeds", type=int, default=100, help="seeds per cell (100)")
    ap.add_argument("--seed-start", type=int, default=0, help="first seed (0)")
    ap.add_argument("--cells", default=",".join(CELLS),
                    help=f"comma-separated cells (default all: {', '.join(CELLS)})")
    ap.add_argument("--workers", type=int, default=2, help="worker processes (2)")
    ap.add_argument("--out", type=Path, default=None, help="also write DIR/robustness.csv")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    names = [c.strip() for c in args.cells.split(",") if c.strip()]
    unknown = [c for c in names if c not in CELLS]
    if unknown or args.seeds < 1 or args.seed_start < 0 or args.workers < 1:
        print(f"robustness: error: unknown cells {unknown} (known: {', '.join(CELLS)})"
              if unknown else "robustness: error: --seeds and --workers >= 1, --seed-start "
              ">= 0", file=sys.stderr)
        return 2
    try:
        scenarios = [load_scenario(p) for p in args.scenarios]
    except ScenarioError as error:
        print(f"robustness: error: {error}", file=sys.stderr)
        return 2
    seeds = range(args.seed_start, args.seed_start + args.seeds)
    runs = study_tasks(scenarios, {c: CELLS[c] for c in names}, seeds)
    started = time.perf_counter()
    results = run_tasks([task for *_, task in runs], workers=args.workers)
    elapsed = time.perf_counter() - started
    summary = summarise([(s, c, k, r) for (s, c, k, _), r in zip(runs, results)])
    print(f"seeds {seeds.start}-{seeds.stop - 1}; each cell: mean termination round / mean "
          "cumulative hazard / cleared; the planner at the paper's values, the world the "
          "cell's ([truth]); best told = best planning with the world's values")
    print(table(summary))
    print(f"\n{len(runs)} runs in {elapsed:.0f} s with {args.workers} worker(s)")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        with (args.out / "robustness.csv").open("w", newline="") as fh:
            w = csv.DictWriter(fh, list(summary[0]))
            w.writeheader()
            w.writerows(summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
