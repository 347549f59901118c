"""The report's figures: each a function returning a matplotlib :class:`~matplotlib.figure.Figure`.

Figures are built on :class:`matplotlib.figure.Figure` directly (no pyplot, no global
state: the Agg canvas renders them), each with a title, axis labels and a legend, so
that a test can check them before they are saved. Maps place the sites through
:class:`hazmodel.projection.AreaProjection` (the same projection as the live web map
and the terminal monitor): the axes span its ``extent_km`` and sites are drawn at their
km east/north of home, the depot at the origin.

The aggregate figures follow the paper's (Choi and Li, Section 5): termination rounds
by strategy and scenario (box plots), remaining hazard and MAE per round (mean with a
10th-90th percentile band, dashed lines at the mean termination round), posterior
variance per round, sensing ratio over normalised rounds, hazard removed per UGV per
round, termination histograms; plus termination against the baselines' score scale
and against rho_max when the experiment swept them. The single-run figures: initial
hazard map, sensing and cleaning activity maps, route snapshots of chosen rounds, the
run's hazard trend and its per-round curves.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import matplotlib

matplotlib.use("Agg")  # no display: the report only writes files

import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from hazmodel.projection import AreaProjection  # noqa: E402
from planner.report.data import PAPER_TABLE6, Experiment, RunRow, RunView, removed_per_ugv
from planner.report.paper import TABLE5

__all__ = ["STRATEGY_COLOURS", "STRATEGY_LABELS", "new_figure", "fig_termination_boxplots",
           "fig_round_metric", "fig_sensing_ratio", "fig_termination_histograms",
           "fig_score_scale", "fig_rho_sensitivity", "fig_site_map", "fig_route_snapshots",
           "fig_run_hazard_trend", "fig_run_curves", "AGGREGATE_METRICS"]

STRATEGY_COLOURS = {"bucb": "#1f77b4", "oracle": "#444444", "point_estimate": "#2ca02c",
                    "random": "#ff7f0e", "round_robin": "#9467bd"}
STRATEGY_LABELS = {"bucb": "BUCB", "oracle": "Oracle", "point_estimate": "Point-Estimate",
                   "random": "Random", "round_robin": "Round-Robin"}
_EXTRA_COLOURS = ["#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f"]
DPI = 110


def _colour(strategy: str, strategies: Sequence[str]) -> str:
    if strategy in STRATEGY_COLOURS:
        return STRATEGY_COLOURS[strategy]
    others = [s for s in strategies if s not in STRATEGY_COLOURS]
    return _EXTRA_COLOURS[others.index(strategy) % len(_EXTRA_COLOURS)]


def _label(strategy: str) -> str:
    return STRATEGY_LABELS.get(strategy, strategy)


def new_figure(width: float, height: float) -> Figure:
    """A figure on the Agg canvas (so it renders without pyplot)."""
    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _suptitle(fig: Figure, text: str) -> None:
    """The figure's title, wrapped to the figure's width."""
    import textwrap

    width = max(40, int(fig.get_figwidth() * 11))
    fig.suptitle("\n".join(textwrap.wrap(text, width)), fontsize=12)


def _bottom_legend(fig: Figure, handles: list) -> None:
    """One legend for all panels, below them."""
    fig.legend(handles=handles, loc="outside lower center", fontsize=9, frameon=False,
               ncol=min(len(handles), max(2, int(fig.get_figwidth() / 2.4))))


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


# ================================================================ aggregate figures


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
    _suptitle(fig, f"Termination rounds by strategy and scenario ({_subtitle(exp)})")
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
               ncol=min(len(handles), max(2, int(fig.get_figwidth() / 2.4))))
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
    _suptitle(fig, f"{title}: mean over runs ({_subtitle(exp)}; {note})")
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
    _suptitle(fig, f"Sensing ratio over normalised rounds: mean, +-1 std band ({_subtitle(exp)})")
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
    _suptitle(fig, f"Termination rounds across runs ({_subtitle(exp)})")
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
    _suptitle(fig, f"Baselines' mean termination round against their score scale "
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
    _suptitle(fig, "Sensitivity of the termination round to the hazard growth rate")
    return fig


# ================================================================ single-run figures


def _map_axes(ax, view: RunView, projection: AreaProjection) -> None:
    x0, x1, y0, y1 = projection.extent_km
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    hw = view.half_width_km
    ax.plot([-hw, hw, hw, -hw, -hw], [-hw, -hw, hw, hw, -hw], color="grey", linewidth=0.6,
            linestyle=":")
    ax.set_xlabel("east of home (km)")
    ax.set_ylabel("north of home (km)")


def _depot(ax):
    return ax.scatter([0.0], [0.0], marker="*", s=260, color="gold", edgecolors="black",
                      linewidths=0.8, zorder=6, label="depot (home)")


def fig_site_map(view: RunView, values: np.ndarray, title: str, colour_label: str,
                 cmap: str = "YlOrRd", annotate: bool = True, counts: bool = False) -> Figure:
    """Sites at their place (the shared projection), coloured by ``values``."""
    assert view.positions_km is not None
    projection = AreaProjection(view.half_width_km)
    fig = new_figure(7.6, 6.4)
    ax = fig.subplots()
    _map_axes(ax, view, projection)
    pos = view.positions_km
    vmax = max(1.0, float(np.max(values))) if counts else None
    sc = ax.scatter(pos[:, 0], pos[:, 1], c=values, cmap=cmap, s=110, edgecolors="black",
                    linewidths=0.6, zorder=4, label="site", vmin=0 if counts else None,
                    vmax=vmax)
    if annotate and len(pos) <= 60:
        for i, (x, y) in enumerate(pos):
            ax.annotate(str(i), (x, y), xytext=(5, 4), textcoords="offset points", fontsize=7,
                        color="#333333")
    _depot(ax)
    bar = fig.colorbar(sc, ax=ax, label=colour_label, shrink=0.85)
    if counts:
        from matplotlib.ticker import MaxNLocator

        bar.locator = MaxNLocator(integer=True)
        bar.update_ticks()
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.11), ncol=2, fontsize=9,
              frameon=False)
    ax.set_title(f"{title}\n{view.label}", fontsize=11)
    return fig


def _route_line(ax, pos: np.ndarray, sites: Sequence[int], **style) -> None:
    pts = [(0.0, 0.0)] + [tuple(pos[s]) for s in sites if 0 <= s < len(pos)] + [(0.0, 0.0)]
    xs, ys = zip(*pts)
    ax.plot(xs, ys, **style)


_SENSE_SHADES = ["#d62728", "#ff9896", "#8c1c13", "#f4a582"]
_CLEAN_SHADES = ["#1f3fb4", "#6baed6", "#08306b", "#4292c6"]


def fig_route_snapshots(view: RunView, rounds: Sequence[int]) -> Figure:
    """The routes of chosen rounds: sites coloured by the hazard at the round's start (the
    truth where known, else the planner's belief), UAV sensing routes in red, UGV
    cleaning routes in blue (dashed), the depot a star."""
    assert view.positions_km is not None
    projection = AreaProjection(view.half_width_km)
    by_round = {rv.round: rv for rv in view.rounds}
    chosen = [r for r in rounds if r in by_round] or [view.rounds[0].round]
    cols = min(3, len(chosen))
    rows = math.ceil(len(chosen) / cols)
    fig = new_figure(5.0 * cols + 1.0, 4.6 * rows + 0.6)
    axes = fig.subplots(rows, cols, squeeze=False)
    pos = view.positions_km
    hazards = [by_round[r].hazard for r in chosen if by_round[r].hazard is not None]
    vmax = max([float(np.max(h)) for h in hazards] + [1.0])
    sc = None
    what = "true hazard" if view.hazard_is_truth else "believed hazard (mu)"
    legend: dict[str, object] = {}
    for k, ax in enumerate(axes.flat):
        if k >= len(chosen):
            ax.set_visible(False)
            continue
        rv = by_round[chosen[k]]
        _map_axes(ax, view, projection)
        if rv.hazard is not None:
            sc = ax.scatter(pos[:, 0], pos[:, 1], c=rv.hazard, cmap="YlOrRd", vmin=0,
                            vmax=vmax, s=70, edgecolors="black", linewidths=0.5, zorder=4,
                            label="site")
        else:
            ax.scatter(pos[:, 0], pos[:, 1], color="lightgrey", s=60, edgecolors="black",
                       linewidths=0.5, zorder=4, label="site")
        for j, (vehicle, sites) in enumerate(sorted(rv.sensing_routes.items())):
            if sites:
                _route_line(ax, pos, sites, color=_SENSE_SHADES[j % len(_SENSE_SHADES)],
                            linewidth=1.8, zorder=3, label=f"{vehicle} sensing")
        for j, (vehicle, sites) in enumerate(sorted(rv.cleaning_routes.items())):
            if sites:
                _route_line(ax, pos, sites, color=_CLEAN_SHADES[j % len(_CLEAN_SHADES)],
                            linewidth=1.8, linestyle="--", zorder=3,
                            label=f"{vehicle} cleaning")
        _depot(ax)
        ax.set_title(f"round {rv.round}", fontsize=11)
        for h, lab in zip(*ax.get_legend_handles_labels()):
            legend.setdefault(lab, h)
    order = sorted(legend, key=lambda lab: (not lab.startswith("site"),
                                            not lab.endswith("sensing"), lab))
    fig.legend([legend[k] for k in order], order, loc="outside lower center", fontsize=9,
               frameon=False, ncol=min(len(order), max(2, int(fig.get_figwidth() / 2.0))))
    if sc is not None:
        fig.colorbar(sc, ax=axes, label=f"{what} at the round's start", shrink=0.8)
    _suptitle(fig, f"Routes of rounds {', '.join(map(str, chosen))}: UAV sensing (red), "
                 f"UGV cleaning (blue, dashed); {view.label}")
    return fig


def fig_run_hazard_trend(view: RunView) -> Figure:
    """True hazard over the run's rounds: median, maximum, 25-75% and 10-90% bands."""
    assert view.true_hazard_by_round
    m = np.array(view.true_hazard_by_round)  # rounds x sites
    x = np.arange(1, len(m) + 1)
    fig = new_figure(8.5, 5.0)
    ax = fig.subplots()
    ax.fill_between(x, np.percentile(m, 10, axis=1), np.percentile(m, 90, axis=1),
                    color="#d62728", alpha=0.12, label="10th-90th percentile of sites")
    ax.fill_between(x, np.percentile(m, 25, axis=1), np.percentile(m, 75, axis=1),
                    color="#d62728", alpha=0.25, label="25th-75th percentile of sites")
    ax.plot(x, np.median(m, axis=1), color="#d62728", linewidth=2, label="median")
    ax.plot(x, np.max(m, axis=1), color="black", linewidth=1.5, linestyle="--", label="maximum")
    ax.set_xlabel("round")
    ax.set_ylabel("true hazard H_i at the round's start")
    ax.set_xlim(1, max(2, len(m)))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=9)
    ax.set_title(f"True hazard levels over rounds\n{view.label}", fontsize=11)
    return fig


