"""``hazfleet report``: every figure drawn, titled, labelled and with a legend; real PNGs of a
sensible size; report.md's tables; the rho_max and score-scale sweeps' keys and resume; the
single-run figures from a rehearsal-style rounds.csv and from a journal."""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from matplotlib.image import imread  # noqa: E402

from hazmodel.scenario import load_scenario
from planner.cli import main
from planner.experiment.runner import RunStore, make_tasks, run_tasks, task_key, write_outputs
from planner.report.build import (
    AGGREGATE_FIGURES,
    RUN_FIGURES,
    experiment_figures,
    experiment_report,
    run_figures,
    run_report,
)
from planner.report.data import load_experiment, parse_routes
from planner.report.run_view import (
    run_view_from_experiment,
    run_view_from_journal,
    run_view_from_rounds_csv,
)
from planner.report.tables import scale_table, scale_verdict

ROOT = Path(__file__).resolve().parents[3]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _small(name: str, sites: int = 12, rounds: int = 5):
    """A shipped scenario cut down so that a run takes a fraction of a second."""
    return load_scenario(ROOT / "missions" / f"{name}.toml").with_overrides(
        sites={"count": sites}, run={"max_rounds": rounds},
        routing={"sensing": {"iterations": 150}, "cleaning": {"iterations": 20}})


SCENARIOS = (_small("scenario1"), _small("scenario3", sites=14))
STRATEGIES = ("bucb", "random")
RHOS = (0.05, 0.1)
SCALES = (1.0, 200.0)


@pytest.fixture(scope="module")
def experiment(tmp_path_factory) -> Path:
    """2 scenarios x 2 strategies x 2 seeds x 2 rho_max, the baseline at 2 score scales."""
    out = tmp_path_factory.mktemp("exp") / "out"
    tasks = make_tasks(SCENARIOS, STRATEGIES, [0, 1], RHOS, SCALES)
    store = RunStore(out)
    write_outputs(out, run_tasks(tasks, workers=2, store=store))
    return out


def _has_title(fig) -> bool:
    sup = fig._suptitle.get_text() if fig._suptitle is not None else ""
    axes = [a for a in fig.axes if a.get_visible() and a.get_label() != "<colorbar>"]
    return bool(sup.strip()) or all(a.get_title().strip() for a in axes)


def _check_figure(name: str, fig) -> None:
    axes = [a for a in fig.axes if a.get_visible() and a.get_label() != "<colorbar>"]
    assert axes, name
    assert _has_title(fig), f"{name}: no title"
    for ax in axes:
        assert ax.get_xlabel().strip(), f"{name}: an axes without an x label"
        assert ax.get_ylabel().strip(), f"{name}: an axes without a y label"
    legends = list(fig.legends) + [a.get_legend() for a in axes if a.get_legend() is not None]
    assert legends, f"{name}: no legend"
    assert any(t.get_text().strip() for lg in legends for t in lg.get_texts()), name


def test_every_figure_has_a_title_axis_labels_and_a_legend(experiment):
    """All the aggregate figures (the sweeps' included) and the single-run ones are drawn,
    each with a title, x and y labels on every panel, and a legend."""
    exp = load_experiment(experiment)
    figs = experiment_figures(exp)
    assert set(figs) == set(AGGREGATE_FIGURES)
    for name, fig in figs.items():
        _check_figure(name, fig)
    view = run_view_from_experiment(exp, exp.find("scenario1", "bucb", 0))
    assert not view.note  # run again, it ends where the stored run ended
    run_figs = run_figures(view, [1, 2, 3])
    assert set(run_figs) == set(RUN_FIGURES) - {"estimates"}  # BUCB learns nothing
    for name, fig in run_figs.items():
        _check_figure(name, fig)


