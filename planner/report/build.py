"""``hazfleet report``: the paper's figures and tables for an experiment, or one run's figures.

:func:`experiment_report` draws every aggregate figure of an experiment's folder
(planner/report/aggregate_figures.py), the single-run figures of one chosen run
(planner/report/single_run_figures.py; run again headless from its stored scenario),
and writes ``report.md`` beside them with the tables of planner/report/tables.py: the
summary table with the paper's Table 5 beside ours, the sensitivity table beside
Table 6 when rho_max was swept, and the baselines' termination against their score
scale, with which reading matches Table 5, when the scale was swept.
:func:`run_report` draws the single-run figures of a rehearsal's or mission's
output (its ``rounds.csv``, the journal beside it) or of a journal file.

Every figure is built by a function returning a Figure (checked by the tests for a
title, axis labels and a legend) and saved as PNG; :data:`AGGREGATE_FIGURES` and
:data:`RUN_FIGURES` name the files.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from planner.report.data import Experiment, ReportError, RunRow, load_experiment
from planner.report.run_view import (
    RunView,
    run_view_from_experiment,
    run_view_from_journal,
    run_view_from_rounds_csv,
)
from planner.report.tables import (
    rho_table,
    scale_markdown,
    scale_table,
    scale_verdict,
    summary_table,
)

log = logging.getLogger(__name__)

__all__ = ["AGGREGATE_FIGURES", "RUN_FIGURES", "Report", "experiment_figures",
           "run_figures", "experiment_report", "run_report", "default_rounds", "choose_run",
           "is_journal"]

#: the aggregate figures: file stem -> what it shows
AGGREGATE_FIGURES = {
    "termination_boxplots": "termination rounds by strategy and scenario (box plots)",
    "remaining_hazard": "remaining hazard per round (mean, 10th-90th percentile band)",
    "mae": "MAE per round (mean, 10th-90th percentile band)",
    "posterior_variance": "posterior variance per round (mean, 10th-90th percentile band)",
    "sensing_ratio": "sensing ratio over normalised rounds (mean, +-1 std)",
    "removed_per_ugv": "hazard removed per UGV per round (mean, 10th-90th percentile band)",
    "termination_histograms": "termination histograms",
    "score_scale": "baselines' mean termination against their score scale, paper as lines "
                   "(only when the scale was swept)",
    "rho_sensitivity": "termination against rho_max beside Table 6 (only when rho_max was "
                       "swept)",
}
#: the single-run figures: file stem (prefixed ``run_``) -> what it shows
RUN_FIGURES = {
    "initial_hazard_map": "initial hazard map (true; the first belief for a mission journal)",
    "sensing_activity_map": "sensing visits per site",
    "cleaning_activity_map": "cleaning visits per site",
    "routes": "route snapshots of chosen rounds",
    "hazard_trend": "true hazard over rounds: median, maximum, quantile bands (needs truth)",
    "curves": "the run's per-round curves",
    "estimates": "a learning strategy's estimates of the world's parameters per round, +- 1 "
                 "sd, beside the configured value (dashed) and the truth's (dotted)",
}

#: the paper's route snapshots (Figure of the route evolution, scenario 2)
PAPER_ROUNDS = (1, 3, 7, 10, 14, 18)


@dataclass
class Report:
    """What a report wrote."""

    out: Path
    figures: list[Path] = field(default_factory=list)
    markdown: Path | None = None
    notes: list[str] = field(default_factory=list)


def _save(fig, path: Path) -> Path:
    fig.savefig(path, format="png")
    return path


# ================================================================ figures


def experiment_figures(exp: Experiment) -> dict[str, object]:
    """Every aggregate figure of ``exp`` (stem -> Figure); the scale and rho figures only
    when the experiment swept them."""
    from planner.report import aggregate_figures as rf

    figs: dict[str, object] = {"termination_boxplots": rf.fig_termination_boxplots(exp)}
    for name in ("remaining_hazard", "mae", "posterior_variance"):
        figs[name] = rf.fig_round_metric(exp, name)
    figs["sensing_ratio"] = rf.fig_sensing_ratio(exp)
    figs["removed_per_ugv"] = rf.fig_round_metric(exp, "removed_per_ugv")
    figs["termination_histograms"] = rf.fig_termination_histograms(exp)
    if len(exp.scales) > 1:
        figs["score_scale"] = rf.fig_score_scale(exp)
    if len(exp.rhos) > 1:
        figs["rho_sensitivity"] = rf.fig_rho_sensitivity(exp)
    return figs


def default_rounds(n_rounds: int) -> list[int]:
    """The paper's snapshot rounds (1, 3, 7, 10, 14, 18) when the run is that long, else
    up to six rounds spread from 1 to its last."""
    if n_rounds >= PAPER_ROUNDS[-1]:
        return list(PAPER_ROUNDS)
    return sorted({int(round(x)) for x in np.linspace(1, max(1, n_rounds), min(6, n_rounds))})


def run_figures(view: RunView, rounds: Sequence[int] | None = None) -> dict[str, object]:
    """The single-run figures of ``view`` (stem -> Figure): the maps need its layout, the
    hazard trend its truth."""
    from planner.report import single_run_figures as rf
    from planner.report.estimate_figures import fig_run_estimates

    figs: dict[str, object] = {}
    if view.positions_km is not None:
        if view.initial_hazard is not None:
            truth = view.initial_is_truth
            what = "true" if truth else "believed (mu after round 1)"
            figs["initial_hazard_map"] = rf.fig_site_map(
                view, view.initial_hazard, f"Initial hazard map ({what})",
                f"initial {'true hazard H_i(0)' if truth else 'belief mu_i'}")
        for phase in ("sensing", "cleaning"):
            counts = view.visit_counts(phase)
            figs[f"{phase}_activity_map"] = rf.fig_site_map(
                view, counts, f"{phase.capitalize()} activity map "
                f"({'UAV' if phase == 'sensing' else 'UGV'} visits per site over "
                f"{view.n_rounds} rounds)", f"{phase} visits",
                cmap="Reds" if phase == "sensing" else "Blues", counts=True)
        if view.rounds:
            figs["routes"] = rf.fig_route_snapshots(view, rounds or default_rounds(
                view.n_rounds))
    if view.true_hazard_by_round:
        figs["hazard_trend"] = rf.fig_run_hazard_trend(view)
    if view.traces:
        figs["curves"] = rf.fig_run_curves(view)
        estimates = fig_run_estimates(view)  # None: the strategy learns nothing
        if estimates is not None:
            figs["estimates"] = estimates
    return figs


# ================================================================ the reports


def choose_run(exp: Experiment, spec: str | None) -> RunRow:
    """``SCENARIO:STRATEGY:SEED``, or by default the first scenario's BUCB run (the first
    strategy's when BUCB was not run) whose termination round is its cell's median."""
    if spec:
        try:
            scenario, strategy, seed = spec.split(":")
            seed_n = int(seed)
        except ValueError:
            raise ReportError(f"--run {spec!r}: give SCENARIO:STRATEGY:SEED") from None
        run = exp.find(scenario, strategy, seed_n)
        if run is None:
            raise ReportError(f"--run {spec}: no such run in {exp.folder}/runs.csv")
        return run
    main = exp.main_runs()
    scenario = exp.scenarios[-1] if "scenario2" not in exp.scenarios else "scenario2"
    strategy = "bucb" if "bucb" in exp.strategies else exp.strategies[0]
    cell = [r for r in main if (r.scenario, r.strategy) == (scenario, strategy)] or main
    ordered = sorted(cell, key=lambda r: (r.termination_round, r.seed))
    return ordered[(len(ordered) - 1) // 2]


def _figure_list(report: Report, titles: dict[str, str], prefix: str = "") -> list[str]:
    lines = []
    for path in report.figures:
        stem = path.stem[len(prefix):] if prefix and path.stem.startswith(prefix) else path.stem
        if stem in titles:
            lines.append(f"![{titles[stem]}]({path.name})\n\n*{path.name}*: {titles[stem]}\n")
    return lines


def _basemap(view: RunView, tiles: str | None, report: Report) -> None:
    """Put the team's basemap under ``view``'s maps (``tiles``: the URL template)."""
    if tiles is None:
        return
    if view.home is None or view.positions_km is None:
        report.notes.append("basemap: the run's home is not known (a rounds.csv without "
                            "--scenario); the maps are drawn without it")
        return
    from hazmodel.projection import AreaProjection
    from planner.report.basemap import fetch_basemap

    view.basemap, note = fetch_basemap(tiles, view.home,
                                       AreaProjection(view.half_width_km).extent_km)
    if note is not None:
        report.notes.append(note)


def experiment_report(folder: str | Path, out: str | Path | None = None,
                      run: str | None = None, rounds: Sequence[int] | None = None,
                      tiles: str | None = None) -> Report:
    """Every figure of an experiment's folder, the chosen run's figures and report.md
    (``tiles``: a tile server's URL template for the maps' basemap)."""
    exp = load_experiment(folder)
    shown = exp.labelled()  # each world's [truth] beside the planner's values, if any
    out = Path(out) if out is not None else Path(folder) / "report"
    out.mkdir(parents=True, exist_ok=True)
    report = Report(out)
    for stem, fig in experiment_figures(shown).items():
        report.figures.append(_save(fig, out / f"{stem}.png"))
    chosen = choose_run(exp, run)
    try:
        view: RunView | None = run_view_from_experiment(exp, chosen)
    except ReportError as error:
        if run:  # the run asked for cannot be drawn: say so
            raise
        view = None  # e.g. the CSVs without runs/: the aggregate figures only
        report.notes.append(f"no single-run figures: {error}")
    if view is not None and view.note:
        report.notes.append(view.note)
    if view is not None:
        _basemap(view, tiles, report)
    agg = len(report.figures)
    for stem, fig in (run_figures(view, rounds) if view is not None else {}).items():
        report.figures.append(_save(fig, out / f"run_{stem}.png"))
    md = [f"# Report: {Path(folder).name}", "",
          f"From `{folder}`: {len(exp.runs)} runs; scenarios {', '.join(exp.scenarios)}; "
          f"strategies {', '.join(exp.strategies)}; rho_max {', '.join(f'{r:g}' for r in exp.rhos)}; "
          f"baseline score scale {', '.join(f'{s:g}' for s in exp.scales)}."
          + _worlds(exp), "",
          f"The main table and figures are at rho_max {exp.main_rho:g}"
          + (f" and baseline score scale {exp.main_scale:g}" if len(exp.scales) > 1 else "")
          + ". Paper: Choi and Li, Table 5 (100 seeds per cell). Termination rounds as "
          "median (mean ± std); the other metrics mean ± std.", "",
          "## Summary beside the paper's Table 5", "", summary_table(shown), ""]
    if len(shown.rhos) > 1:
        md += ["## Sensitivity to rho_max beside the paper's Table 6", "",
               "Termination rounds, median (mean ± std) [runs]; the paper's row is BUCB with "
               "100 seeds.", "", rho_table(shown), ""]
    if len(exp.scales) > 1:
        lines, _ = scale_verdict(scale_table(shown))
        seeds = sorted({r["n"] for r in scale_table(shown)})
        md += ["## Baselines against their score scale", "",
               f"Mean termination round ± one standard error ({'/'.join(map(str, seeds))} "
               f"seeds per cell, rho_max {exp.main_rho:g}); a cell that did not clear every "
               "run says how many did (a stalled run counts with T). BUCB and the Oracle do "
               "not use the scale and were run once.", "", scale_markdown(shown), "",
               *lines, ""]
    md += ["## Figures", "", *_figure_list(
        Report(out, report.figures[:agg]), AGGREGATE_FIGURES)]
    if view is None:
        md += ["## One run", "", *report.notes, ""]
    else:
        md += [f"## One run: {view.label}", ""]
        if view.note:
            md += [view.note, ""]
        if view.basemap:
            md += [f"The maps' basemap: {len(view.basemap)} tiles from `{tiles}`.", ""]
        md += [f"Termination round {chosen.termination_round}; cumulative hazard "
               f"{chosen.cumulative_hazard:.0f}; cleaning rate {chosen.cleaning_rate:.2f}. "
               "Maps place the sites through the shared `AreaProjection` (km east/north of "
               "home, the depot a star).", "",
               *_sites_table(view),
               *_figure_list(Report(out, report.figures[agg:]), RUN_FIGURES, prefix="run_")]
    report.markdown = out / "report.md"
    report.markdown.write_text("\n".join(md) + "\n", encoding="utf-8")
    return report


def _worlds(exp: Experiment) -> str:
    """The worlds the runs ran in, when some had a [truth] (each strategy's name then
    says its truth, the world's values beside the planner's)."""
    truths = exp.truths
    if truths == [()]:
        return ""
    labels = [next(r.truth_label for r in exp.runs if r.truth == t) or "as the planner assumes"
              for t in truths]
    return (" Worlds (the simulator's [truth] beside the planner's [hazard]): "
            + "; ".join(labels) + ".")


_SQLITE_MAGIC = b"SQLite format 3\x00"


def is_journal(path: Path) -> bool:
    try:
        with Path(path).open("rb") as fh:
            return fh.read(16) == _SQLITE_MAGIC
    except OSError:
        return False


def run_report(source: str | Path, out: str | Path | None = None,
               rounds: Sequence[int] | None = None, scenario=None,
               seed: int | None = None, tiles: str | None = None) -> Report:
    """One run's figures from a journal file, a rounds.csv, or a folder holding them
    (``tiles``: a tile server's URL template for the maps' basemap)."""
    source = Path(source)
    if source.is_dir():
        if (source / "rounds.csv").is_file():
            view = run_view_from_rounds_csv(source / "rounds.csv", scenario, seed)
        elif (source / "journal.sqlite").is_file():
            view = run_view_from_journal(source / "journal.sqlite")
        else:
            raise ReportError(f"{source}: no runs.csv, rounds.csv or journal.sqlite")
        base = source
    elif is_journal(source):
        view = run_view_from_journal(source)
        base = source.parent
    elif source.is_file():
        view = run_view_from_rounds_csv(source, scenario, seed)
        base = source.parent
    else:
        raise ReportError(f"{source}: no such file or folder")
    out = Path(out) if out is not None else base / "report"
    out.mkdir(parents=True, exist_ok=True)
    report = Report(out)
    _basemap(view, tiles, report)
    for stem, fig in run_figures(view, rounds).items():
        report.figures.append(_save(fig, out / f"run_{stem}.png"))
    if view.note:
        report.notes.append(view.note)
    md = [f"# Report: {view.label}", "", f"From `{source}`: {view.n_rounds} rounds.", ""]
    if view.basemap:
        md += [f"The maps' basemap: {len(view.basemap)} tiles from `{tiles}`.", ""]
    if view.note:
        md += [view.note, ""]
    if view.traces:
        cols = [c for c in ("round", "remaining_hazard", "remaining_belief", "mae",
                            "mean_variance", "sites_sensed", "sensing_ratio", "removed",
                            "sites_resolved") if c in view.traces[0]]
        md += ["## Rounds", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        for t in view.traces:
            md.append("| " + " | ".join(_cell(t.get(c)) for c in cols) + " |")
        md.append("")
    md += [*_sites_table(view), "## Figures", "",
           *_figure_list(report, RUN_FIGURES, prefix="run_")]
    report.markdown = out / "report.md"
    report.markdown.write_text("\n".join(md) + "\n", encoding="utf-8")
    return report


def _sites_table(view: RunView) -> list[str]:
    """report.md's table of the team's named sites: where each lies and how often each
    phase's vehicles went there (nothing for a drawn layout)."""
    if not view.names or view.positions_km is None:
        return []
    sensed, cleaned = view.visit_counts("sensing"), view.visit_counts("cleaning")
    md = ["## Sites", "", "The team's sites by name (km east and north of home) and their "
          "visits over the run.", "", "| site | name | east km | north km | sensing visits | "
          "cleaning visits |", "|---|---|---|---|---|---|"]
    for i, name in enumerate(view.names):
        e, n = (round(float(v), 3) + 0.0 for v in view.positions_km[i])  # no "-0.000"
        label = (name or "-").replace("|", "\\|")
        md.append(f"| {i} | {label} | {e:.3f} | {n:.3f} | {sensed[i]} | {cleaned[i]} |")
    return [*md, ""]


def _cell(value) -> str:
    try:
        f = float(value)
    except (TypeError, ValueError):
        return str(value)
    return f"{f:g}" if f.is_integer() else f"{f:.3f}"
