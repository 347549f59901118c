"""A learning strategy's estimates of the world in the mission's record and its journal:
each round's journaled (``world_estimates``, chained like every row), the same after a
replay and a restore (a resume), and nothing of them for a strategy that learns none."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

from hazmodel.world_params import world_params
from planner.cli import main
from planner.experiment.headless import InstantFleet
from planner.mission.data import MissionConfig, WorldEstimated
from planner.mission.journal import Journal
from planner.mission.machine import MissionRun
from planner.mission.records import ACTIONS, from_record, to_record
from planner.mission.replay import JournaledMission, mission_meta, replay, restore, rounds_summary
from sitl_sim.world import HazardWorld
from tests.planner.estimating import NAME, TINY, expected, register
from tests.planner.mission.test_journal import _journal


def _estimating_journal(path: Path, seed: int = 2, stop_after: int | None = None):
    """A headless mission of the estimating strategy, journaled; with ``stop_after``, the
    planner stops (the journal closed) once that round has closed."""
    world = HazardWorld.draw(TINY.sites.count, world_params(TINY), seed)
    cfg = MissionConfig(strategy=NAME, seed=seed, world=True, stop_rule="external")
    journal = Journal.create(path, mission_meta(TINY, world.positions_km, cfg, command="test"),
                             sync="normal")
    machine = MissionRun(TINY, world.positions_km, cfg)
    mission = JournaledMission(machine, journal)

    class Stopped(Exception):
        pass

    def step(event, now):
        if stop_after is not None and len(machine.records) >= stop_after:
            raise Stopped
        return mission.step(event, now)

    try:
        InstantFleet(machine, world, step=step).run()
    except Stopped:
        pass
    journal.close()
    return machine


def _actions(path: Path) -> list[tuple[str, int, dict]]:
    with sqlite3.connect(path) as db:
        return [(k, r, json.loads(b)) for k, r, b in
                db.execute("SELECT kind, round, body FROM actions ORDER BY seq")]


def test_each_round_s_estimates_are_journaled_and_replay_gives_them_again(tmp_path,
                                                                          monkeypatch, capsys):
    register(monkeypatch)
    path = tmp_path / "journal.sqlite"
    machine = _estimating_journal(path)
    rounds = [rec.round for rec in machine.records]
    assert len(rounds) >= 2
    assert [rec.estimates for rec in machine.records] == [expected(t, TINY) for t in rounds]

    rows = [(r, b) for k, r, b in _actions(path) if k == WorldEstimated.KIND]
    assert rows == [(t, {"round": t, "estimates": expected(t, TINY).as_dict()})
                    for t in rounds]
    closed = [b["fields"] for k, _, b in _actions(path)
              if k == "publish" and b["topic"] == "round" and b["fields"]["phase"] == "closed"]
    assert [c.get("estimates") for c in closed] == [expected(t, TINY).as_dict() for t in rounds]

    result = replay(path)
    assert result.ok and result.divergence is None
    assert result.evidence.checked and not result.evidence.error  # the chain holds
    assert [rec.estimates for rec in result.machine.records] == \
        [rec.estimates for rec in machine.records]
    summary = rounds_summary(result.machine)["rounds"]
    assert [r["estimates"] for r in summary] == [expected(t, TINY).as_dict() for t in rounds]

    assert main(["replay", str(path), "--json"]) == 0
    body = json.loads(capsys.readouterr().out)
    assert body["ok"] and [r["estimates"] for r in body["rounds"]] == \
        [expected(t, TINY).as_dict() for t in rounds]


def test_a_restored_mission_has_the_estimates_of_the_rounds_it_had_closed(tmp_path,
                                                                         monkeypatch):
    register(monkeypatch)
    path = tmp_path / "journal.sqlite"
    stopped = _estimating_journal(path, stop_after=2)
    assert [rec.round for rec in stopped.records] == [1, 2]
    restored = restore(path)
    assert [rec.estimates for rec in restored.machine.records] == \
        [expected(1, TINY), expected(2, TINY)]
    assert not restored.evidence.error


def test_a_strategy_that_learns_nothing_journals_nothing_of_estimates(tmp_path):
    path, machine = _journal(tmp_path / "journal.sqlite")  # bucb
    assert all(rec.estimates is None for rec in machine.records)
    actions = _actions(path)
    assert actions and all(k != WorldEstimated.KIND for k, _, _ in actions)
    assert all("estimates" not in b.get("fields", {}) for k, _, b in actions if k == "publish")
    assert all("estimates" not in r for r in rounds_summary(replay(path).machine)["rounds"])


def test_the_estimates_action_survives_its_record():
    action = WorldEstimated.of(expected(3, TINY))
    kind, body = to_record(action)
    assert kind == "world_estimates" and ACTIONS[kind] is WorldEstimated
    again = from_record(kind, json.loads(json.dumps(body)), table=ACTIONS)
    assert again == action and again.world() == expected(3, TINY)