def test_report_writes_real_pngs_of_a_sensible_size_and_the_tables(experiment, tmp_path):
    out = tmp_path / "report"
    report = experiment_report(experiment, out, run="scenario3:bucb:1", rounds=[1, 3])
    names = {p.stem for p in report.figures}
    assert names == set(AGGREGATE_FIGURES) | {f"run_{n}" for n in RUN_FIGURES
                                              if n != "estimates"}  # BUCB learns nothing
    for path in report.figures:
        data = path.read_bytes()
        assert data[:8] == PNG_MAGIC, path
        assert len(data) > 20_000, f"{path.name}: only {len(data)} bytes"
        height, width = imread(path).shape[:2]
        assert width >= 600 and height >= 400, f"{path.name}: {width}x{height}"
    md = report.markdown.read_text()
    assert "## Summary beside the paper's Table 5" in md
    assert "| scenario1 | bucb |" in md and "7 (6.82 ± 1.03)" in md  # the paper's cell
    assert "Table 6" in md and "7 (7.16 ± 0.90)" in md  # paper, scenario1 at rho 0.05
    assert "rho_max = 0.05" in md and "rho_max = 0.1" in md
    assert "## Baselines against their score scale" in md and "scale 200" in md
    assert "score scale" in md and ("reproduce" in md)
    for path in report.figures:
        assert f"({path.name})" in md
    assert "## Sites" not in md  # a drawn layout names no sites


def test_rho_and_scale_sweeps_key_their_runs_and_resume_byte_identically(experiment, tmp_path):
    """Runs are keyed by rho_max and (for the baselines) the score scale; BUCB runs once per
    rho; a sweep with stored runs missing runs only those, and the files are identical."""
    tasks = make_tasks(SCENARIOS, STRATEGIES, [0, 1], RHOS, SCALES)
    keys = [task_key(t) for t in tasks]
    assert len(keys) == len(set(keys)) == 2 * 2 * (2 + 2 * 2)
    assert "scenario1__bucb__rho-0.05__seed0" in keys
    assert "scenario1__random__rho-0.1__scale-200.0__seed1" in keys
    assert not any("bucb" in k and "scale" in k for k in keys)
    scaled = [t for t in tasks if t.score_scale == 200.0]
    assert all(t.scenario.scoring.baseline_score_scale == 200.0 for t in scaled)
    # without sweeps the keys are what they always were
    assert task_key(make_tasks(SCENARIOS[:1], ["bucb"], [7])[0]) == \
        "scenario1__bucb__rho-default__seed7"

    copy = tmp_path / "copy"
    shutil.copytree(experiment, copy)
    for key in (keys[0], keys[-1]):
        (copy / "runs" / f"{key}.json").unlink()
    ran = []
    results = run_tasks(tasks, workers=1, store=RunStore(copy), on_done=ran.append)
    assert len(ran) == 2
    write_outputs(copy, results)
    for name in ("runs.csv", "rounds.csv", "summary.json"):
        assert (copy / name).read_bytes() == (experiment / name).read_bytes(), name
    rows = list(csv.DictReader((experiment / "runs.csv").open()))
    assert {(r["strategy"], r["baseline_score_scale"]) for r in rows} == {
        ("bucb", "1.0"), ("random", "1.0"), ("random", "200.0")}
    assert {float(r["rho_max"]) for r in rows} == set(RHOS)


def test_scale_verdict_names_the_closest_reading():
    rows = [
        {"scenario": "scenario1", "strategy": "random", "scale": 1.0, "n": 10, "mean": 40.0,
         "se": 2.0, "cleared": 0.3, "paper_mean": 10.45, "paper_se": 0.2},
        {"scenario": "scenario1", "strategy": "random", "scale": 20.0, "n": 10, "mean": 10.6,
         "se": 0.5, "cleared": 1.0, "paper_mean": 10.45, "paper_se": 0.2},
    ]
    lines, per_scale = scale_verdict(rows)
    assert per_scale[20.0]["matched"] == 1 and per_scale[1.0]["matched"] == 0
    assert "Scale(s) 20 reproduce" in lines[0]


def _rehearsal_style_folder(experiment: Path, tmp_path: Path) -> tuple[Path, object]:
    """A rehearsal's output: rounds.csv with its keys and the RoundTrace columns (here the
    headless engine's rows of one run) and summary.json; no journal."""
    exp = load_experiment(experiment)
    run = exp.find("scenario1", "bucb", 1)
    folder = tmp_path / "rehearsal"
    folder.mkdir()
    with (folder / "rounds.csv").open("w", newline="") as fh:
        cols = [c for c in run.rounds[0] if c != "baseline_score_scale"]
        w = csv.DictWriter(fh, cols, extrasaction="ignore")
        w.writeheader()
        w.writerows(run.rounds)
    (folder / "summary.json").write_text('{"scenario": "scenario1", "seed": 1}\n')
    return folder, exp.find("scenario1", "bucb", 1)


