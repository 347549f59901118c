"""The canvas every report figure is drawn on: a matplotlib Figure on the Agg canvas, no pyplot.

Figures are built on :class:`matplotlib.figure.Figure` directly (no pyplot, no global
state: the Agg canvas renders them), so that a test can check them before they are
saved. :func:`new_figure` makes one; :func:`wrapped_suptitle` gives it a title wrapped to
its width. The figures themselves: planner/report/aggregate_figures.py (an
experiment's) and planner/report/single_run_figures.py (one run's).
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # no display: the report only writes files

from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

__all__ = ["DPI", "new_figure", "wrapped_suptitle"]

DPI = 110


def new_figure(width: float, height: float) -> Figure:
    """A figure on the Agg canvas (so it renders without pyplot)."""
    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def wrapped_suptitle(fig: Figure, text: str) -> None:
    """The figure's title, wrapped to the figure's width."""
    import textwrap

    width = max(40, int(fig.get_figwidth() * 11))
    fig.suptitle("\n".join(textwrap.wrap(text, width)), fontsize=12)
