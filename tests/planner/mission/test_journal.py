"""The journal file and ``hazfleet replay``: what is written, what is read, what is refused."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import pytest

from hazmodel.scenario import load_scenario
from hazmodel.world_params import world_params
from planner.cli import main
from planner.experiment.headless import InstantFleet
from planner.mission.data import MissionConfig
from planner.mission.journal import SCHEMA_VERSION, Journal, JournalError, JournalReader
from planner.mission.machine import MissionRun
from planner.mission.replay import JournaledMission, mission_meta
from sitl_sim.world import HazardWorld

ROOT = Path(__file__).resolve().parents[3]
TINY = load_scenario(ROOT / "missions" / "scenario1.toml").with_overrides(
    sites={"count": 8}, fleet={"uavs": 1, "ugvs": 1},
    routing={"sensing": {"iterations": 60}, "cleaning": {"iterations": 20}},
    run={"max_rounds": 5})


def _journal(path: Path, seed: int = 2) -> tuple[Path, MissionRun]:
    world = HazardWorld.draw(TINY.sites.count, world_params(TINY), seed)
    cfg = MissionConfig(seed=seed, world=True, stop_rule="external")
    journal = Journal.create(path, mission_meta(TINY, world.positions_km, cfg, command="test"),
                             sync="normal")
    machine = MissionRun(TINY, world.positions_km, cfg)
    InstantFleet(machine, world, step=JournaledMission(machine, journal).step).run()
    journal.close()
    return path, machine


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def test_a_journal_holds_every_event_and_action_and_replays(tmp_path, capsys):
    """A headless mission's journal: schema version and mission in meta, one session, events
    numbered from 1, every action linked to the event that caused it; ``hazfleet replay``
    exits 0 and its JSON has the rounds the machine closed."""
    path, machine = _journal(tmp_path / "j.sqlite")
    with JournalReader(path) as reader:
        assert reader.meta["schema_version"] == SCHEMA_VERSION
        assert reader.meta["command"] == "test"
        assert reader.meta["config"]["seed"] == 2
        assert [s[1] for s in reader.sessions()] == ["start"]
        events = list(reader.events())
        actions = list(reader.actions())
    assert [e.seq for e in events] == list(range(1, len(events) + 1))
    assert events[0].kind == "fleet_found"
    assert {a.event_seq for a in actions} <= {e.seq for e in events}
    assert actions[-1].kind == "mission_ended"
    assert main(["replay", str(path)]) == 0
    assert "replayed identically" in capsys.readouterr().out
    assert main(["replay", str(path), "--json"]) == 0
    body = json.loads(capsys.readouterr().out)
    assert set(body) >= {"rounds", "last_closed_round", "finished"}
    assert body["last_closed_round"] == machine.records[-1].round
    assert body["finished"] == machine.ended.finished
    first = body["rounds"][0]
    assert set(first) >= {"round", "readings", "reports", "remaining_belief", "sensing_routes",
                          "cleaning_routes"}
    assert first["readings"] == [[r.site, r.value] for r in machine.records[0].readings]


def test_a_changed_reading_is_a_divergence_naming_its_row(tmp_path, capsys):
    """One reading's value edited in the file: replay exits 1 and names the events row of
    that reading (the first action it changes is the reading's acceptance)."""
    path, _ = _journal(tmp_path / "j.sqlite")
    with sqlite3.connect(path) as db:
        seq, body = db.execute("SELECT seq, body FROM events WHERE kind = 'reading' "
                               "ORDER BY seq LIMIT 1 OFFSET 2").fetchone()
        b = json.loads(body)
        b["value"] += 1.0
        db.execute("UPDATE events SET body = ? WHERE seq = ?", (json.dumps(b), seq))
    assert main(["replay", str(path)]) == 1
    line = _one_line(capsys.readouterr().err)
    assert f"events row {seq}," in line and "reading_accepted" in line


@pytest.mark.parametrize("make,what", [
    (lambda p: p.write_text("round,site\n1,2\n"), "not a hazfleet journal"),
    (lambda p: sqlite3.connect(p).execute("CREATE TABLE t(x)").connection.commit(),
     "not a hazfleet journal"),
    (lambda p: None, "no such file"),
])
def test_replay_refuses_what_is_not_a_journal_in_one_line(tmp_path, capsys, make, what):
    """A text file, a foreign SQLite database, a missing file: exit 2, one line."""
    path = tmp_path / "x.sqlite"
    make(path)
    assert main(["replay", str(path)]) == 2
    assert what in _one_line(capsys.readouterr().err)


def test_replay_refuses_a_truncated_journal(tmp_path, capsys):
    """A journal cut short (a copy stopped half way): exit 2, one line, no traceback."""
    path, _ = _journal(tmp_path / "j.sqlite")
    data = path.read_bytes()
    cut = tmp_path / "cut.sqlite"
    cut.write_bytes(data[: len(data) // 2])
    assert main(["replay", str(cut)]) == 2
    assert "corrupt or truncated" in _one_line(capsys.readouterr().err)


def test_a_reader_sees_one_snapshot_while_the_mission_writes(tmp_path):
    """A reader opened on a journal being written sees the events committed when it opened,
    all of them and no more, and writes nothing."""
    path = tmp_path / "j.sqlite"
    journal = Journal.create(path, {"command": "test"}, sync="normal")
    for i in range(5):
        journal.record_event(float(i), "timer", 0, {})
    reader = JournalReader(path)
    first = [e.seq for e in reader.events()]
    for i in range(5, 9):
        journal.record_event(float(i), "timer", 0, {})
    assert [e.seq for e in reader.events()] == first == [1, 2, 3, 4, 5]
    reader.close()
    with JournalReader(path) as again:
        assert len(list(again.events())) == 9
    journal.close()


def test_a_journal_is_never_overwritten_and_a_resume_appends_a_session(tmp_path):
    """Creating a journal where one exists is refused; append_to adds a 'resume' session
    whose events follow the recorded ones, which stay as they were."""
    path, _ = _journal(tmp_path / "j.sqlite")
    with pytest.raises(JournalError, match="already there"):
        Journal.create(path, {})
    with JournalReader(path) as reader:
        before = list(reader.events())
    journal = Journal.append_to(path, argv="run --resume")
    seq = journal.record_event(1.0, "timer", 9, {})
    journal.close()
    with JournalReader(path) as reader:
        after = list(reader.events())
        sessions = reader.sessions()
    assert after[:-1] == before and seq == before[-1].seq + 1
    assert [(s[0], s[1], s[3]) for s in sessions] == [(1, "start", 1),
                                                      (2, "resume", before[-1].seq + 1)]


def test_an_event_body_that_breaks_the_machine_is_a_divergence_not_a_traceback(tmp_path, capsys):
    """An event edited into nonsense that still parses (a site id that is text): replay
    exits 1 naming its row, in one line."""
    path, _ = _journal(tmp_path / "j.sqlite")
    with sqlite3.connect(path) as db:
        seq, body = db.execute("SELECT seq, body FROM events WHERE kind = 'upload_done' "
                               "ORDER BY seq LIMIT 1").fetchone()
        b = json.loads(body)
        b["site_seqs"] = [["x", "y"]]
        db.execute("UPDATE events SET body = ? WHERE seq = ?", (json.dumps(b), seq))
    assert main(["replay", str(path)]) == 1
    assert f"events row {seq}," in _one_line(capsys.readouterr().err)