def test_single_run_figures_from_a_rehearsal_style_rounds_csv(experiment, tmp_path):
    folder, run = _rehearsal_style_folder(experiment, tmp_path)
    # the layout from the scenario file and the seed: the same sites, visits and routes as
    # the experiment's run drawn again
    exp = load_experiment(experiment)
    again = run_view_from_experiment(exp, run)
    scenario = SCENARIOS[0].with_overrides(hazard={"growth_rate_max": 0.1})
    view = run_view_from_rounds_csv(folder / "rounds.csv", scenario)
    assert np.array_equal(view.positions_km, again.positions_km)
    for phase in ("sensing", "cleaning"):
        assert np.array_equal(view.visit_counts(phase), again.visit_counts(phase))
    assert [r.sensing_routes for r in view.rounds] == [r.sensing_routes for r in again.rounds]
    report = run_report(folder, scenario=scenario, rounds=[1, 2])
    names = {p.stem for p in report.figures}
    assert {"run_sensing_activity_map", "run_cleaning_activity_map", "run_routes",
            "run_curves"} <= names
    for path in report.figures:
        assert path.read_bytes()[:8] == PNG_MAGIC and path.stat().st_size > 20_000
    assert "## Rounds" in report.markdown.read_text()
    # without the scenario the layout is unknown: the curves only, and a note that says so
    bare = run_report(folder / "rounds.csv", out=tmp_path / "bare")
    assert {p.stem for p in bare.figures} == {"run_curves"}
    assert any("layout is unknown" in n for n in bare.notes)


def test_single_run_figures_from_a_journal(tmp_path):
    """A journaled headless mission (as ``hazfleet rehearse`` journals one): the layout,
    routes and beliefs come from the journal, the initial map from the seeded draw."""
    from hazmodel.world_params import world_params
    from planner.experiment.headless import InstantFleet
    from planner.mission.data import MissionConfig
    from planner.mission.journal import Journal
    from planner.mission.machine import MissionRun
    from planner.mission.replay import JournaledMission, mission_meta
    from sitl_sim.world import HazardWorld

    scenario = SCENARIOS[0]
    world = HazardWorld.draw(scenario.sites.count, world_params(scenario), 3)
    initial = world.hazard
    config = MissionConfig(strategy="bucb", seed=3, world=True, stop_rule="external")
    path = tmp_path / "journal.sqlite"
    journal = Journal.create(path, mission_meta(scenario, world.positions_km, config,
                                                command="rehearse"))
    machine = MissionRun(scenario, world.positions_km, config)
    InstantFleet(machine, world, step=JournaledMission(machine, journal).step).run()
    journal.close()
    view = run_view_from_journal(path)
    assert view.initial_is_truth and np.allclose(view.initial_hazard, initial)
    assert len(view.rounds) == len(machine.records)
    assert view.rounds[0].sensing_routes == {
        r.vehicle: list(r.sites) for r in machine.records[0].sensing_plan.routes}
    report = run_report(path, out=tmp_path / "r")
    assert {"run_initial_hazard_map", "run_routes", "run_curves"} <= {
        p.stem for p in report.figures}


def test_parse_routes():
    assert parse_routes("uav1:3-7-2|uav2:") == {"uav1": [3, 7, 2], "uav2": []}
    assert parse_routes("") == {}