_RUN_CURVES = [
    ("remaining_hazard", "remaining true hazard (sum)", "remaining hazard"),
    ("remaining_belief", "remaining believed hazard (sum of mu)", "remaining belief"),
    ("mae", "MAE |mu - H|", "MAE"),
    ("mean_variance", "posterior variance (mean)", "posterior variance"),
    ("sensing_ratio", "sensing ratio", "sensing ratio"),
]


def fig_run_curves(view: RunView) -> Figure:
    """One run's per-round curves (whatever its rounds.csv holds): remaining hazard (or
    belief), MAE, posterior variance, sensing ratio."""
    present = [c for c in _RUN_CURVES
               if view.traces and all(t.get(c[0]) not in (None, "") for t in view.traces)]
    present = present[:4] or [("round", "round", "round")]
    fig = new_figure(11.0, 7.0)
    axes = list(fig.subplots(2, 2, squeeze=False).flat)
    x = [int(float(t.get("round", i + 1))) for i, t in enumerate(view.traces)]
    for ax, (column, ylabel, name) in zip(axes, present):
        y = [float(t[column]) for t in view.traces]
        ax.plot(x, y, marker="o", markersize=3, linewidth=2, color="#1f77b4", label=name)
        ax.set_xlabel("round")
        ax.set_ylabel(ylabel)
        ax.set_title(name, fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    for ax in axes[len(present):]:
        ax.set_visible(False)
    _suptitle(fig, f"Per-round curves of one run: {view.label}")
    return fig
