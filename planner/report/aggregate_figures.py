"""An experiment's figures: each a function of an :class:`~planner.report.data.Experiment` returning a Figure.

They follow the paper's (Choi and Li, Section 5): termination rounds by strategy and
scenario (box plots), remaining hazard and MAE per round (mean with a 10th-90th
percentile band, dashed lines at the mean termination round), posterior variance per
round, sensing ratio over normalised rounds, hazard removed per UGV per round,
termination histograms; plus termination against the baselines' score scale and
against rho_max when the experiment swept them. Each has a title, axis labels and a
legend, on the canvas of planner/report/canvas.py; every strategy keeps its colour
(:data:`STRATEGY_COLOURS`) in every figure.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from planner.report.canvas import new_figure, wrapped_suptitle
from planner.report.data import PAPER_TABLE6, Experiment, RunRow, removed_per_ugv
from planner.report.paper import TABLE5

__all__ = ["STRATEGY_COLOURS", "STRATEGY_LABELS", "fig_termination_boxplots",
           "fig_round_metric", "fig_sensing_ratio", "fig_termination_histograms",
           "fig_score_scale", "fig_rho_sensitivity", "AGGREGATE_METRICS"]

STRATEGY_COLOURS = {"bucb": "#1f77b4", "oracle": "#444444", "point_estimate": "#2ca02c",
                    "random": "#ff7f0e", "round_robin": "#9467bd"}
STRATEGY_LABELS = {"bucb": "BUCB", "oracle": "Oracle", "point_estimate": "Point-Estimate",
                   "random": "Random", "round_robin": "Round-Robin"}
_EXTRA_COLOURS = ["#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f"]
def _colour(strategy: str, strategies: Sequence[str]) -> str:
    if strategy in STRATEGY_COLOURS:
        return STRATEGY_COLOURS[strategy]
    others = [s for s in strategies if s not in STRATEGY_COLOURS]
    return _EXTRA_COLOURS[others.index(strategy) % len(_EXTRA_COLOURS)]


def _label(strategy: str) -> str:
    return STRATEGY_LABELS.get(strategy, strategy)


def _bottom_legend(fig: Figure, handles: list) -> None:
    """One legend for all panels, below them."""
    fig.legend(handles=handles, loc="outside lower center", fontsize=9, frameon=False,
               ncol=_ncol(fig, handles))


def _ncol(fig: Figure, handles: list) -> int:
    """A legend's columns: about 2.4 inches each, fewer when labels are long (a strategy
    named with its run's [truth]), so that the legend fits the figure's width."""
    longest = max((len(str(h.get_label())) for h in handles), default=10)
    fit = int(fig.get_figwidth() * 13 / (longest + 4))
    return max(1, min(len(handles), max(2, int(fig.get_figwidth() / 2.4)), fit))


def _panels(fig: Figure, n: int, sharey: bool = False) -> list:
    axes = fig.subplots(1, max(1, n), squeeze=False, sharey=sharey)[0]
    return list(axes)


def _by_scenario(runs: Sequence[RunRow]) -> dict[str, dict[str, list[RunRow]]]:
    out: dict[str, dict[str, list[RunRow]]] = {}
    for r in runs:
        out.setdefault(r.scenario, {}).setdefault(r.strategy, []).append(r)
    return out


def _subtitle(exp: Experiment) -> str:
    parts = [f"rho_max {exp.main_rho:g}"]
    if len(exp.scales) > 1 or exp.main_scale != 1.0:
        parts.append(f"baseline score scale {exp.main_scale:g}")
    seeds = {len(v) for v in exp.cells(exp.main_runs()).values()}
    parts.append(f"{'/'.join(str(s) for s in sorted(seeds))} seeds per cell")
    return ", ".join(parts)


def fig_termination_boxplots(exp: Experiment) -> Figure:
    """Termination rounds by strategy and scenario: box plots, the paper's mean a diamond."""
    runs = exp.main_runs()
    groups = _by_scenario(runs)
    strategies = [s for s in exp.strategies if any(s in g for g in groups.values())]
    fig = new_figure(max(8.0, 2.2 * len(groups) + 3), 5.5)
    ax = fig.subplots()
    width = 0.8 / max(1, len(strategies))
    for si, scenario in enumerate(groups):
        for k, strategy in enumerate(strategies):
            cell = groups[scenario].get(strategy)
            if not cell:
                continue
            x = si + (k - (len(strategies) - 1) / 2) * width
            colour = _colour(strategy, strategies)
            ax.boxplot([r.termination_round for r in cell], positions=[x],
                       widths=width * 0.85, patch_artist=True, manage_ticks=False,
                       boxprops={"facecolor": colour, "alpha": 0.55, "edgecolor": colour},
                       medianprops={"color": "black"}, whiskerprops={"color": colour},
                       capprops={"color": colour},
                       flierprops={"markeredgecolor": colour, "markersize": 4})
            paper = TABLE5.get((scenario, strategy))
            if paper is not None and math.isclose(exp.main_rho, 0.1):
                ax.plot([x], [paper["termination_round"][1]], marker="D", color="black",
                        markerfacecolor="white", markersize=6, zorder=5)
    ax.set_xticks(range(len(groups)), list(groups))
    ax.set_xlim(-0.6, len(groups) - 0.4)
    ax.set_xlabel("scenario")
    ax.set_ylabel("termination round T_end")
    wrapped_suptitle(fig, f"Termination rounds by strategy and scenario ({_subtitle(exp)})")
    handles = [Patch(facecolor=_colour(s, strategies), alpha=0.55, label=_label(s))
               for s in strategies]
    handles.append(Line2D([], [], marker="D", color="black", markerfacecolor="white",
                          linestyle="none", label="paper's mean (Table 5)"))
    stalled = [r.termination_round for r in runs if not r.cleared]
    if stalled:
        ax.axhline(max(stalled), color="grey", linestyle=":", linewidth=1)
        handles.append(Line2D([], [], color="grey", linestyle=":",
                              label=f"T = {max(stalled)}: runs never cleared"))
    fig.legend(handles=handles, loc="outside lower center", fontsize=9, frameon=False,
               ncol=_ncol(fig, handles))
    ax.grid(axis="y", alpha=0.3)
    return fig