def test_cli_report_and_experiment_report(tmp_path, capsys):
    """``hazfleet experiment --report`` writes the report beside the sweep; ``hazfleet
    report`` on a folder with nothing to draw, or a bad --run, is one error line, exit 2."""
    sc = tmp_path / "tiny.toml"
    sc.write_text('name = "tiny"\n[sites]\ncount = 8\n[run]\nmax_rounds = 3\n'
                  '[routing.sensing]\niterations = 100\n[routing.cleaning]\niterations = 10\n')
    out = tmp_path / "sweep"
    code = main(["experiment", str(sc), "--strategies", "bucb,round_robin", "--seeds", "1",
                 "--workers", "1", "--baseline-score-scale", "1,5", "--out", str(out),
                 "--report"])
    assert code == 0, capsys.readouterr().err
    assert (out / "report" / "report.md").is_file()
    assert (out / "report" / "score_scale.png").is_file()
    capsys.readouterr()
    assert main(["report", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no such file or folder" in err[0]
    assert main(["report", str(out), "--run", "tiny:bucb:99"]) == 2
    assert "no such run" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["experiment", str(sc), "--out", str(tmp_path / "x"),
              "--baseline-score-scale", "1,-2"])
    assert "score scales must be positive" in capsys.readouterr().err


def test_scale_table_counts_every_cell(experiment):
    rows = scale_table(load_experiment(experiment))
    random = [r for r in rows if r["strategy"] == "random" and r["scenario"] == "scenario1"]
    assert sorted(r["scale"] for r in random) == list(SCALES)
    assert all(r["n"] == 2 for r in rows)


def test_an_experiment_without_its_stored_runs_still_gets_the_aggregate_figures(experiment,
                                                                                 tmp_path):
    """runs.csv and rounds.csv alone (no runs/): every aggregate figure, and a note that the
    single-run figures need the stored runs."""
    folder = tmp_path / "csv_only"
    folder.mkdir()
    for name in ("runs.csv", "rounds.csv"):
        shutil.copy(experiment / name, folder / name)
    report = experiment_report(folder)
    assert {p.stem for p in report.figures} == set(AGGREGATE_FIGURES)
    assert any("no stored run" in n for n in report.notes)
    assert "no stored run" in report.markdown.read_text()


def test_a_truth_sweep_shows_each_worlds_truth_beside_the_planners_values(tmp_path):
    """An experiment over two worlds (--truth-set noise_std=2.5,10): the summary table and
    every aggregate figure's legend name each strategy with its world's truth beside the
    planner's value, the cells are kept apart, and a run of it is drawn again from its
    stored key (the same termination round, no note)."""
    out = tmp_path / "out"
    tasks = make_tasks(SCENARIOS[:1], ["bucb"], [0, 1],
                       truths=[{"noise_std": 2.5}, {"noise_std": 10.0}])
    write_outputs(out, run_tasks(tasks, workers=1, store=RunStore(out)))
    exp = load_experiment(out)
    assert exp.truths == [(("noise_std", "2.5", "5.0"),), (("noise_std", "10.0", "5.0"),)]
    shown = exp.labelled()
    labels = ["bucb, truth noise_std 2.5 (planner 5)", "bucb, truth noise_std 10 (planner 5)"]
    assert shown.strategies == labels
    assert [len(c) for c in shown.cells(shown.main_runs()).values()] == [2, 2]
    for name, fig in experiment_figures(shown).items():
        texts = {t.get_text() for lg in fig.legends + [a.get_legend() for a in fig.axes
                                                       if a.get_legend() is not None]
                 for t in lg.get_texts()}
        assert all(any(t.startswith(label) for t in texts) for label in labels), name
    report = experiment_report(out, out / "report", run="scenario1:bucb:1")
    md = report.markdown.read_text()
    assert all(f"| scenario1 | {label} | 2 |" in md for label in labels)
    assert "Worlds (the simulator's [truth] beside the planner's [hazard])" in md
    assert "run again" not in md and "## One run: scenario1 bucb seed 1" in md


def test_without_matplotlib_the_report_is_one_line_naming_the_extra(experiment, tmp_path,
                                                                     capsys, monkeypatch):
    """A checkout installed without the report extra: ``hazfleet report`` says so in one
    line (exit 1) and writes nothing, instead of a traceback from the first figure."""
    monkeypatch.setitem(__import__("sys").modules, "matplotlib", None)
    out = tmp_path / "report"
    assert main(["report", str(experiment), "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "needs matplotlib" in err[0] and ".[report]" in err[0]
    assert not out.exists()
