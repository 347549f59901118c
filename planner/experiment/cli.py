"""``hazfleet experiment``: the paper's table, headless, in parallel worker processes."""

from __future__ import annotations

import argparse
import itertools
import logging
import os
import signal
import sys
import time
import tomllib
from collections.abc import Callable, Collection, Mapping
from pathlib import Path
from typing import Any

from hazmodel.errors import ScenarioError
from hazmodel.scenario import load_scenario, parse_overrides
from planner.errors import PlannerError
from planner.experiment.runner import (
    Interrupted,
    RunStore,
    StoreError,
    format_summary,
    make_tasks,
    run_tasks,
    task_key,
    write_outputs,
)
from planner.strategies.model import PolicyParams
from planner.strategies.registry import STRATEGIES, describe_strategies

log = logging.getLogger(__name__)

DEFAULT_STRATEGIES = "bucb,point_estimate,random,round_robin,oracle"


def strategy_names(known: Collection[str]) -> Callable[[str], list[str]]:
    """An argparse type: a comma-separated list of names out of ``known``, each once."""

    def parse(text: str) -> list[str]:
        names = [s.strip() for s in text.split(",") if s.strip()]
        if not names:
            raise argparse.ArgumentTypeError("give at least one strategy")
        for name in names:
            if name not in known:
                raise argparse.ArgumentTypeError(
                    f"unknown strategy {name!r} (known: {', '.join(known)})"
                )
        if len(set(names)) != len(names):
            raise argparse.ArgumentTypeError(f"a strategy is named twice in {text!r}")
        return names

    return parse


_strategies = strategy_names(STRATEGIES)


def _rhos(text: str) -> list[float]:
    try:
        values = [float(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"not a comma-separated list of numbers: {text!r}") from None
    if not values or any(not 0 <= v <= 10 for v in values):
        raise argparse.ArgumentTypeError(f"rho_max values must be in [0, 10]: {text!r}")
    return values


def _scales(text: str) -> list[float]:
    try:
        values = [float(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"not a comma-separated list of numbers: {text!r}") from None
    if not values or any(not (v > 0 and v < float("inf")) for v in values):
        raise argparse.ArgumentTypeError(f"score scales must be positive numbers: {text!r}")
    if len(set(values)) != len(values):
        raise argparse.ArgumentTypeError(f"a score scale is named twice in {text!r}")
    return values


def _number(kind: type, minimum: float, inclusive: bool = True):
    """An argparse type: a number of ``kind`` that is >= (or >) ``minimum``."""

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not {'an integer' if kind is int else 'a number'}: "
                                             f"{text!r}") from None
        if value < minimum or (not inclusive and value == minimum):
            raise argparse.ArgumentTypeError(
                f"must be {'>=' if inclusive else '>'} {minimum} (got {value})")
        return value

    return parse


def _truth_set(text: str) -> tuple[str, list[Any]]:
    """``--truth-set KEY=VALUE[,VALUE...]``: a key of ``[hazard]`` and the world's values of
    it (each read as TOML, a bare word as a string); the key is checked when applied."""
    key, sep, values = text.partition("=")
    items = [v.strip() for v in values.split(",")]
    if not sep or not key.strip() or "." in key or not all(items):
        raise argparse.ArgumentTypeError(
            f"want KEY=VALUE[,VALUE...] with KEY a key of [hazard] (e.g. growth_rate_max=0.15,0.2)"
            f", got {text!r}")

    def value(item: str) -> Any:
        try:
            return tomllib.loads(f"v = {item}")["v"]
        except tomllib.TOMLDecodeError:
            return item

    parsed = [value(v) for v in items]
    if len(set(map(repr, parsed))) != len(parsed):
        raise argparse.ArgumentTypeError(f"a value is named twice in {text!r}")
    return key.strip(), parsed


def truth_sweep(sets: list[tuple[str, list[Any]]]) -> list[dict[str, Any] | None]:
    """The truths of ``--truth-set`` options: every combination of their values, in the
    order given (``[None]``: no truth sweep)."""
    if not sets:
        return [None]
    keys = [k for k, _ in sets]
    if len(set(keys)) != len(keys):
        raise ScenarioError(f"--truth-set: a key is given twice ({', '.join(keys)})")
    return [dict(zip(keys, combo)) for combo in itertools.product(*(v for _, v in sets))]


_positive_int = _number(int, 1)
_non_negative_int = _number(int, 0)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "experiment", help="run the paper's experiment headless",
        description="Run every (scenario, strategy, seed, rho_max) headless and write "
        "DIR/runs.csv, DIR/rounds.csv and DIR/summary.json.",
    )
    add_arguments(p)
    describe_strategies(p, "--strategies")
    p.set_defaults(func=run)