def _matrix(cell: Sequence[RunRow], value: Callable[[RunRow], np.ndarray],
            pad_last: bool) -> np.ndarray:
    """runs x rounds; rounds after a run's end are NaN, or its last value with pad_last."""
    series = [value(r) for r in cell]
    length = max((len(s) for s in series), default=0)
    out = np.full((len(series), length), np.nan)
    for i, s in enumerate(series):
        out[i, : len(s)] = s
        if pad_last and len(s):
            out[i, len(s):] = s[-1]
    return out


def _band(ax, m: np.ndarray, colour: str, label: str, x0: int = 1, spread: str = "p10-90"):
    ok = np.sum(~np.isnan(m), axis=0) > 0
    if not ok.any():
        return
    x = np.arange(x0, x0 + m.shape[1])[ok]
    m = m[:, ok]
    mean = np.nanmean(m, axis=0)
    if spread == "std":
        sd = np.nanstd(m, axis=0)
        lo, hi = mean - sd, mean + sd
    else:
        lo, hi = np.nanpercentile(m, 10, axis=0), np.nanpercentile(m, 90, axis=0)
    ax.plot(x, mean, color=colour, linewidth=2, label=label)
    ax.fill_between(x, lo, hi, color=colour, alpha=0.18, linewidth=0)


def _ugv_mean(r: RunRow) -> np.ndarray:
    return np.array([np.mean(v) if (v := removed_per_ugv(t.get("removed_per_ugv"))) else 0.0
                     for t in r.rounds], dtype=float)


#: name -> (rounds.csv column or a function of a run, y label, title, pad after the end)
AGGREGATE_METRICS: dict[str, tuple] = {
    "remaining_hazard": ("mean_remaining_hazard", "mean remaining hazard per site",
                         "Remaining hazard per round", True),
    "mae": ("mae", "MAE |mu - H| (mean over sites)", "MAE per round", False),
    "posterior_variance": ("mean_variance", "posterior variance sigma^2 (mean over sites)",
                           "Posterior variance per round", False),
    "removed_per_ugv": (_ugv_mean, "hazard removed per UGV", "Hazard removed per UGV per round",
                        False),
}


def fig_round_metric(exp: Experiment, name: str) -> Figure:
    """One per-round metric: per scenario a panel, per strategy the mean over runs with the
    10th-90th percentile band; dashed lines at each strategy's mean termination round."""
    column, ylabel, title, pad = AGGREGATE_METRICS[name]
    value = column if callable(column) else (lambda r, c=column: r.series(c))
    groups = _by_scenario(exp.main_runs())
    strategies = exp.strategies
    fig = new_figure(max(7.0, 4.6 * len(groups)), 4.8)
    axes = _panels(fig, len(groups))
    for ax, (scenario, cells) in zip(axes, groups.items()):
        for strategy, cell in cells.items():
            colour = _colour(strategy, strategies)
            _band(ax, _matrix(cell, value, pad), colour, _label(strategy))
            ax.axvline(float(np.mean([r.termination_round for r in cell])), color=colour,
                       linestyle="--", linewidth=1, alpha=0.8)
        ax.set_title(scenario)
        ax.set_xlabel("round")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.set_xlim(left=1)
    handles, labels = axes[0].get_legend_handles_labels()
    handles.append(Line2D([], [], color="grey", linestyle="--", label="mean termination round"))
    handles.append(Patch(color="grey", alpha=0.18,
                                            label="10th-90th percentile of runs"))
    _bottom_legend(fig, handles)
    note = ("after its end a run counts with its final value" if pad
            else "each round over the runs still going")
    wrapped_suptitle(fig, f"{title}: mean over runs ({_subtitle(exp)}; {note})")
    return fig


