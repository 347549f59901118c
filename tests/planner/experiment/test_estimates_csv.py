"""A learning strategy's estimates in rounds.csv: per estimated parameter ``est_NAME``,
``est_NAME_sd`` and ``est_NAME_prior`` columns, empty in the rows of a strategy that learns
none, absent from a sweep of only such strategies; kept by the run store (a resumed sweep
writes the same bytes); mission files take rows whose columns begin late."""

from __future__ import annotations

import csv
from pathlib import Path

from planner.experiment.headless import run_episode
from planner.experiment.runner import (
    ROUND_COLUMNS,
    RunStore,
    _sweep_result,
    make_tasks,
    write_outputs,
)
from planner.service.wiring import write_mission_files
from tests.planner.estimating import NAME, PARAMETERS, TINY, estimate_columns, register

EST = [c for name in PARAMETERS for c in (f"est_{name}", f"est_{name}_sd", f"est_{name}_prior")]


def _sweep(out: Path, strategies: list[str]) -> list:
    """The runs of ``strategies`` on TINY, seed 0, as a sweep's workers make them but in this
    process (the test's strategy is registered here only), stored as the runner stores
    them, and their outputs."""
    store = RunStore(out)
    results = []
    for task in make_tasks([TINY], strategies, [0]):
        result = _sweep_result(task, run_episode(task.scenario, task.strategy, task.seed))
        store.save(task, result)
        results.append(result)
    write_outputs(out, results)
    return results


def _rows(path: Path) -> tuple[list[str], list[dict]]:
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        return list(reader.fieldnames or []), list(reader)


def test_rounds_csv_has_the_estimates_of_the_strategy_that_makes_them(tmp_path, monkeypatch):
    register(monkeypatch)
    out = tmp_path / "out"
    results = _sweep(out, [NAME, "bucb"])
    header, rows = _rows(out / "rounds.csv")
    assert header == ROUND_COLUMNS + EST
    mine = [r for r in rows if r["strategy"] == NAME]
    others = [r for r in rows if r["strategy"] == "bucb"]
    assert mine and others
    for row in mine:
        want = estimate_columns(int(row["round"]), TINY)
        assert {c: float(row[c]) for c in EST} == want
    assert all(row[c] == "" for row in others for c in EST)
    runs_header, _ = _rows(out / "runs.csv")
    assert not any(c.startswith("est_") for c in runs_header)

    # the store keeps them: loaded again, the same files
    tasks = make_tasks([TINY], [NAME, "bucb"], [0])
    loaded = [RunStore(out).load(t) for t in tasks]
    assert [r.estimates for r in loaded] == [r.estimates for r in results]
    assert loaded[1].estimates == ()
    again = tmp_path / "again"
    write_outputs(again, loaded)
    for name in ("runs.csv", "rounds.csv"):
        assert (again / name).read_bytes() == (out / name).read_bytes()


def test_a_sweep_that_estimates_nothing_has_no_estimate_columns(tmp_path):
    out = tmp_path / "out"
    results = _sweep(out, ["bucb"])
    header, _ = _rows(out / "rounds.csv")
    assert header == ROUND_COLUMNS
    stored = next((out / "runs").glob("*.json")).read_text()
    assert '"estimates"' not in stored and results[0].estimates == ()


def test_mission_files_take_rows_whose_estimate_columns_begin_late(tmp_path):
    rows = [{"round": 1, "mae": 1.5},
            {"round": 2, "mae": 1.0, **estimate_columns(2, TINY)}]
    _, path = write_mission_files(tmp_path, {}, rows)
    header, read = _rows(path)
    assert header == ["round", "mae", *EST]
    assert [r["est_noise_std"] for r in read] == ["", "6.0"]
