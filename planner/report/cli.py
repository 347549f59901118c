"""``hazfleet report``: the paper's figures and tables from an experiment, or one run's figures.

``hazfleet report DIR`` on an experiment's folder (``runs.csv``, ``rounds.csv``,
``runs/``) draws every aggregate figure and one run's figures into ``DIR/report/``
with ``report.md``; on a rehearsal's or mission's folder (``rounds.csv``, the
``journal.sqlite`` beside it), or on a journal file or a ``rounds.csv``, it draws the
single-run figures. matplotlib is needed: ``pip install -e '.[report]'``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hazmodel.errors import ScenarioError
from planner.errors import PlannerError


def _rounds(text: str) -> list[int]:
    try:
        values = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a comma-separated list of rounds: {text!r}") \
            from None
    if not values or any(v < 1 for v in values):
        raise argparse.ArgumentTypeError(f"rounds are numbered from 1: {text!r}")
    return values


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report", help="draw the paper's figures and tables (PNG + report.md)",
        description="Draw PNG figures and report.md from an experiment's output folder (the "
        "paper's figures, Table 5 and Table 6 beside ours, the baselines against their score "
        "scale), or one run's figures from a rehearsal's or mission's output folder, its "
        "rounds.csv or its journal. Output goes to SOURCE/report/ unless --out.")
    p.add_argument("source", type=Path, metavar="SOURCE",
                   help="experiment folder, rehearsal/mission folder, rounds.csv or journal")
    p.add_argument("--out", type=Path, default=None, metavar="OUT",
                   help="where the figures and report.md go (default SOURCE/report)")
    p.add_argument("--run", default=None, metavar="SCENARIO:STRATEGY:SEED",
                   help="the experiment's run for the single-run figures (default: the "
                   "median BUCB run of scenario2, or of the last scenario)")
    p.add_argument("--rounds", type=_rounds, default=None, metavar="R[,R...]",
                   help="rounds of the route snapshots (default 1,3,7,10,14,18, or six "
                   "spread over a shorter run)")
    p.add_argument("--scenario", type=Path, default=None, metavar="FILE",
                   help="scenario file of a rounds.csv without a journal (for its layout)")
    p.add_argument("--seed", type=int, default=None,
                   help="seed of a rounds.csv that does not name one")
    p.add_argument("--tiles", default=None, metavar="URL_TEMPLATE",
                   help="draw the maps over the team's own tile server's basemap, e.g. "
                   "http://tiles.local/{z}/{x}/{y}.png (web-mercator tiles; without it "
                   "nothing is fetched)")
    p.set_defaults(func=run)


def _fail(message: str, code: int) -> int:
    print(f"hazfleet report: error: {message}", file=sys.stderr)
    return code


def run(args: argparse.Namespace) -> int:
    try:  # matplotlib is the report extra (the figures' modules import it when drawn)
        import matplotlib  # noqa: F401

        from planner.report import build as report
    except ImportError as error:
        return _fail(f"the report needs matplotlib ({error}): pip install -e '.[report]'", 1)
    tiles = args.tiles
    if tiles is not None:
        from planner.report.basemap import check_template

        problem = check_template(tiles)
        if problem is not None:
            return _fail(problem, 2)
    scenario = None
    if args.scenario is not None:
        from hazmodel.scenario import load_scenario

        try:
            scenario = load_scenario(args.scenario)
        except ScenarioError as error:
            return _fail(str(error), 2)
    source: Path = args.source
    if not source.exists():
        return _fail(f"{source}: no such file or folder", 2)
    try:
        if source.is_dir() and (source / "runs.csv").is_file():
            written = report.experiment_report(source, args.out, args.run, args.rounds,
                                                tiles)
        else:
            if args.run:
                return _fail("--run picks a run of an experiment folder (one with runs.csv)",
                             2)
            written = report.run_report(source, args.out, args.rounds, scenario, args.seed,
                                         tiles)
    except PlannerError as error:
        return _fail(str(error), 2)
    for note in written.notes:
        print(f"note: {note}")
    print(f"wrote {len(written.figures)} figures and {written.markdown} into {written.out}")
    return 0


def report_experiment(folder: Path, out: Path | None = None) -> int:
    """``hazfleet experiment --report``: the report of the sweep just written."""
    ns = argparse.Namespace(source=Path(folder), out=out, run=None, rounds=None,
                            scenario=None, seed=None, tiles=None)
    return run(ns)