def add_arguments(p: argparse.ArgumentParser, policies: Mapping[str, PolicyParams] | None = None,
                  default_strategies: str = DEFAULT_STRATEGIES) -> None:
    """The experiment's arguments on ``p``. ``policies``: parameter sets of the model
    policy that ``--strategies`` may name besides the registered strategies (an
    ablation's, ``benchmarks/ablation.py``); :func:`run` runs them under their names."""
    policies = dict(policies or {})
    clash = sorted(set(policies) & set(STRATEGIES))
    if clash:
        raise PlannerError(f"parameter sets named like registered strategies: {clash}")
    names = strategy_names([*STRATEGIES, *policies])
    p.add_argument("scenarios", nargs="+", type=Path, metavar="SCENARIO",
                   help="scenario TOML files (e.g. missions/scenario1.toml)")
    p.add_argument("--strategies", type=names, default=names(default_strategies),
                   help=f"comma-separated (default {default_strategies})")
    p.add_argument("--seeds", type=_positive_int, default=100, help="seeds per cell (100)")
    p.add_argument("--seed-start", type=_non_negative_int, default=0, help="first seed (0)")
    p.add_argument("--rho-max", type=_rhos, default=None,
                   help="comma-separated growth-rate maxima (default: the scenario's)")
    p.add_argument("--baseline-score-scale", type=_scales, default=None, metavar="S[,S...]",
                   help="multiply the baselines' 0-1 scores (docs/method.md: 1 = paper, 200); "
                   "several values (1,10,200) sweep the scale: each baseline runs at each, "
                   "BUCB and the Oracle once (the report draws termination against scale)")
    p.add_argument("--set", action="append", default=[], dest="overrides",
                   metavar="SECTION[.TABLE].KEY=VALUE",
                   help="change a key of every scenario (repeatable), e.g. "
                   "routing.sensing.iterations=400; routing.sensing.solver=pyvrp switches "
                   "the sensing solver (the keys it lacks are dropped, the keys given with "
                   "it must be its own); runs are stored with the scenario they ran, so "
                   "--resume needs the same --set")
    p.add_argument("--truth-set", type=_truth_set, action="append", default=[],
                   dest="truth_sets", metavar="KEY=VALUE[,VALUE...]",
                   help="the simulated world's own value of a key of [hazard] (the scenario's "
                   "[truth]; the planner still plans with [hazard]); repeatable, several "
                   "values sweep it (every combination of the options' values), e.g. "
                   "growth_rate_max=0.15,0.2")
    p.add_argument("--workers", type=_positive_int, default=os.cpu_count() or 1,
                   help="worker processes (default: one per core)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output directory (a new sweep: runs kept there from an earlier one "
                   "are discarded)")
    p.add_argument("--dask", default=None, metavar="ADDRESS",
                   help="run on a Dask distributed cluster (tcp://HOST:8786, or 'local' for "
                   "a LocalCluster of --workers processes); needs pip install -e '.[dask]'")
    p.add_argument("--resume", type=Path, default=None, metavar="DIR",
                   help="continue the interrupted sweep in DIR (the same scenarios and "
                   "options): the runs it finished are kept, the others are run")
    p.add_argument("--report", action="store_true",
                   help="also draw the report (hazfleet report DIR) into DIR/report/")
    p.set_defaults(policies=policies)


