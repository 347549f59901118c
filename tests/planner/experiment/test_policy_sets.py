"""Parameter sets of the model policy run under their own names: the ablation's
(benchmarks/ablation.py) through the experiment runner, its store and the report."""

import csv
import json
import pickle
import subprocess
import sys
from dataclasses import asdict, replace
from pathlib import Path

import pytest

from benchmarks.ablation import BEST_FROM_V2, SETS
from hazmodel.scenario import load_scenario
from planner.errors import MissionError
from planner.experiment.headless import run_episode
from planner.experiment.runner import RunStore, StoreError, make_tasks
from planner.mission.data import MissionConfig
from planner.mission.machine import MissionRun
from planner.strategies.model import BEST, PolicyParams
from planner.strategies.registry import STRATEGIES, make_strategy

ROOT = Path(__file__).resolve().parents[3]
SMALL = load_scenario(ROOT / "missions" / "scenario1.toml").with_overrides(
    sites={"count": 8}, run={"max_rounds": 4},
    routing={"sensing": {"iterations": 60}, "cleaning": {"iterations": 20}})
SMALL_SET = ["--set", "sites.count=8", "--set", "run.max_rounds=4",
             "--set", "routing.sensing.iterations=60", "--set", "routing.cleaning.iterations=20"]


def test_the_ablation_names_parameter_sets_none_of_them_a_strategy():
    """Every set is PolicyParams under a name the registry does not hold; ``model`` is
    ``best``'s parameters, and ``best`` is ``best_v2`` with the parts added since."""
    assert SETS and not set(SETS) & set(STRATEGIES)
    assert all(isinstance(p, PolicyParams) for p in SETS.values())
    assert SETS["model"] == BEST == BEST_FROM_V2
    assert len(set(SETS.values())) == len(SETS)  # no two sets alike


def test_tasks_carry_the_parameters_and_pickle():
    """A task names its strategy and, for a set, holds the frozen parameters (what a
    spawned worker or a Dask cluster receives); registered strategies hold none."""
    tasks = make_tasks([SMALL], ["bucb", "best_no_orient"], [0], policies=SETS)
    assert [(t.strategy, t.policy) for t in tasks] == [
        ("bucb", None), ("best_no_orient", SETS["best_no_orient"])]
    assert pickle.loads(pickle.dumps(tasks)) == tasks


def test_a_set_runs_as_its_parameters_say():
    """``model`` (best's parameters, the former alias) gives best's run exactly."""
    a = run_episode(SMALL, "best", 1)
    b = run_episode(SMALL, "model", 1, policy=SETS["model"])
    assert b.strategy == "model" and a.metrics == b.metrics and a.rounds == b.rounds


def test_the_store_keeps_a_sets_parameters_and_tells_other_ones_apart(tmp_path):
    task, = make_tasks([SMALL], ["best_no_orient"], [0], policies=SETS)
    result = run_episode(SMALL, task.strategy, 0, policy=task.policy)
    store = RunStore(tmp_path)
    store.save(task, result)
    body = json.loads(next(store.dir.glob("*.json")).read_text())
    assert PolicyParams.from_dict(body["policy"]) == SETS["best_no_orient"]
    assert store.load(task).metrics == result.metrics
    with pytest.raises(StoreError, match="other parameters of best_no_orient"):
        store.load(replace(task, policy=BEST))


def test_a_missions_strategy_is_the_one_its_config_names():
    """MissionRun plans with the strategy given, and refuses one of another name."""
    positions = [[0.1 * i, 0.0] for i in range(8)]
    run = MissionRun(SMALL, positions, MissionConfig(strategy="best_v2"),
                     strategy=make_strategy("best_v2", SETS["best_v2"]))
    assert run.config.strategy == "best_v2"
    with pytest.raises(MissionError, match="names 'bucb'"):
        MissionRun(SMALL, positions, MissionConfig(strategy="bucb"),
                   strategy=make_strategy("best_v2", SETS["best_v2"]))


@pytest.mark.timeout(300)
def test_the_ablation_script_writes_an_experiment_the_report_reads(tmp_path):
    """benchmarks/ablation.py runs sets beside registered strategies and writes what
    ``hazfleet experiment`` writes; ``hazfleet report`` runs a set's run again from its
    stored parameters (the same termination round: no note that the code changed)."""
    out = tmp_path / "abl"
    proc = subprocess.run(
        [sys.executable, "benchmarks/ablation.py", "missions/scenario1.toml", "--strategies",
         "bucb,best_no_orient", "--seeds", "1", "--workers", "1", *SMALL_SET, "--out",
         str(out)], cwd=ROOT, capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, proc.stderr
    runs = list(csv.DictReader((out / "runs.csv").open()))
    assert [r["strategy"] for r in runs] == ["bucb", "best_no_orient"]
    assert (out / "rounds.csv").is_file() and len(json.loads((out / "summary.json").read_text())) == 2
    assert asdict(SETS["best_no_orient"]) == json.loads(
        (out / "runs" / "scenario1__best_no_orient__rho-default__seed0.json").read_text())["policy"]
    report = subprocess.run(
        [sys.executable, "-m", "planner.cli", "report", str(out), "--run",
         "scenario1:best_no_orient:0"], cwd=ROOT, capture_output=True, text=True, timeout=280)
    assert report.returncode == 0, report.stderr
    text = (out / "report" / "report.md").read_text()
    assert "best_no_orient seed 0" in text and "code changed" not in text