def fig_sensing_ratio(exp: Experiment, bins: int = 10) -> Figure:
    """Sensing ratio over normalised rounds (round / T_end in bins): mean and +-1 std band,
    the dashed line at 0.5 a balanced allocation."""
    groups = _by_scenario(exp.main_runs())
    strategies = exp.strategies
    fig = new_figure(max(7.0, 4.6 * len(groups)), 4.8)
    axes = _panels(fig, len(groups), sharey=True)
    centres = (np.arange(bins) + 0.5) / bins
    for ax, (scenario, cells) in zip(axes, groups.items()):
        for strategy, cell in cells.items():
            m = np.full((len(cell), bins), np.nan)
            for i, r in enumerate(cell):
                ratio = r.series("sensing_ratio")
                if not len(ratio):
                    continue
                t = np.arange(1, len(ratio) + 1) / len(ratio)
                idx = np.minimum((t * bins - 1e-9).astype(int), bins - 1)
                for b in range(bins):
                    sel = ratio[idx == b]
                    if len(sel):
                        m[i, b] = float(np.mean(sel))
            colour = _colour(strategy, strategies)
            ok = np.sum(~np.isnan(m), axis=0) > 0
            mean = np.nanmean(m[:, ok], axis=0)
            sd = np.nanstd(m[:, ok], axis=0)
            ax.plot(centres[ok], mean, color=colour, linewidth=2, marker="o", markersize=3,
                    label=_label(strategy))
            ax.fill_between(centres[ok], mean - sd, mean + sd, color=colour, alpha=0.15,
                            linewidth=0)
        ax.axhline(0.5, color="black", linestyle="--", linewidth=1)
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.05)
        ax.set_title(scenario)
        ax.set_xlabel("normalised round (round / T_end)")
        ax.set_ylabel("sensing ratio (sensed / all visited sites)")
        ax.grid(alpha=0.3)
    handles, _ = axes[0].get_legend_handles_labels()
    handles.append(Line2D([], [], color="black", linestyle="--", label="balanced (0.5)"))
    _bottom_legend(fig, handles)
    wrapped_suptitle(fig, f"Sensing ratio over normalised rounds: mean, +-1 std band ({_subtitle(exp)})")
    return fig


def fig_termination_histograms(exp: Experiment) -> Figure:
    """Histogram of termination rounds, per scenario a panel, per strategy a step outline."""
    groups = _by_scenario(exp.main_runs())
    strategies = exp.strategies
    fig = new_figure(max(7.0, 4.6 * len(groups)), 4.6)
    axes = _panels(fig, len(groups))
    for ax, (scenario, cells) in zip(axes, groups.items()):
        values = [r.termination_round for c in cells.values() for r in c]
        edges = np.arange(min(values) - 0.5, max(values) + 1.5, 1.0)
        for strategy, cell in cells.items():
            colour = _colour(strategy, strategies)
            data = [r.termination_round for r in cell]
            ax.hist(data, bins=edges, histtype="stepfilled", alpha=0.25, color=colour)
            ax.hist(data, bins=edges, histtype="step", linewidth=1.8, color=colour,
                    label=f"{_label(strategy)} (mean {np.mean(data):.1f})")
        ax.set_title(scenario)
        ax.set_xlabel("termination round T_end")
        ax.set_ylabel("runs")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    wrapped_suptitle(fig, f"Termination rounds across runs ({_subtitle(exp)})")
    return fig


def _mean_se(values: Sequence[float]) -> tuple[float, float]:
    v = np.asarray(values, dtype=float)
    se = float(np.std(v, ddof=1) / math.sqrt(len(v))) if len(v) > 1 else 0.0
    return float(np.mean(v)), se