def run(args: argparse.Namespace) -> int:
    try:
        scenarios = [load_scenario(path) for path in args.scenarios]
        if args.overrides:
            sections = parse_overrides(args.overrides)
            scenarios = [s.with_overrides(**sections) for s in scenarios]
        scales: list[float | None] = [None]
        given = args.baseline_score_scale or []
        if len(given) == 1:  # one scale: every run's scenario says it (as a scenario file would)
            scenarios = [s.with_overrides(scoring={"baseline_score_scale": given[0]})
                         for s in scenarios]
        elif given:  # a sweep: each baseline at each scale, keyed by it
            scales = list(given)
            for sc in scenarios:  # each scale is a valid scenario (checked before any run)
                for scale in given:
                    sc.with_overrides(scoring={"baseline_score_scale": scale})
        truths = truth_sweep(args.truth_sets)
        for sc in scenarios:  # each truth is a valid [truth] (checked before any run)
            worlds = [sc if t is None else sc.with_overrides(truth=t) for t in truths]
            if args.rho_max and any("growth_rate_max" in w.truth_keys() for w in worlds):
                raise ScenarioError(f"{sc.name}: --rho-max and [truth] growth_rate_max both "
                                    "set the world's growth rate: give one")
    except ScenarioError as error:
        print(f"hazfleet experiment: error: {error}", file=sys.stderr)
        return 2
    names = [s.name for s in scenarios]
    if len(set(names)) != len(names):
        print(f"hazfleet experiment: error: two scenario files share a name: {names}",
              file=sys.stderr)
        return 2
    if args.resume is not None:
        if args.out is not None and args.out != args.resume:
            print("hazfleet experiment: error: --resume DIR writes to DIR; drop --out or "
                  "give the same folder", file=sys.stderr)
            return 2
        if not (args.resume / "runs").is_dir():
            print(f"hazfleet experiment: error: --resume {args.resume}: no interrupted sweep "
                  "there (no runs/ folder)", file=sys.stderr)
            return 2
        args.out = args.resume
    elif args.out is None:
        print("hazfleet experiment: error: --out DIR (or --resume DIR) is required",
              file=sys.stderr)
        return 2
    if args.out.exists() and not args.out.is_dir():
        print(f"hazfleet experiment: error: --out {args.out} exists and is not a directory",
              file=sys.stderr)
        return 2
    site_names = {s.name: s.site_names() for s in scenarios}
    seeds = range(args.seed_start, args.seed_start + args.seeds)
    tasks = make_tasks(scenarios, args.strategies, seeds, args.rho_max or [None], scales,
                       args.policies, truths)
    started = time.perf_counter()
    store = RunStore(args.out)
    if args.resume is None:
        store.clear()  # a new sweep; its runs/ folder marks it resumable from the start
        store.dir.mkdir(parents=True, exist_ok=True)
    else:
        print(f"resuming {args.resume}: {_stored(tasks, store)} of {len(tasks)} runs already "
              "done", flush=True)
    try:
        results = _run_with_progress(tasks, args.workers, store, args.dask)
    except StoreError as error:
        print(f"hazfleet experiment: error: {error}", file=sys.stderr)
        return 2
    except PlannerError as error:
        print(f"hazfleet experiment: error: {error}", file=sys.stderr)
        return 1
    except Interrupted as stop:
        if stop.done:
            write_outputs(args.out, stop.done, site_names)
        print(f"hazfleet experiment: {stop}: {len(stop.done)} of {len(tasks)} runs finished"
              + (f"; wrote them to {args.out}/runs.csv, rounds.csv, summary.json "
                 f"(continue with --resume {args.out})" if stop.done else "; nothing written"),
              file=sys.stderr)
        return 130 if stop.signum == signal.SIGINT else 143
    summary = write_outputs(args.out, results, site_names)
    elapsed = time.perf_counter() - started
    print(format_summary(summary))
    engine = f"Dask {args.dask}" if args.dask else f"{args.workers} worker(s)"
    print(f"\n{len(tasks)} runs in {elapsed:.1f} s with {engine}; "
          f"wrote {args.out}/runs.csv, rounds.csv, summary.json")
    if args.report:
        from planner.report.cli import report_experiment

        return report_experiment(args.out, args.out / "report")
    return 0


def _stored(tasks, store) -> int:
    return sum((store.dir / f"{task_key(t)}.json").exists() for t in tasks)


def _run_with_progress(tasks, workers, store, dask=None):
    if not sys.stderr.isatty():
        return run_tasks(tasks, workers, store=store, dask=dask)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    columns = (*Progress.get_default_columns()[:1], BarColumn(), MofNCompleteColumn(),
               TimeRemainingColumn())
    with Progress(*columns, transient=True) as progress:
        bar = progress.add_task("runs", total=len(tasks), completed=_stored(tasks, store))
        return run_tasks(tasks, workers, on_done=lambda _: progress.advance(bar), store=store,
                         dask=dask)
