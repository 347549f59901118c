"""What ``hazfleet report`` draws from: an experiment's folder, or one run's.

* :func:`load_experiment` reads an experiment's ``runs.csv`` and ``rounds.csv``
  (``hazfleet experiment``) into :class:`Experiment`: every run with its keys
  (scenario, strategy, seed, rho_max, baseline score scale) and per-round traces.
* :mod:`planner.report.run_view` makes one run's view (:class:`~planner.report.run_view.RunView`)
  from an experiment's run, a journal or a ``rounds.csv``.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from planner.errors import PlannerError

__all__ = ["ReportError", "RunRow", "Experiment", "load_experiment", "parse_routes",
           "removed_per_ugv", "read_rounds_csv", "parse_number", "PAPER_TABLE6", "DEFAULT_RHO"]

#: the paper's rho_max of Table 5 (and the scenarios' default)
DEFAULT_RHO = 0.1

#: the paper's Table 6: BUCB termination rounds by rho_max, (median, mean, std)
PAPER_TABLE6: dict[str, dict[float, tuple[float, float, float]]] = {
    "scenario1": {0.0: (7, 7.03, 0.85), 0.05: (7, 7.16, 0.90), 0.10: (7, 6.82, 1.03),
                  0.125: (8, 7.66, 1.03), 0.15: (8, 7.73, 1.06)},
    "scenario2": {0.0: (16, 16.16, 1.13), 0.05: (18, 18.17, 1.41), 0.10: (20, 20.02, 2.33),
                  0.125: (24, 23.95, 3.14), 0.15: (28, 28.33, 5.20)},
    "scenario3": {0.0: (11, 11.28, 0.82), 0.05: (12, 12.16, 1.13), 0.10: (12, 12.07, 0.99),
                  0.125: (13, 13.47, 1.20), 0.15: (14, 14.35, 1.43)},
}


class ReportError(PlannerError):
    """The folder or file holds nothing a report can be drawn from."""


def parse_number(text: str | None, default: float = math.nan) -> float:
    """A CSV cell as a number (``default`` when empty or not one)."""
    if text is None or text == "":
        return default
    try:
        return float(text)
    except ValueError:
        return default


def _short(text: str) -> str:
    value = parse_number(text)
    return text if math.isnan(value) else f"{value:g}"


def _truth_of_row(row: dict) -> tuple[tuple[str, str, str], ...]:
    """A runs.csv/rounds.csv row's truth: its non-empty ``truth_KEY`` columns, each with
    its ``assumed_KEY``."""
    return tuple((k[6:], v, row.get(f"assumed_{k[6:]}", "")) for k, v in row.items()
                 if k.startswith("truth_") and v not in (None, ""))


def _bool(text: str | None) -> bool:
    return str(text).strip().lower() in {"true", "1", "yes"}


def parse_routes(text: str | None) -> dict[str, list[int]]:
    """``"uav1:3-7-2|uav2:"`` (rounds.csv) to ``{"uav1": [3, 7, 2], "uav2": []}``."""
    routes: dict[str, list[int]] = {}
    if not text:
        return routes
    for part in str(text).split("|"):
        if not part:
            continue
        vehicle, _, sites = part.partition(":")
        routes[vehicle] = [int(s) for s in sites.split("-") if s.strip()]
    return routes


def removed_per_ugv(text: str | None) -> list[float]:
    """``"12.5;25.0"`` to ``[12.5, 25.0]``."""
    if not text:
        return []
    return [float(v) for v in str(text).split(";") if v.strip()]


# ----------------------------------------------------------------- an experiment


@dataclass
class RunRow:
    """One run of an experiment (a runs.csv row) and its rounds (rounds.csv rows)."""

    scenario: str
    strategy: str
    seed: int
    rho_max: float
    scale: float
    termination_round: int
    cleared: bool
    cumulative_hazard: float
    cleaning_rate: float
    final_mae: float
    rounds: list[dict] = field(default_factory=list)
    # the world's [truth]: (key, the world's value, the planner's) as runs.csv writes them
    # (its truth_KEY and assumed_KEY columns); () without one
    truth: tuple[tuple[str, str, str], ...] = ()

    @property
    def key(self) -> tuple:
        return (self.scenario, self.strategy, self.rho_max, self.scale, self.truth)

    @property
    def truth_label(self) -> str:
        """``"truth growth_rate_max 0.2 (planner 0.1)"``; ``""`` without a [truth]."""
        return ("truth " + ", ".join(f"{k} {_short(w)} (planner {_short(a)})"
                                     for k, w, a in self.truth)) if self.truth else ""

    @property
    def world_growth(self) -> bool:
        """Whether the world's growth rate (rho_max) is the run's [truth]'s."""
        return any(k == "growth_rate_max" for k, _, _ in self.truth)

    def series(self, column: str) -> np.ndarray:
        """One rounds.csv column as floats, round 1 first."""
        return np.array([parse_number(r.get(column)) for r in self.rounds], dtype=float)


