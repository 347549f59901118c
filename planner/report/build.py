"""``hazfleet report``: the paper's figures and tables for an experiment, or one run's figures.

:func:`experiment_report` draws every aggregate figure of an experiment's folder
(:mod:`planner.report.figures`), the single-run figures of one chosen run (run
again headless from its stored scenario), and writes ``report.md`` beside them:
the summary table with the paper's Table 5 beside ours, the sensitivity table
beside Table 6 when rho_max was swept, and the baselines' termination against
their score scale, with which reading matches Table 5, when the scale was swept.
:func:`run_report` draws the single-run figures of a rehearsal's or mission's
output (its ``rounds.csv``, the journal beside it) or of a journal file.

Every figure is built by a function returning a Figure (checked by the tests for a
title, axis labels and a legend) and saved as PNG; :data:`AGGREGATE_FIGURES` and
:data:`RUN_FIGURES` name the files.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from planner.report.data import (
    PAPER_TABLE6,
    Experiment,
    ReportError,
    RunRow,
    RunView,
    load_experiment,
    run_view_from_experiment,
    run_view_from_journal,
    run_view_from_rounds_csv,
)
from planner.report.paper import TABLE5

log = logging.getLogger(__name__)

__all__ = ["AGGREGATE_FIGURES", "RUN_FIGURES", "Report", "experiment_figures",
           "run_figures", "experiment_report", "run_report", "default_rounds", "choose_run",
           "scale_table", "scale_verdict", "is_journal"]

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
    from planner.report import figures as rf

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
    from planner.report import figures as rf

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
    return figs


# ================================================================ tables


def _stat(values: Sequence[float]) -> tuple[float, float, float]:
    v = np.asarray(values, dtype=float)
    return (float(np.median(v)), float(np.mean(v)),
            float(np.std(v, ddof=1)) if len(v) > 1 else 0.0)


def _fmt(med: float, mean: float, std: float, digits: int = 2) -> str:
    return f"{med:g} ({mean:.{digits}f} ± {std:.{digits}f})"


def _paper_cell(scenario: str, strategy: str, metric: str) -> str:
    entry = TABLE5.get((scenario, strategy), {}).get(metric)
    if entry is None:
        return "–"
    if metric == "termination_round":
        return _fmt(*entry)
    if len(entry) == 1:
        return f"{entry[0]:.2f}"
    return f"{entry[0]:.2f} ± {entry[1]:.2f}"


def summary_table(exp: Experiment) -> str:
    """The main cell of every (scenario, strategy): ours beside Table 5."""
    lines = ["| scenario | strategy | n | cleared | termination round (ours) | (paper) | "
             "cumulative hazard (ours) | (paper) | cleaning rate (ours) | (paper) | "
             "final MAE (ours) | (paper) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for (scenario, strategy, _rho, _scale), cell in exp.cells(exp.main_runs()).items():
        t = _stat([r.termination_round for r in cell])
        ch = _stat([r.cumulative_hazard for r in cell])
        cr = _stat([r.cleaning_rate for r in cell])
        mae = _stat([r.final_mae for r in cell])
        cleared = 100.0 * sum(r.cleared for r in cell) / len(cell)
        paper = math.isclose(exp.main_rho, 0.1)
        lines.append(
            f"| {scenario} | {strategy} | {len(cell)} | {cleared:.0f}% | {_fmt(*t)} | "
            f"{_paper_cell(scenario, strategy, 'termination_round') if paper else '–'} | "
            f"{ch[1]:.0f} ± {ch[2]:.0f} | "
            f"{_paper_cell(scenario, strategy, 'cumulative_hazard') if paper else '–'} | "
            f"{cr[1]:.2f} ± {cr[2]:.2f} | "
            f"{_paper_cell(scenario, strategy, 'cleaning_rate') if paper else '–'} | "
            f"{mae[1]:.2f} ± {mae[2]:.2f} | "
            f"{_paper_cell(scenario, strategy, 'final_mae') if paper else '–'} |")
    return "\n".join(lines)


def rho_table(exp: Experiment) -> str:
    """Termination rounds by rho_max, ours (per strategy) and the paper's Table 6 (BUCB)."""
    rhos = exp.rhos
    scale = exp.main_scale
    head = "| scenario | strategy | " + " | ".join(f"rho_max = {r:g}" for r in rhos) + " |"
    lines = [head, "|---|---|" + "---|" * len(rhos)]
    for scenario in exp.scenarios:
        for strategy in exp.strategies:
            cells = []
            for rho in rhos:
                runs = [r for r in exp.runs if (r.scenario, r.strategy) == (scenario, strategy)
                        and math.isclose(r.rho_max, rho)
                        and (strategy in ("bucb", "oracle") or math.isclose(r.scale, scale))]
                cells.append(_fmt(*_stat([r.termination_round for r in runs])) + f" [n={len(runs)}]"
                             if runs else "–")
            if any(c != "–" for c in cells):
                lines.append(f"| {scenario} | {strategy} (ours) | " + " | ".join(cells) + " |")
        paper = PAPER_TABLE6.get(scenario)
        if paper:
            cells = []
            for rho in rhos:
                hit = next((v for k, v in paper.items() if math.isclose(k, rho)), None)
                cells.append(_fmt(*hit) if hit else "–")
            lines.append(f"| {scenario} | bucb (paper, Table 6) | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def scale_table(exp: Experiment) -> list[dict]:
    """Per (scenario, baseline, scale): n, mean, standard error and cleared fraction of the
    termination round, at the main rho_max; BUCB and the Oracle once (scale None)."""
    rows = []
    rho = exp.main_rho
    for scenario in exp.scenarios:
        for strategy in exp.strategies:
            runs = [r for r in exp.runs if (r.scenario, r.strategy) == (scenario, strategy)
                    and math.isclose(r.rho_max, rho)]
            scales = [None] if strategy in ("bucb", "oracle") else sorted({r.scale for r in runs})
            for scale in scales:
                cell = [r for r in runs if scale is None or math.isclose(r.scale, scale)]
                if not cell:
                    continue
                t = np.array([r.termination_round for r in cell], dtype=float)
                paper = TABLE5.get((scenario, strategy), {}).get("termination_round")
                rows.append({
                    "scenario": scenario, "strategy": strategy, "scale": scale,
                    "n": len(cell), "mean": float(t.mean()),
                    "se": float(t.std(ddof=1) / math.sqrt(len(t))) if len(t) > 1 else 0.0,
                    "cleared": sum(r.cleared for r in cell) / len(cell),
                    "paper_mean": paper[1] if paper else None,
                    "paper_se": paper[2] / 10.0 if paper else None,  # 100 seeds
                })
    return rows


def scale_verdict(rows: Sequence[dict]) -> tuple[list[str], dict[float, dict]]:
    """Which score scale reproduces the paper's baseline rows.

    A cell matches when our mean lies within two combined standard errors of the paper's
    (the paper's s.e. from its std and 100 seeds): ``|ours - paper| <= 2 sqrt(se^2 +
    se_paper^2)``, and also within one round. A scale is a reading of Table 5 when every
    baseline cell of every scenario matches there. Returns the verdict's sentences and,
    per scale, the cells matched, the cells compared and the mean absolute difference.
    """
    per_scale: dict[float, dict] = {}
    for row in rows:
        if row["scale"] is None or row["paper_mean"] is None:
            continue
        diff = abs(row["mean"] - row["paper_mean"])
        tol = max(2.0 * math.hypot(row["se"], row["paper_se"]), 0.0)
        ok = diff <= tol and diff <= 1.0
        entry = per_scale.setdefault(row["scale"], {"matched": 0, "cells": 0, "diffs": [],
                                                    "which": []})
        entry["cells"] += 1
        entry["matched"] += int(ok)
        entry["diffs"].append(diff)
        if ok:
            entry["which"].append(f"{row['scenario']}/{row['strategy']}")
    for entry in per_scale.values():
        entry["mad"] = float(np.mean(entry["diffs"])) if entry["diffs"] else math.nan
    if not per_scale:
        return ["No baseline was run at more than the paper's cells; nothing to compare."], {}
    lines = []
    full = [s for s, e in sorted(per_scale.items()) if e["matched"] == e["cells"]]
    most = max(e["cells"] for e in per_scale.values())
    complete = [s for s, e in per_scale.items() if e["cells"] == most]
    best = min(complete, key=lambda s: per_scale[s]["mad"])
    if full:
        lines.append("Scale(s) " + ", ".join(f"{s:g}" for s in full) + " reproduce every "
                     "baseline cell of Table 5 within two standard errors and a round.")
    else:
        lines.append("**No single score scale reproduces the paper's baseline rows**: at no "
                     "scale do all baseline cells lie within two standard errors (and a round) "
                     "of Table 5.")
    e = per_scale[best]
    lines.append(f"The closest reading overall is scale {best:g} (mean absolute difference "
                 f"{e['mad']:.2f} rounds over the {e['cells']} baseline cells; {e['matched']} "
                 "match" + (f": {', '.join(e['which'])}" if e["which"] else "") + ")"
                 + (f"; scales {', '.join(f'{s:g}' for s in sorted(set(per_scale) - set(complete)))}"
                    " were run in fewer cells" if len(complete) < len(per_scale) else "")
                 + ".")
    # how far behind BUCB the baselines are: the paper's gap against ours, per scale
    bucb = {r["scenario"]: r for r in rows if r["strategy"] == "bucb"}
    gaps = []
    for scale in sorted(complete):
        ours, paper = [], []
        for r in rows:
            b = bucb.get(r["scenario"])
            if r["scale"] == scale and b and r["paper_mean"] and b["paper_mean"]:
                ours.append(r["mean"] / b["mean"] - 1.0)
                paper.append(r["paper_mean"] / b["paper_mean"] - 1.0)
        if ours:
            gaps.append(f"{scale:g}: {100 * min(ours):+.0f}% to {100 * max(ours):+.0f}%")
    if gaps and paper:
        lines.append(f"The paper's baselines need {100 * min(paper):.0f}% to "
                     f"{100 * max(paper):.0f}% more rounds than its BUCB; ours, against our "
                     "BUCB, by scale: " + "; ".join(gaps) + ".")
    # per cell: the scale closest to the paper
    cells: dict[tuple[str, str], list[dict]] = {}
    for row in rows:
        if row["scale"] is not None and row["paper_mean"] is not None:
            cells.setdefault((row["scenario"], row["strategy"]), []).append(row)
    parts = []
    for (scenario, strategy), cell in cells.items():
        closest = min(cell, key=lambda r: abs(r["mean"] - r["paper_mean"]))
        parts.append(f"{scenario}/{strategy}: {closest['scale']:g} "
                     f"({closest['mean']:.2f} vs {closest['paper_mean']:.2f})")
    if parts:
        lines.append("Per cell, the scale closest to the paper: " + "; ".join(parts) + ".")
    return lines, per_scale


def scale_markdown(exp: Experiment) -> str:
    rows = scale_table(exp)
    scales = sorted({r["scale"] for r in rows if r["scale"] is not None})
    head = ("| scenario | strategy | " + " | ".join(f"scale {s:g}" for s in scales)
            + " | paper (Table 5) |")
    lines = [head, "|---|---|" + "---|" * (len(scales) + 1)]
    for scenario in exp.scenarios:
        for strategy in exp.strategies:
            mine = [r for r in rows if (r["scenario"], r["strategy"]) == (scenario, strategy)]
            if not mine:
                continue
            paper = mine[0]["paper_mean"]
            paper_text = f"{paper:.2f}" if paper is not None else "–"
            if mine[0]["scale"] is None:
                r = mine[0]
                text = f"{r['mean']:.2f} ± {r['se']:.2f} (any scale)"
                lines.append(f"| {scenario} | {strategy} | " + " | ".join(
                    [text] + [""] * (len(scales) - 1)) + f" | {paper_text} |")
                continue
            by = {r["scale"]: r for r in mine}
            cells = []
            for s in scales:
                r = by.get(s)
                cells.append(f"{r['mean']:.2f} ± {r['se']:.2f}"
                             + (f" ({100 * r['cleared']:.0f}% cleared)" if r["cleared"] < 1 else "")
                             if r else "–")
            lines.append(f"| {scenario} | {strategy} | " + " | ".join(cells)
                         + f" | {paper_text} |")
    return "\n".join(lines)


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


def experiment_report(folder: str | Path, out: str | Path | None = None,
                      run: str | None = None, rounds: Sequence[int] | None = None) -> Report:
    """Every figure of an experiment's folder, the chosen run's figures and report.md."""
    exp = load_experiment(folder)
    out = Path(out) if out is not None else Path(folder) / "report"
    out.mkdir(parents=True, exist_ok=True)
    report = Report(out)
    for stem, fig in experiment_figures(exp).items():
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
    agg = len(report.figures)
    for stem, fig in (run_figures(view, rounds) if view is not None else {}).items():
        report.figures.append(_save(fig, out / f"run_{stem}.png"))
    md = [f"# Report: {Path(folder).name}", "",
          f"From `{folder}`: {len(exp.runs)} runs; scenarios {', '.join(exp.scenarios)}; "
          f"strategies {', '.join(exp.strategies)}; rho_max {', '.join(f'{r:g}' for r in exp.rhos)}; "
          f"baseline score scale {', '.join(f'{s:g}' for s in exp.scales)}.", "",
          f"The main table and figures are at rho_max {exp.main_rho:g}"
          + (f" and baseline score scale {exp.main_scale:g}" if len(exp.scales) > 1 else "")
          + ". Paper: Choi and Li, Table 5 (100 seeds per cell). Termination rounds as "
          "median (mean ± std); the other metrics mean ± std.", "",
          "## Summary beside the paper's Table 5", "", summary_table(exp), ""]
    if len(exp.rhos) > 1:
        md += ["## Sensitivity to rho_max beside the paper's Table 6", "",
               "Termination rounds, median (mean ± std) [runs]; the paper's row is BUCB with "
               "100 seeds.", "", rho_table(exp), ""]
    if len(exp.scales) > 1:
        lines, _ = scale_verdict(scale_table(exp))
        seeds = sorted({r["n"] for r in scale_table(exp)})
        md += ["## Baselines against their score scale", "",
               f"Mean termination round ± one standard error ({'/'.join(map(str, seeds))} "
               f"seeds per cell, rho_max {exp.main_rho:g}); a cell that did not clear every "
               "run says how many did (a stalled run counts with T). BUCB and the Oracle do "
               "not use the scale and were run once.", "", scale_markdown(exp), "",
               *lines, ""]
    md += ["## Figures", "", *_figure_list(
        Report(out, report.figures[:agg]), AGGREGATE_FIGURES)]
    if view is None:
        md += ["## One run", "", *report.notes, ""]
    else:
        md += [f"## One run: {view.label}", ""]
        if view.note:
            md += [view.note, ""]
        md += [f"Termination round {chosen.termination_round}; cumulative hazard "
               f"{chosen.cumulative_hazard:.0f}; cleaning rate {chosen.cleaning_rate:.2f}. "
               "Maps place the sites through the shared `AreaProjection` (km east/north of "
               "home, the depot a star).", "",
               *_figure_list(Report(out, report.figures[agg:]), RUN_FIGURES, prefix="run_")]
    report.markdown = out / "report.md"
    report.markdown.write_text("\n".join(md) + "\n", encoding="utf-8")
    return report


_SQLITE_MAGIC = b"SQLite format 3\x00"


def is_journal(path: Path) -> bool:
    try:
        with Path(path).open("rb") as fh:
            return fh.read(16) == _SQLITE_MAGIC
    except OSError:
        return False


def run_report(source: str | Path, out: str | Path | None = None,
               rounds: Sequence[int] | None = None, scenario=None,
               seed: int | None = None) -> Report:
    """One run's figures from a journal file, a rounds.csv, or a folder holding them."""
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
    for stem, fig in run_figures(view, rounds).items():
        report.figures.append(_save(fig, out / f"run_{stem}.png"))
    if view.note:
        report.notes.append(view.note)
    md = [f"# Report: {view.label}", "", f"From `{source}`: {view.n_rounds} rounds.", ""]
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
    md += ["## Figures", "", *_figure_list(report, RUN_FIGURES, prefix="run_")]
    report.markdown = out / "report.md"
    report.markdown.write_text("\n".join(md) + "\n", encoding="utf-8")
    return report


def _cell(value) -> str:
    try:
        f = float(value)
    except (TypeError, ValueError):
        return str(value)
    return f"{f:g}" if f.is_integer() else f"{f:.3f}"


