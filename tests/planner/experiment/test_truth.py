"""The world apart from the planner's assumptions (issue 27, item 1): a scenario's
``[truth]`` sets the simulated world's own values of keys of ``[hazard]``; the planner
plans with ``[hazard]`` alone. ``hazfleet experiment --truth-set`` sweeps it."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hazmodel.errors import ScenarioError
from hazmodel.scenario import HazardConfig, TruthConfig, load_scenario, parse_scenario
from hazmodel.world_params import world_params
from planner.experiment import headless
from planner.experiment.headless import run_episode
from planner.experiment.runner import RunStore, make_tasks, run_tasks, task_key, write_outputs
from planner.mission import machine as machine_module
from sitl_sim.world import HazardWorld

ROOT = Path(__file__).resolve().parents[3]
SC1 = ROOT / "missions" / "scenario1.toml"
#: the issue's hard cell: the world grows and spreads faster, starts higher, reads noisier
HARD = {"growth_rate_max": 0.15, "spread_coefficient": 0.02, "noise_std": 10.0,
        "initial_max": 150.0}


def _small():
    return load_scenario(SC1).with_overrides(
        sites={"count": 10}, run={"max_rounds": 6},
        routing={"sensing": {"iterations": 100}, "cleaning": {"iterations": 20}})


def test_truth_takes_every_key_of_hazard_and_nothing_else():
    assert set(TruthConfig.model_fields) == set(HazardConfig.model_fields)
    sc = parse_scenario('name = "x"\n[truth]\ngrowth_rate_max = 0.2\nremoval = "planned"\n')
    assert sc.truth_keys() == {"growth_rate_max": 0.2, "removal": "planned"}
    assert sc.world_hazard.growth_rate_max == 0.2 and sc.world_hazard.removal == "planned"
    assert sc.hazard == HazardConfig()  # the planner's values are untouched
    assert sc.world_hazard.noise_std == sc.hazard.noise_std  # keys not named: [hazard]'s


@pytest.mark.parametrize("body, expected", [
    ("[truth]\ngrowth = 0.2\n", "x.toml: truth.growth: unknown key"),
    ("[truth]\nnoise_std = -1\n",
     "x.toml: truth.noise_std: Input should be greater than or equal to 0 (got -1)"),
    ("[truth]\ncarrying_capacity = 0\n",
     "x.toml: truth.carrying_capacity: Input should be greater than 0 (got 0)"),
    ('[truth]\nspread_distance_unit = "ft"\n',
     "x.toml: truth.spread_distance_unit: Input should be 'm' or 'km' (got 'ft')"),
])
def test_a_bad_key_of_truth_is_one_line_naming_it(tmp_path, body, expected):
    path = tmp_path / "x.toml"
    path.write_text('name = "x"\n' + body)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(info.value) == str(tmp_path / expected)


def test_a_scenario_without_truth_dumps_and_compares_as_before():
    """No ``truth`` in the dump (journals and stored runs unchanged); an empty ``[truth]``
    is none; a scenario with one goes through its dump whole."""
    plain = load_scenario(SC1)
    assert "truth" not in plain.model_dump() and plain.truth is None
    empty = parse_scenario(SC1.read_text() + "\n[truth]\n", source="s")
    assert empty == plain and "truth" not in empty.model_dump(mode="json")
    told = plain.with_overrides(truth=HARD)
    assert told.model_dump(mode="json")["truth"] == HARD
    assert type(plain).model_validate(told.model_dump(mode="json")) == told
    assert told.assumed() == plain and told != plain


def test_the_world_is_hazard_overridden_by_truth():
    """The world's parameters are the truth's; the same seed places the sites alike (the
    planner's layout), but draws the truth's initial hazards and growth rates."""
    plain = load_scenario(SC1)
    told = plain.with_overrides(truth=HARD)
    params = world_params(told)
    assert (params.growth_rate_max, params.spread_coefficient, params.noise_std,
            params.initial_max) == (0.15, 0.02, 10.0, 150.0)
    a = HazardWorld.draw(20, world_params(plain), 5)
    b = HazardWorld.draw(20, params, 5)
    assert np.array_equal(a.positions_km, b.positions_km)
    assert np.allclose(b.hazard, 1.5 * a.hazard) and np.allclose(b.growth_rate, 1.5 * a.growth_rate)


def _planner_inputs(monkeypatch, scenario, strategy, seed):
    """What the planner of one headless run is built from: the machine's and the
    RoundPlanner's arguments (scenario, layout, config, strategy's name, seed)."""
    seen: dict = {}

    class Machine(machine_module.MissionRun):
        def __init__(self, sc, positions, config=None, strategy=None):
            super().__init__(sc, positions, config, strategy)
            seen["machine"] = (self.scenario, np.asarray(positions).tolist(), config,
                               self._strategy.name)

    class Planner(machine_module.RoundPlanner):
        def __init__(self, positions, sc, strat, s, **kw):
            seen["planner"] = (np.asarray(positions).tolist(), sc, strat.name, s, kw)
            super().__init__(positions, sc, strat, s, **kw)

    monkeypatch.setattr(headless, "MissionRun", Machine)
    monkeypatch.setattr(machine_module, "RoundPlanner", Planner)
    result = run_episode(scenario, strategy, seed)
    return seen, result


@pytest.mark.parametrize("strategy", ["best", "bucb"])
def test_the_planner_is_built_from_the_same_inputs_with_and_without_a_truth(monkeypatch,
                                                                            strategy):
    """The planner never sees ``[truth]``: the machine and the RoundPlanner (and so the
    strategy, which plans from the RoundPlanner's scenario) get identical arguments with
    and without it, ``[truth]`` not among them; the truth changes the world the readings
    come from, and so the outcome."""
    sc = _small()
    without, plain = _planner_inputs(monkeypatch, sc, strategy, 2)
    with_truth, told = _planner_inputs(monkeypatch, sc.with_overrides(truth=HARD), strategy, 2)
    assert with_truth == without
    assert with_truth["planner"][1].truth is None and with_truth["machine"][0].truth is None
    assert told.rounds[0].hazard_start > plain.rounds[0].hazard_start  # a higher start
    assert told.metrics.cumulative_hazard != plain.metrics.cumulative_hazard
    assert told.truth == (("spread_coefficient", 0.02, 0.01), ("initial_max", 150.0, 100.0),
                          ("growth_rate_max", 0.15, 0.1), ("noise_std", 10.0, 5.0))
    assert told.rho_max == 0.15 and plain.rho_max == 0.1 and plain.truth == ()


def test_a_truth_sweep_keys_its_runs_writes_its_columns_and_resumes(tmp_path):
    """Each truth is a run of its own, named in its key; runs.csv, rounds.csv and the
    summary carry the world's values beside the planner's; a sweep without a truth has
    none of those columns; the stored runs resume to the same files."""
    sc = _small()
    truths = [{"noise_std": 2.5}, {"noise_std": 10.0}]
    tasks = make_tasks([sc], ["bucb"], [0, 1], truths=truths)
    keys = [task_key(t) for t in tasks]
    assert keys[0] == "scenario1__bucb__truth-noise_std-2.5__rho-default__seed0"
    assert len(set(keys)) == 4
    out = tmp_path / "out"
    results = run_tasks(tasks, store=RunStore(out))
    summary = write_outputs(out, results)
    rows = list(csv.DictReader((out / "runs.csv").open()))
    assert [(r["truth_noise_std"], r["assumed_noise_std"]) for r in rows] == [
        ("2.5", "5.0"), ("2.5", "5.0"), ("10.0", "5.0"), ("10.0", "5.0")]
    rounds = list(csv.DictReader((out / "rounds.csv").open()))
    assert {r["truth_noise_std"] for r in rounds} == {"2.5", "10.0"}
    assert [(e["truth_noise_std"], e["n"]) for e in summary] == [(2.5, 2), (10.0, 2)]
    stored = json.loads((out / "runs" / f"{keys[0]}.json").read_text())
    assert stored["scenario"]["truth"] == {"noise_std": 2.5}
    again = tmp_path / "again"
    shutil.copytree(out / "runs", again / "runs")
    ran: list = []
    write_outputs(again, run_tasks(tasks, store=RunStore(again), on_done=ran.append))
    assert not ran
    for name in ("runs.csv", "rounds.csv"):
        assert (again / name).read_bytes() == (out / name).read_bytes()
    plain = tmp_path / "plain"
    write_outputs(plain, run_tasks(make_tasks([sc], ["bucb"], [0])))
    header = (plain / "runs.csv").read_text().splitlines()[0]
    assert "truth" not in header and "assumed" not in header


def _hazfleet(*args):
    return subprocess.run([sys.executable, "-m", "planner.cli", *args], capture_output=True,
                          text=True, cwd=ROOT, timeout=300)


@pytest.mark.parametrize("extra, needle", [
    (["--truth-set", "growth=0.2"], "scenario1: truth.growth: unknown key"),
    (["--truth-set", "noise_std=-1"], "truth.noise_std: Input should be greater than or equal"),
    (["--truth-set", "noise_std"], "want KEY=VALUE"),
    (["--truth-set", "noise_std=1", "--truth-set", "noise_std=2"], "a key is given twice"),
    (["--truth-set", "growth_rate_max=0.2", "--rho-max", "0.1"], "give one"),
])
def test_a_bad_truth_set_exits_2_with_one_line(tmp_path, extra, needle):
    proc = _hazfleet("experiment", str(SC1), "--strategies", "bucb", "--seeds", "1",
                     "--workers", "1", *extra, "--out", str(tmp_path / "o"))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert needle in lines[-1], proc.stderr
    # one line (argparse's own errors come after its usage, as every bad option's do)
    assert len(lines) == 1 or lines[0].startswith("usage:"), proc.stderr
    assert not (tmp_path / "o").exists()


def test_truth_set_sweeps_every_combination_of_its_values(tmp_path):
    """``--truth-set growth_rate_max=0.1,0.2 --truth-set noise_std=10``: two worlds, each
    named in runs.csv beside the planner's values; the summary says each."""
    sc = tmp_path / "small.toml"
    sc.write_text('name = "small"\n[sites]\ncount = 8\n[run]\nmax_rounds = 4\n'
                  "[routing.sensing]\niterations = 80\n[routing.cleaning]\niterations = 20\n")
    out = tmp_path / "o"
    proc = _hazfleet("experiment", str(sc), "--strategies", "bucb", "--seeds", "1",
                     "--workers", "1", "--truth-set", "growth_rate_max=0.1,0.2",
                     "--truth-set", "noise_std=10", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.DictReader((out / "runs.csv").open()))
    assert [(r["rho_max"], r["truth_growth_rate_max"], r["assumed_growth_rate_max"],
             r["truth_noise_std"], r["assumed_noise_std"]) for r in rows] == [
        ("0.1", "0.1", "0.1", "10.0", "5.0"), ("0.2", "0.2", "0.1", "10.0", "5.0")]
    assert "growth_rate_max=0.2 (0.1) noise_std=10.0 (5.0)" in proc.stdout


def test_a_report_finds_the_runs_of_a_truth_sweep_over_a_files_own_truth(tmp_path):
    """A scenario with its own ``[truth]`` swept by ``--truth-set`` over another key: the
    runs' keys name the swept key only, their rows both; the report still finds each run
    (its single-run figures are drawn, not skipped with "no stored run")."""
    pytest.importorskip("matplotlib")
    sc = tmp_path / "small.toml"
    sc.write_text('name = "small"\n[sites]\ncount = 8\n[run]\nmax_rounds = 4\n'
                  "[routing.sensing]\niterations = 80\n[routing.cleaning]\niterations = 20\n"
                  "[truth]\nnoise_std = 7.0\n")
    out = tmp_path / "o"
    proc = _hazfleet("experiment", str(sc), "--strategies", "bucb", "--seeds", "1",
                     "--workers", "1", "--truth-set", "growth_rate_max=0.15", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert [p.name for p in (out / "runs").glob("*.json")] == [
        "small__bucb__truth-growth_rate_max-0.15__rho-default__seed0.json"]
    proc = _hazfleet("report", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "no stored run" not in proc.stdout + proc.stderr
    assert (out / "report" / "run_routes.png").is_file()


def test_a_journal_records_the_worlds_truth_and_the_planner_restored_has_none(tmp_path):
    """A journaled mission against a world with a [truth] (as a rehearsal journals it):
    the meta's scenario has the truth (what the world ran), the restored machine plans
    without it, and the report's initial map is the truth's seeded draw."""
    from planner.experiment.headless import InstantFleet
    from planner.mission.data import MissionConfig
    from planner.mission.journal import Journal
    from planner.mission.machine import MissionRun
    from planner.mission.replay import JournaledMission, mission_meta, restore
    from planner.report.run_view import run_view_from_journal

    scenario = _small().with_overrides(truth=HARD)
    world = HazardWorld.draw(scenario.sites.count, world_params(scenario), 3)
    config = MissionConfig(strategy="bucb", seed=3, world=True, stop_rule="external")
    path = tmp_path / "journal.sqlite"
    journal = Journal.create(path, mission_meta(scenario, world.positions_km, config,
                                                command="rehearse"))
    machine = MissionRun(scenario, world.positions_km, config)
    InstantFleet(machine, world, step=JournaledMission(machine, journal).step).run()
    journal.close()
    restored = restore(path)
    assert restored.meta["scenario"]["truth"] == HARD
    assert restored.machine.scenario == scenario.assumed()
    assert [r.sensing_plan for r in restored.machine.records] == [
        r.sensing_plan for r in machine.records]
    view = run_view_from_journal(path)
    assert np.allclose(view.initial_hazard, HazardWorld.draw(
        scenario.sites.count, world_params(scenario), 3).hazard)


def test_the_robustness_study_runs_its_cells_with_the_planner_at_the_papers_values():
    """benchmarks/robustness.py: the issue's cells; in each, best, BUCB and the Oracle plan
    with the paper's values in a world of the cell's, and best told the truth plans with
    the world's values (its belief's noise too) in a world without a [truth]; the previous
    default (best without learning) runs beside best with the wrong values."""
    from benchmarks.robustness import CELLS, FIXED, FIXED_POLICY, TOLD, study_tasks

    assert CELLS["all"] == {"growth_rate_max": 0.15, "spread_coefficient": 0.02,
                            "noise_std": 10.0}
    assert len(CELLS) == 11
    sc = load_scenario(SC1)
    runs = study_tasks([sc], {"paper": {}, "noise 10": {"noise_std": 10.0}}, range(2))
    assert [(c, k) for _, c, k, _ in runs[::2]] == [
        ("paper", "best"), ("paper", "bucb"), ("paper", "oracle"), ("paper", FIXED),
        ("noise 10", "best"), ("noise 10", "bucb"), ("noise 10", "oracle"),
        ("noise 10", FIXED), ("noise 10", TOLD)]
    for _, cell, strategy, task in runs:
        if strategy == FIXED:
            assert task.policy == FIXED_POLICY and task.policy.learning is None
        else:
            assert task.policy is None
        if strategy == TOLD:
            assert task.strategy == "best" and task.scenario.truth is None
            assert task.scenario.hazard.noise_std == task.scenario.belief.noise_std == 10.0
        else:
            assert task.scenario.assumed() == sc
            assert task.scenario.truth_keys() == CELLS[cell]
