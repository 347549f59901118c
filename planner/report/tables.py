"""The report's tables: ours beside the paper's Tables 5 and 6, and the baselines against their score scale.

:func:`summary_table` (every main cell beside Table 5) and :func:`rho_table` (the
termination round by rho_max beside Table 6) are Markdown; :func:`scale_table` gives
the baselines' termination round per score scale, :func:`scale_verdict` says which
scale reproduces Table 5 and :func:`scale_markdown` writes it as Markdown.
planner/report/build.py puts them into ``report.md``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from planner.report.data import PAPER_TABLE6, Experiment
from planner.report.paper import TABLE5

__all__ = ["summary_table", "rho_table", "scale_table", "scale_verdict", "scale_markdown"]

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
    for (scenario, strategy, *_), cell in exp.cells(exp.main_runs()).items():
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
