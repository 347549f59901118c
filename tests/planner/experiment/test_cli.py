"""`hazfleet experiment`: output files, reruns, and clean errors for bad input."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.processes import stop
from tests.waiting import wait_until

ROOT = Path(__file__).resolve().parents[3]
SCENARIO1 = str(ROOT / "missions" / "scenario1.toml")


def hazfleet(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "planner.cli", *args], capture_output=True, text=True,
        cwd=cwd or ROOT, timeout=300,
    )


def _assert_one_line_error(proc, *needles):
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert lines, "no error message"
    assert all(n in lines[-1] for n in needles), lines[-1]


def test_set_switches_the_sensing_solver_and_refuses_keys_it_lacks_in_one_line(tmp_path):
    """``--set routing.sensing.solver=pyvrp`` switches solver (checked before any run:
    a key given with it that it lacks, an unknown solver, a flat key of the layout before
    issue 23, each exit 2 with one line naming it)."""
    args = ["experiment", SCENARIO1, "--strategies", "bucb", "--seeds", "1", "--workers", "1"]
    cases = [
        (["routing.sensing.solver=pyvrp", "routing.sensing.restart_after=5"],
         ("routing.sensing.restart_after", 'not a key of solver "pyvrp"')),
        (["routing.sensing.neighbours=5"], ("routing.sensing.neighbours",
                                            'not a key of solver "sisr"')),
        (["routing.sensing.solver=greedy"], ("routing.sensing.solver", "unknown solver")),
        (["routing.sensing_iterations=40"], ("routing.sensing_iterations",
                                             "now routing.sensing.iterations")),
    ]
    for i, (sets, needles) in enumerate(cases):
        out = tmp_path / f"o{i}"
        bad = hazfleet(*args, *(x for s in sets for x in ("--set", s)), "--out", str(out))
        _assert_one_line_error(bad, *needles)
        assert len(bad.stderr.strip().splitlines()) == 1 and not out.exists()


def test_missing_scenario_file_exits_2_with_one_line(tmp_path):
    """A scenario path that does not exist: exit 2, the path named, no traceback."""
    proc = hazfleet("experiment", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o"))
    _assert_one_line_error(proc, "nope.toml", "no such scenario file")
    assert len(proc.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "body, needles",
    [
        ('name = "bad"\n[fleet]\nugv_capacity = -1\n', ("fleet.ugv_capacity", "greater than 0")),
        ('name = "bad"\n[fleet]\nuav_max_distance_km = 0\n', ("fleet.uav_max_distance_km",)),
        ('name = "bad"\n[fleet]\nrotors = 4\n', ("fleet.rotors", "unknown key")),
    ],
)
def test_invalid_scenario_exits_2_naming_the_field(tmp_path, body, needles):
    """Negative capacity, zero range, unknown key: one line naming the field, exit 2."""
    path = tmp_path / "bad.toml"
    path.write_text(body)
    proc = hazfleet("experiment", str(path), "--out", str(tmp_path / "o"))
    _assert_one_line_error(proc, "bad.toml", *needles)
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--strategies", "bucb,greedy"], "unknown strategy 'greedy'"),
        (["--seeds", "0"], "must be >= 1"),
        (["--rho-max", "0,x"], "not a comma-separated list"),
        (["--workers", "two"], "not an integer"),
    ],
)
def test_bad_arguments_exit_2(tmp_path, extra, needle):
    """Bad option values are refused by the parser with exit 2 and a precise reason."""
    proc = hazfleet("experiment", SCENARIO1, "--out", str(tmp_path / "o"), *extra)
    _assert_one_line_error(proc, needle)


def test_experiment_writes_runs_rounds_and_summary_identically_on_rerun(tmp_path):
    """Two seeds x two strategies x two rho_max in 2 spawned workers; a rerun is byte-identical."""
    args = ["experiment", SCENARIO1, "--strategies", "bucb,oracle", "--seeds", "2",
            "--seed-start", "5", "--rho-max", "0,0.05", "--workers", "2"]
    first = hazfleet(*args, "--out", str(tmp_path / "a"))
    assert first.returncode == 0, first.stderr
    second = hazfleet(*args, "--out", str(tmp_path / "b"))
    assert second.returncode == 0, second.stderr
    for name in ("runs.csv", "rounds.csv", "summary.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name

    runs = list(csv.DictReader((tmp_path / "a" / "runs.csv").open()))
    assert len(runs) == 8
    need = ["scenario", "strategy", "seed", "rho_max", "termination_round", "cleared",
            "cumulative_hazard", "cleaning_rate", "final_mae"]
    assert list(runs[0])[: len(need)] == need
    assert {r["scenario"] for r in runs} == {"scenario1"}
    assert {r["strategy"] for r in runs} == {"bucb", "oracle"}
    assert {r["seed"] for r in runs} == {"5", "6"}
    assert {float(r["rho_max"]) for r in runs} == {0.0, 0.05}
    assert {r["cleared"] for r in runs} <= {"true", "false"}

    rounds = list(csv.DictReader((tmp_path / "a" / "rounds.csv").open()))
    per_run = {}
    for row in rounds:
        per_run.setdefault((row["strategy"], row["seed"], row["rho_max"]), []).append(row)
    for r in runs:
        trace = per_run[(r["strategy"], r["seed"], r["rho_max"])]
        assert len(trace) == int(r["termination_round"])
        assert {"mae", "mean_variance", "sensing_ratio", "removed_per_ugv",
                "sensing_routes", "cleaning_routes"} <= set(trace[0])

    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert len(summary) == 4
    for entry in summary:
        assert entry["n"] == 2 and 0.0 <= entry["cleared_fraction"] <= 1.0
        for metric in ("termination_round", "cumulative_hazard", "cleaning_rate", "final_mae"):
            assert set(entry[metric]) == {"median", "mean", "std"}
    # the printed table shows our cells beside the paper's (BUCB at rho_max 0: mean 7.03)
    bucb_rho0 = [line for line in first.stdout.splitlines()
                 if line.startswith("scenario1") and " bucb " in line and " 0 " in line]
    assert len(bucb_rho0) == 1 and "mean 7.03" in bucb_rho0[0] and "+-" in bucb_rho0[0]


@pytest.mark.timeout(400)
@pytest.mark.parametrize("sig,code", [("INT", 130), ("TERM", 143)])
def test_an_interrupted_sweep_stops_and_keeps_the_runs_that_finished(tmp_path, sig, code):
    """SIGINT or SIGTERM during a sweep: the workers are stopped, the process exits 130 /
    143 with one line saying how many runs finished, and exactly those runs are written
    (CSVs and one stored file each); ``--resume`` then runs the rest."""
    import re
    import signal

    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "planner.cli", "experiment", str(ROOT / "missions" / "scenario2.toml"),
         "--strategies", "bucb", "--seeds", "40", "--workers", "2", "--out", str(out)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # the signal lands once the sweep runs (its first run is stored), not while the
        # interpreter still imports: a condition, waited for with a generous deadline
        wait_until(lambda: any((out / "runs").glob("*.json")), 240, "the sweep's first run",
                   alive=lambda: None if proc.poll() is None else f"exited {proc.returncode}")
    finally:
        _out, err = stop(proc, getattr(signal, f"SIG{sig}"), grace_s=60)
    assert proc.returncode == code, err[-2000:]
    line = err.strip().splitlines()[-1]
    match = re.search(r"interrupted by SIG\w+: (\d+) of 40 runs finished", line)
    assert match, err
    done = int(match.group(1))
    if done:
        rows = list(csv.DictReader((out / "runs.csv").open()))
        assert len(rows) == done
    else:
        assert not (out / "runs.csv").exists()
    assert len(list((out / "runs").glob("*.json"))) == done
    if sig == "INT":  # and the sweep goes on from there
        resumed = hazfleet("experiment", str(ROOT / "missions" / "scenario2.toml"),
                           "--strategies", "bucb", "--seeds", "40", "--workers", "2",
                           "--resume", str(out))
        assert resumed.returncode == 0, resumed.stderr
        assert f"{done} of 40 runs already done" in resumed.stdout
        assert len(list(csv.DictReader((out / "runs.csv").open()))) == 40


@pytest.mark.timeout(240)
def test_a_resumed_sweep_runs_only_what_is_missing_and_writes_the_same_files(tmp_path):
    """Every finished run is on disk (DIR/runs/*.json) as it finishes. A sweep that lost
    half its runs and its CSVs (as an interrupted one has) continues with ``--resume DIR``:
    it says how many were done, runs the rest, and writes runs.csv, rounds.csv and
    summary.json byte-identical to the uninterrupted sweep's. Resuming with other options
    is refused in one line (exit 2), as is resuming a folder that holds no sweep."""
    import shutil

    args = ["experiment", SCENARIO1, "--strategies", "bucb,random", "--seeds", "3",
            "--workers", "2"]
    full = hazfleet(*args, "--out", str(tmp_path / "a"))
    assert full.returncode == 0, full.stderr
    stored = sorted((tmp_path / "a" / "runs").glob("*.json"))
    assert len(stored) == 6
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    for name in ("runs.csv", "rounds.csv", "summary.json"):
        (tmp_path / "b" / name).unlink()
    for path in sorted((tmp_path / "b" / "runs").glob("*.json"))[::2]:
        path.unlink()
    resumed = hazfleet(*args, "--resume", str(tmp_path / "b"))
    assert resumed.returncode == 0, resumed.stderr
    assert "resuming" in resumed.stdout and "3 of 6 runs already done" in resumed.stdout
    for name in ("runs.csv", "rounds.csv", "summary.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    other = hazfleet(*args, "--baseline-score-scale", "200", "--resume", str(tmp_path / "b"))
    assert other.returncode == 2
    lines = other.stderr.strip().splitlines()
    assert len(lines) == 1 and "another scenario1" in lines[0]
    empty = hazfleet(*args, "--resume", str(tmp_path / "nothing"))
    assert empty.returncode == 2 and "no interrupted sweep" in empty.stderr


@pytest.mark.timeout(240)
def test_a_signal_while_a_run_is_being_recorded_waits_until_it_is_stored(tmp_path):
    """A signal that lands while a finished run is being saved does not cut the save
    short: the run is counted as finished exactly when its file is on disk (the race
    behind an interrupted sweep that reported 2 finished runs with 1 stored)."""
    import os
    import signal

    from hazmodel.scenario import load_scenario
    from planner.experiment.runner import Interrupted, RunStore, make_tasks, run_tasks

    class SignalledStore(RunStore):
        def save(self, task, result):
            os.kill(os.getpid(), signal.SIGTERM)  # arrives before the file is written
            super().save(task, result)

    tasks = make_tasks([load_scenario(SCENARIO1)], ["bucb"], range(3))
    store = SignalledStore(tmp_path)
    with pytest.raises(Interrupted) as stop:
        run_tasks(tasks, workers=1, store=store)
    assert stop.value.signum == signal.SIGTERM
    assert len(stop.value.done) == 1
    assert len(list(store.dir.glob("*.json"))) == 1
    assert [store.load(t) for t in tasks if store.load(t)] == stop.value.done


def test_set_changes_a_key_of_every_scenario_and_a_resume_must_repeat_it(tmp_path):
    """``--set SECTION.KEY=VALUE`` overrides every scenario file of the sweep (here the
    horizon T and the sensing budget of scenarios 1 and 3), the stored runs carry the
    scenario they ran, so a resume with another ``--set`` is refused in one line; a bad
    override is refused with exit 2 naming the key, before any run."""
    scenario3 = str(ROOT / "missions" / "scenario3.toml")
    sets = ["--set", "run.max_rounds=2", "--set", "routing.sensing.iterations=40"]
    args = ["experiment", SCENARIO1, scenario3, "--strategies", "bucb", "--seeds", "1",
            "--workers", "1"]
    done = hazfleet(*args, *sets, "--out", str(tmp_path / "a"))
    assert done.returncode == 0, done.stderr
    runs = list(csv.DictReader((tmp_path / "a" / "runs.csv").open()))
    assert {r["scenario"] for r in runs} == {"scenario1", "scenario3"}
    assert all(int(r["termination_round"]) <= 2 for r in runs)
    assert any(r["cleared"] == "false" for r in runs)  # neither clears in two rounds
    for path in (tmp_path / "a" / "runs").glob("*.json"):
        stored = json.loads(path.read_text())["scenario"]
        assert stored["run"]["max_rounds"] == 2
        assert stored["routing"]["sensing"]["iterations"] == 40
    other = hazfleet(*args, "--set", "run.max_rounds=2", "--resume", str(tmp_path / "a"))
    assert other.returncode == 2
    lines = other.stderr.strip().splitlines()
    assert len(lines) == 1 and "another scenario" in lines[0]
    same = hazfleet(*args, *sets, "--resume", str(tmp_path / "a"))
    assert same.returncode == 0 and "2 of 2 runs already done" in same.stdout
    bad = hazfleet(*args, "--set", "routing.nope=1", "--out", str(tmp_path / "b"))
    _assert_one_line_error(bad, "routing.nope", "unknown key")
    assert not (tmp_path / "b").exists()
    malformed = hazfleet(*args, "--set", "sensing_iterations=1", "--out", str(tmp_path / "c"))
    _assert_one_line_error(malformed, "want SECTION.KEY=VALUE")


def test_an_experiment_on_the_teams_ground_keeps_the_layout_and_names_the_routes(tmp_path):
    """``[sites] file``: rounds.csv adds each round's routes by the sites' names (every
    seed's: the layout is the file's, tests/hazmodel/test_ground_files.py); a sweep
    without named sites keeps the columns it had."""
    plant = str(ROOT / "missions" / "examples" / "plant.toml")
    out = tmp_path / "exp"
    proc = hazfleet("experiment", plant, "--strategies", "bucb", "--seeds", "2", "--workers",
                    "1", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    with (out / "rounds.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    names = {"pump house", "east tank", "north gate", "loading bay", "drain 1", "drain 2",
             "yard west", "yard south", "silo", "outfall", "culvert", "workshop"}
    for row in rows:
        for ids, named in ((row["sensing_routes"], row["sensing_route_names"]),
                           (row["cleaning_routes"], row["cleaning_route_names"])):
            assert [r.split(":")[0] for r in ids.split("|")] == \
                [r.split(":")[0] for r in named.split("|")]
            stops = {s for r in named.split("|") for s in r.split(":")[1].split("-") if s}
            assert stops <= names
    assert {r["seed"] for r in rows} == {"0", "1"}
    assert any(r["sensing_route_names"].count("-") for r in rows)
    plain = tmp_path / "plain"
    assert hazfleet("experiment", SCENARIO1, "--strategies", "bucb", "--seeds", "1",
                    "--workers", "1", "--out", str(plain)).returncode == 0
    with (plain / "rounds.csv").open() as fh:
        assert "sensing_route_names" not in fh.readline()