def fig_score_scale(exp: Experiment) -> Figure:
    """Each baseline's mean termination round against its score scale (log axis, error
    bars one standard error), the paper's value a dashed line of the same colour; BUCB
    (which the scale does not touch) a grey dotted line."""
    rho = exp.main_rho
    runs = [r for r in exp.runs if math.isclose(r.rho_max, rho)]
    groups = _by_scenario(runs)
    strategies = exp.strategies
    fig = new_figure(max(7.0, 4.8 * len(groups)), 5.4)
    axes = _panels(fig, len(groups), sharey=False)
    for ax, (scenario, cells) in zip(axes, groups.items()):
        for strategy, cell in cells.items():
            colour = _colour(strategy, strategies)
            paper = TABLE5.get((scenario, strategy))
            if strategy in ("bucb", "oracle"):
                mean, _ = _mean_se([r.termination_round for r in cell])
                ax.axhline(mean, color=colour, linestyle=":", linewidth=1.8)
                if paper is not None:
                    ax.axhline(paper["termination_round"][1], color=colour, linestyle="--",
                               linewidth=1, alpha=0.6)
                continue
            by_scale: dict[float, list[int]] = {}
            for r in cell:
                by_scale.setdefault(r.scale, []).append(r.termination_round)
            xs = sorted(by_scale)
            stats = [_mean_se(by_scale[x]) for x in xs]
            ax.errorbar(xs, [s[0] for s in stats], yerr=[s[1] for s in stats], color=colour,
                        marker="o", linewidth=2, capsize=3)
            if paper is not None and math.isclose(rho, 0.1):
                ax.axhline(paper["termination_round"][1], color=colour, linestyle="--",
                           linewidth=1.3)
        ax.set_xscale("log")
        ticks = sorted({r.scale for c in cells.values() for r in c
                        if r.strategy not in ("bucb", "oracle")})
        if ticks:
            ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
            ax.minorticks_off()
        ax.set_title(scenario)
        ax.set_xlabel("baseline score scale (log axis)")
        ax.set_ylabel("mean termination round")
        ax.grid(alpha=0.3, which="both")
    handles = []
    for s in strategies:
        if s in ("bucb", "oracle"):
            handles.append(Line2D([], [], color=_colour(s, strategies), linestyle=":",
                                  linewidth=1.8, label=f"{_label(s)} (ours; scale-free)"))
        else:
            handles.append(Line2D([], [], color=_colour(s, strategies), marker="o",
                                  linewidth=2, label=f"{_label(s)} (ours)"))
    handles.append(Line2D([], [], color="black", linestyle="--", linewidth=1.3,
                          label="paper's Table 5 (same colour)"))
    _bottom_legend(fig, handles)
    n = sorted({len(v) for v in exp.cells(runs).values()})
    wrapped_suptitle(fig, f"Baselines' mean termination round against their score scale "
                 f"(rho_max {rho:g}; {'/'.join(map(str, n))} seeds per point, bars: 1 s.e.)")
    return fig


def fig_rho_sensitivity(exp: Experiment) -> Figure:
    """Mean termination round against rho_max (+-1 std) beside the paper's Table 6 (BUCB)."""
    scale = exp.main_scale
    runs = [r for r in exp.runs
            if r.strategy in ("bucb", "oracle") or math.isclose(r.scale, scale)]
    groups = _by_scenario(runs)
    strategies = exp.strategies
    fig = new_figure(max(7.0, 4.6 * len(groups)), 4.8)
    axes = _panels(fig, len(groups))
    for ax, (scenario, cells) in zip(axes, groups.items()):
        for strategy, cell in cells.items():
            colour = _colour(strategy, strategies)
            by_rho: dict[float, list[int]] = {}
            for r in cell:
                by_rho.setdefault(r.rho_max, []).append(r.termination_round)
            xs = sorted(by_rho)
            ax.errorbar(xs, [np.mean(by_rho[x]) for x in xs],
                        yerr=[np.std(by_rho[x]) for x in xs], color=colour, marker="o",
                        linewidth=2, capsize=3, label=f"{_label(strategy)} (ours)")
        paper = PAPER_TABLE6.get(scenario)
        if paper:
            xs = sorted(paper)
            ax.errorbar(np.array(xs) + 0.002, [paper[x][1] for x in xs],
                        yerr=[paper[x][2] for x in xs], color="black", marker="s",
                        linestyle="--", linewidth=1.2, capsize=3, markerfacecolor="white",
                        label="BUCB (paper, Table 6)")
        ax.set_title(scenario)
        ax.set_xlabel("rho_max (growth rates rho_i ~ U(0, rho_max))")
        ax.set_ylabel("termination round (mean +- std)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper left")
    wrapped_suptitle(fig, "Sensitivity of the termination round to the hazard growth rate")
    return fig
