"""One run's figures: each a function of a :class:`~planner.report.run_view.RunView` returning a Figure.

The initial hazard map, sensing and cleaning activity maps, route snapshots of chosen
rounds, the run's hazard trend and its per-round curves, each with a title, axis labels
and a legend, on the canvas of planner/report/canvas.py. On the team's ground the maps
also draw the operating area's outline, the no-go zones and the rally points, routes as
flown (with their detour corners), and the sites' names; with ``--tiles``, over the
team's basemap (planner/report/basemap.py). Maps place the sites through
:class:`hazmodel.projection.AreaProjection` (the same projection as the live web map
and the terminal monitor): the axes span its ``extent_km`` and sites are drawn at
their km east/north of home, the depot at the origin.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from matplotlib.figure import Figure

from hazmodel.projection import AreaProjection
from planner.report.canvas import new_figure, wrapped_suptitle
from planner.report.route_style import ROUTE_STYLES, route_colour
from planner.report.run_view import RunView

__all__ = ["fig_site_map", "fig_route_snapshots", "fig_run_hazard_trend", "fig_run_curves"]

def _map_axes(ax, view: RunView, projection: AreaProjection) -> None:
    for tile in view.basemap:  # under everything (planner/report/basemap.py)
        ax.imshow(tile.image, extent=(tile.west, tile.east, tile.south, tile.north),
                  origin="upper", interpolation="bilinear", zorder=0)
    x0, x1, y0, y1 = projection.extent_km
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    hw = view.half_width_km
    ax.plot([-hw, hw, hw, -hw, -hw], [-hw, -hw, hw, hw, -hw], color="grey", linewidth=0.6,
            linestyle=":")
    ax.set_xlabel("east of home (km)")
    ax.set_ylabel("north of home (km)")
    ground = view.ground
    if ground is not None:
        if ground["boundary"] is not None:
            xs, ys = zip(*[*ground["boundary"], ground["boundary"][0]])
            ax.plot(xs, ys, color="#37474f", linewidth=1.4, linestyle="--", zorder=2,
                    label="operating area")
        for k, zone in enumerate(ground["zones"]):
            ax.fill(*zip(*zone["outline"]), facecolor="#e53935", alpha=0.25,
                    edgecolor="#b71c1c", linewidth=1.0, zorder=2,
                    label="no-go zone" if k == 0 else None)
        if ground["rally"]:
            rx, ry = zip(*ground["rally"])
            ax.scatter(rx, ry, marker="D", s=70, color="#ffb300", edgecolors="#5d4037",
                       linewidths=0.8, zorder=5, label="rally point")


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
            label = view.names[i] if i < len(view.names) and view.names[i] else str(i)
            ax.annotate(label, (x, y), xytext=(5, 4), textcoords="offset points", fontsize=7,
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


def _route_line(ax, view: RunView, sites: Sequence[int], **style) -> None:
    xs, ys = zip(*view.route_points(sites))  # as flown: around the no-go zones on a ground
    ax.plot(xs, ys, **style)


def _route_style(phase: str, vehicle: str) -> dict:
    """The line of ``vehicle``'s ``phase`` route, as the live map draws it
    (:mod:`planner.report.route_style`)."""
    dash = ROUTE_STYLES[phase].dash
    return {"color": route_colour(phase, vehicle),
            "linestyle": "-" if dash is None else (0, dash)}


def fig_route_snapshots(view: RunView, rounds: Sequence[int]) -> Figure:
    """The routes of chosen rounds: sites coloured by the hazard at the round's start (the
    truth where known, else the planner's belief), UAV sensing routes in blues (dashed),
    UGV cleaning routes in greens, each vehicle in its shade (as on the live map), the
    depot a star."""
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
        for phase, routes in (("sensing", rv.sensing_routes),
                              ("cleaning", rv.cleaning_routes)):
            for vehicle, sites in sorted(routes.items()):
                if sites:
                    _route_line(ax, view, sites, linewidth=1.8, zorder=3,
                                label=f"{vehicle} {phase}", **_route_style(phase, vehicle))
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
    wrapped_suptitle(fig, f"Routes of rounds {', '.join(map(str, chosen))}: UAV sensing (blue, "
                 f"dashed), UGV cleaning (green); {view.label}")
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
    wrapped_suptitle(fig, f"Per-round curves of one run: {view.label}")
    return fig
