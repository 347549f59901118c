"""One run's figure of what a learning strategy estimated of the world, round by round.

From the run's rounds.csv-like traces (:attr:`planner.report.run_view.RunView.traces`):
each estimated parameter's ``est_NAME`` (the posterior mean) with a band of one standard
deviation (``est_NAME_sd``) either side, its configured value (``est_NAME_prior``) as a
dashed line and, when the run's scenario has a ``[truth]`` value for it (its
``truth_NAME`` column, :func:`planner.metrics.truth_columns`), the world's value as a
dotted line; one small panel per parameter. A run whose strategy learns nothing has no
such columns, and no figure (:func:`estimated_parameters` is empty).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from matplotlib.figure import Figure

from planner.report.canvas import new_figure, wrapped_suptitle
from planner.report.data import parse_number
from planner.report.run_view import RunView
from planner.strategies.estimates import ESTIMATED

__all__ = ["estimated_parameters", "fig_run_estimates"]


def estimated_parameters(traces: Sequence[dict]) -> list[str]:
    """The parameters some round of ``traces`` has an estimate of, in :data:`ESTIMATED`
    order."""
    return [name for name in ESTIMATED
            if any(t.get(f"est_{name}") not in (None, "") for t in traces)]


def _truth(traces: Sequence[dict], name: str) -> float:
    values = [parse_number(t.get(f"truth_{name}")) for t in traces]
    return next((v for v in values if not math.isnan(v)), math.nan)


def fig_run_estimates(view: RunView) -> Figure | None:
    """Each estimated parameter per round: the estimate with a +-1 sd band, the configured
    value dashed, the truth's dotted (when known); None when nothing was estimated."""
    names = estimated_parameters(view.traces)
    if not names:
        return None
    cols = min(3, len(names))
    rows = math.ceil(len(names) / cols)
    fig = new_figure(3.8 * cols + 0.6, 3.0 * rows + 0.8)
    axes = list(fig.subplots(rows, cols, squeeze=False).flat)
    x = [int(parse_number(t.get("round"), i + 1)) for i, t in enumerate(view.traces)]
    for ax, name in zip(axes, names):
        mean = [parse_number(t.get(f"est_{name}")) for t in view.traces]
        sd = [parse_number(t.get(f"est_{name}_sd"), 0.0) for t in view.traces]
        prior = [parse_number(t.get(f"est_{name}_prior")) for t in view.traces]
        low = [m - s for m, s in zip(mean, sd)]
        high = [m + s for m, s in zip(mean, sd)]
        ax.fill_between(x, low, high, color="#1f77b4", alpha=0.2, linewidth=0,
                        label="estimate +- 1 sd")
        ax.plot(x, mean, marker="o", markersize=3, linewidth=2, color="#1f77b4",
                label="estimate")
        ax.plot(x, prior, linestyle="--", linewidth=1.4, color="#555555", label="configured")
        truth = _truth(view.traces, name)
        if not math.isnan(truth):
            ax.axhline(truth, linestyle=":", linewidth=1.8, color="#d62728", label="truth")
        ax.set_title(name, fontsize=10)
        ax.set_xlabel("round")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for ax in axes[len(names):]:
        ax.set_visible(False)
    wrapped_suptitle(fig, f"The world's parameters as the strategy estimated them after "
                          f"each round: {view.label}")
    return fig
