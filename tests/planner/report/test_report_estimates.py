"""The report's figure of a learning strategy's estimates: drawn for a run with estimates
(from its journal, or an experiment's run), one panel per parameter with the estimate, a
+-1 sd band, the configured value dashed and, where the scenario's [truth] sets it, the
truth's value dotted; not drawn for a run without estimates."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.collections import PolyCollection

from hazmodel.world_params import world_params
from planner.experiment.headless import InstantFleet, run_episode
from planner.experiment.runner import RunStore, _sweep_result, make_tasks, write_outputs
from planner.mission.data import MissionConfig
from planner.mission.journal import Journal
from planner.mission.machine import MissionRun
from planner.mission.replay import JournaledMission, mission_meta
from planner.report.build import experiment_report, run_report
from planner.report.data import load_experiment
from planner.report.estimate_figures import fig_run_estimates
from planner.report.run_view import run_view_from_experiment, run_view_from_journal
from sitl_sim.world import HazardWorld
from tests.planner.estimating import NAME, PARAMETERS, TINY, expected, register
from tests.planner.report.test_report import _check_figure


def _journal(path: Path, strategy: str, scenario=TINY, seed: int = 2) -> Path:
    world = HazardWorld.draw(scenario.sites.count, world_params(scenario), seed)
    cfg = MissionConfig(strategy=strategy, seed=seed, world=True, stop_rule="external")
    journal = Journal.create(path, mission_meta(scenario, world.positions_km, cfg,
                                                command="rehearse"), sync="normal")
    machine = MissionRun(scenario, world.positions_km, cfg)
    InstantFleet(machine, world, step=JournaledMission(machine, journal).step).run()
    journal.close()
    return path


def _panels(fig) -> list:
    return [ax for ax in fig.axes if ax.get_visible()]


def _check_panel(ax, name: str, rounds: list[int], truth: float | None) -> None:
    assert ax.get_title() == name
    lines = {line.get_label(): line for line in ax.get_lines()}
    want = [expected(t, TINY).get(name) for t in rounds]
    estimate = lines["estimate"]
    assert list(estimate.get_xdata()) == rounds
    assert np.allclose(estimate.get_ydata(), [e.mean for e in want])
    configured = lines["configured"]
    assert configured.get_linestyle() == "--"
    assert np.allclose(configured.get_ydata(), [e.prior for e in want])
    band = [c for c in ax.collections if isinstance(c, PolyCollection)]
    assert len(band) == 1
    ys = band[0].get_paths()[0].vertices[:, 1]
    assert np.isclose(ys.min(), min(e.mean - e.std for e in want))
    assert np.isclose(ys.max(), max(e.mean + e.std for e in want))
    if truth is None:
        assert "truth" not in lines
    else:
        assert lines["truth"].get_linestyle() == ":"
        assert np.allclose(lines["truth"].get_ydata(), truth)


def test_a_journal_s_run_with_estimates_has_the_figure_and_one_without_has_not(tmp_path,
                                                                              monkeypatch):
    register(monkeypatch)
    mine = _journal(tmp_path / "mine" / "journal.sqlite", NAME)
    (tmp_path / "bucb").mkdir()
    plain = _journal(tmp_path / "bucb" / "journal.sqlite", "bucb")
    view = run_view_from_journal(mine)
    rounds = [int(t["round"]) for t in view.traces]
    fig = fig_run_estimates(view)
    _check_figure("estimates", fig)  # a title, axis labels, a legend
    assert [ax.get_title() for ax in _panels(fig)] == list(PARAMETERS)
    for ax, name in zip(_panels(fig), PARAMETERS):
        _check_panel(ax, name, rounds, None)
    assert fig_run_estimates(run_view_from_journal(plain)) is None

    report = run_report(mine, out=tmp_path / "mine_report")
    assert (tmp_path / "mine_report" / "run_estimates.png").is_file()
    assert "run_estimates.png" in (tmp_path / "mine_report" / "report.md").read_text()
    run_report(plain, out=tmp_path / "bucb_report")
    assert (tmp_path / "bucb_report" / "run_curves.png").is_file()
    assert not (tmp_path / "bucb_report" / "run_estimates.png").exists()
    assert report.figures


def test_an_experiment_s_run_draws_the_truth_s_value_dotted(tmp_path, monkeypatch):
    register(monkeypatch)
    out = tmp_path / "exp"
    store = RunStore(out)
    results = []
    truth = {"growth_rate_max": 0.2}  # the world grows twice as fast as the planner assumes
    for task in make_tasks([TINY], [NAME, "bucb"], [0], truths=[truth]):
        result = _sweep_result(task, run_episode(task.scenario, task.strategy, task.seed))
        store.save(task, result)
        results.append(result)
    write_outputs(out, results)
    exp = load_experiment(out)
    run = exp.find("scenario1", NAME, 0)
    view = run_view_from_experiment(exp, run)
    rounds = [int(t["round"]) for t in view.traces]
    panels = _panels(fig_run_estimates(view))
    assert [ax.get_title() for ax in panels] == list(PARAMETERS)
    _check_panel(panels[0], "growth_rate_max", rounds, 0.2)
    _check_panel(panels[1], "noise_std", rounds, None)  # the [truth] does not set it

    experiment_report(out, out=tmp_path / "shown", run=f"scenario1:{NAME}:0")
    assert (tmp_path / "shown" / "run_estimates.png").is_file()
    experiment_report(out, out=tmp_path / "plain", run="scenario1:bucb:0")
    assert (tmp_path / "plain" / "run_curves.png").is_file()
    assert not (tmp_path / "plain" / "run_estimates.png").exists()