@dataclass
class Experiment:
    """An experiment's runs, in the order runs.csv lists them."""

    folder: Path
    runs: list[RunRow]

    @property
    def scenarios(self) -> list[str]:
        return list(dict.fromkeys(r.scenario for r in self.runs))

    @property
    def strategies(self) -> list[str]:
        return list(dict.fromkeys(r.strategy for r in self.runs))

    @property
    def rhos(self) -> list[float]:
        """The rho_max swept (a [truth]'s growth rate is shown with its truth instead)."""
        return sorted({r.rho_max for r in self.runs if not r.world_growth}) or sorted(
            {float(a) for r in self.runs for k, _, a in r.truth if k == "growth_rate_max"})

    @property
    def truths(self) -> list[tuple]:
        """The worlds' [truth]s of the runs, first-seen order (``[()]``: none)."""
        return list(dict.fromkeys(r.truth for r in self.runs))

    def labelled(self) -> Experiment:
        """The experiment with each strategy named with its run's [truth] beside the
        planner's values (``"bucb, truth noise_std 10 (planner 5)"``), so that tables and
        figures keep each truth apart and say it; the experiment itself without truths."""
        if self.truths == [()]:
            return self
        return Experiment(self.folder, [replace(r, strategy=f"{r.strategy}, {r.truth_label}")
                                        if r.truth else r for r in self.runs])

    @property
    def scales(self) -> list[float]:
        return sorted({r.scale for r in self.runs})

    @property
    def main_rho(self) -> float:
        """The rho_max of the main tables: the paper's 0.1 when run, else the most runs'."""
        return _main(self.rhos, [r.rho_max for r in self.runs], DEFAULT_RHO)

    @property
    def main_scale(self) -> float:
        """The baselines' scale of the main tables: the paper's 1 when run, else the most
        runs'."""
        return _main(self.scales, [r.scale for r in self.runs], 1.0)

    def main_runs(self) -> list[RunRow]:
        """The runs of the main tables and figures: at :attr:`main_rho`, with BUCB and the
        Oracle (scale-free) at any scale and the baselines at :attr:`main_scale`."""
        rho, scale = self.main_rho, self.main_scale
        return [r for r in self.runs if (math.isclose(r.rho_max, rho) or r.world_growth)
                and (r.strategy.split(", ")[0] in ("bucb", "oracle")
                     or math.isclose(r.scale, scale))]

    def cells(self, runs: Iterable[RunRow] | None = None) -> dict[tuple, list[RunRow]]:
        """Runs grouped by (scenario, strategy, rho_max, scale), first-seen order."""
        groups: dict[tuple, list[RunRow]] = {}
        for r in self.runs if runs is None else runs:
            groups.setdefault(r.key, []).append(r)
        return groups

    def find(self, scenario: str, strategy: str, seed: int) -> RunRow | None:
        """The run (scenario, strategy, seed) of the main cell, else any such run."""
        matches = [r for r in self.runs
                   if (r.scenario, r.strategy, r.seed) == (scenario, strategy, seed)]
        main = [r for r in matches if r in self.main_runs()]
        return (main or matches or [None])[0]


def _main(values: Sequence[float], all_values: Sequence[float], preferred: float) -> float:
    for v in values:
        if math.isclose(v, preferred):
            return v
    if not all_values:
        return preferred
    counts: dict[float, int] = {}
    for v in all_values:
        counts[v] = counts.get(v, 0) + 1
    return max(counts, key=lambda v: (counts[v], -v))


def read_rounds_csv(path: Path) -> list[dict]:
    with Path(path).open(newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def load_experiment(folder: str | Path) -> Experiment:
    """The runs of ``folder/runs.csv`` with their rounds from ``folder/rounds.csv``."""
    folder = Path(folder)
    runs_path = folder / "runs.csv"
    if not runs_path.is_file():
        raise ReportError(f"{folder}: no runs.csv (not an experiment's output folder)")
    with runs_path.open(newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    runs: list[RunRow] = []
    index: dict[tuple, RunRow] = {}
    for row in rows:
        try:
            run = RunRow(
                scenario=row["scenario"], strategy=row["strategy"], seed=int(row["seed"]),
                rho_max=float(row["rho_max"]), scale=parse_number(row.get("baseline_score_scale"), 1.0),
                termination_round=int(row["termination_round"]), cleared=_bool(row["cleared"]),
                cumulative_hazard=parse_number(row["cumulative_hazard"]),
                cleaning_rate=parse_number(row["cleaning_rate"]), final_mae=parse_number(row["final_mae"]),
                truth=_truth_of_row(row))
        except (KeyError, ValueError) as error:
            raise ReportError(f"{runs_path}: unreadable row ({error})") from None
        runs.append(run)
        index[(run.scenario, run.strategy, run.seed, run.rho_max, run.scale, run.truth)] = run
    rounds_path = folder / "rounds.csv"
    if rounds_path.is_file():
        for row in read_rounds_csv(rounds_path):
            try:
                key = (row["scenario"], row["strategy"], int(row["seed"]),
                       float(row["rho_max"]), parse_number(row.get("baseline_score_scale"), 1.0),
                       _truth_of_row(row))
            except (KeyError, ValueError):
                continue
            run = index.get(key)
            if run is not None:
                run.rounds.append(row)
    if not runs:
        raise ReportError(f"{runs_path}: no runs")
    return Experiment(folder, runs)
