"""Scenarios stored before issue 23 (flat routing keys) still load where they are read:
a journal's meta (planner/mission/replay.py), an experiment's stored runs for
``--resume`` (planner/experiment/runner.py) and for ``hazfleet report``
(planner/report/run_view.py)."""

import json
from pathlib import Path

import numpy as np
import pytest

from hazmodel.routing import FLAT_KEYS
from hazmodel.scenario import load_scenario
from planner.experiment.runner import RunStore, StoreError, make_tasks, run_tasks, task_key
from planner.mission.machine import MissionConfig
from planner.mission.replay import machine_from_meta, mission_meta
from planner.report.run_view import stored_run
from tests.hazmodel.test_routing import FLAT_DEFAULTS

ROOT = Path(__file__).resolve().parents[2]
# what was stored before issue 23 ran the team-orienteering search, the default then (the
# flat layout has no other sensing solver's keys)
SC1 = load_scenario(ROOT / "missions" / "scenario1.toml").with_overrides(
    routing={"sensing": {"solver": "ils"}})
TINY = SC1.with_overrides(sites={"count": 6}, run={"max_rounds": 2},
                          routing={"sensing": {"iterations": 30}, "cleaning": {"iterations": 8}})


def _flat(dump: dict) -> dict:
    """A scenario dump as it was stored before issue 23: every routing key flat (the keys
    of the solver not chosen at their defaults, as a stored dump holds them)."""
    routing = dump["routing"]
    flat = {**FLAT_DEFAULTS, "cost_per_km": routing["cost_per_km"]}
    for old, (table, key) in FLAT_KEYS.items():
        if key in routing[table]:
            flat[old] = routing[table][key]
    return {**dump, "routing": flat}


def test_a_journal_meta_with_flat_routing_keys_builds_the_same_machine():
    """``machine_from_meta`` on a meta written before issue 23 runs the same scenario."""
    config = MissionConfig(strategy="bucb", seed=1, world=True, stop_rule="external")
    meta = mission_meta(SC1, np.zeros((SC1.sites.count, 2)), config)
    old = json.loads(json.dumps({**meta, "scenario": _flat(meta["scenario"])}))
    assert old["scenario"]["routing"]["sensing_iterations"] == 800
    assert machine_from_meta(old).scenario == machine_from_meta(meta).scenario == SC1


def test_stored_runs_with_flat_routing_keys_resume_and_draw(tmp_path):
    """A run stored before issue 23 is the same scenario's run: ``--resume`` keeps it and
    ``hazfleet report`` reads its scenario; another scenario is still told apart, and a
    stored scenario this version cannot read is one line."""
    assert _flat(SC1.model_dump(mode="json"))["routing"] == FLAT_DEFAULTS
    task = make_tasks([TINY], ["bucb"], [0])[0]
    store = RunStore(tmp_path)
    [result] = run_tasks([task], workers=1, store=store)
    path = store.dir / f"{task_key(task)}.json"
    body = json.loads(path.read_text())
    old = _flat(body["scenario"])
    assert old["routing"]["sensing_iterations"] == 30
    path.write_text(json.dumps({**body, "scenario": old}))
    assert store.load(task) == result
    assert run_tasks([task], workers=1, store=store, on_done=pytest.fail) == [result]
    assert stored_run(tmp_path, task_key(task)) == (TINY, None)
    other = {**old, "routing": {**old["routing"], "sensing_iterations": 400}}
    path.write_text(json.dumps({**body, "scenario": other}))
    with pytest.raises(StoreError, match="was run with another scenario1"):
        store.load(task)
    broken = {**old, "routing": {**old["routing"], "sensing_iterations": 0}}
    path.write_text(json.dumps({**body, "scenario": broken}))
    with pytest.raises(StoreError) as error:
        store.load(task)
    assert "cannot read" in str(error.value) and "\n" not in str(error.value)
