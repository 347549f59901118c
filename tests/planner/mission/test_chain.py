"""The journal's evidence: its hash chain and its head beside the file.

Journals of real killed processes (SIGKILL mid-mission), edited with sqlite3, their WAL
truncated or flipped: ``hazfleet replay`` and ``hazfleet run --resume`` name the row or
say how many rows are missing, on one line (exit 1). Old journals (schema 1, from the
baseline) replay as before, with a one-line note.
"""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from planner.cli import main
from planner.mission.chain import head_path, read_head
from planner.mission.journal import Journal, JournalError, JournalEvidenceError, JournalReader
from planner.mission.replay import NO_CHAIN, replay, restore
from tests.planner.mission.test_journal import _journal

ROOT = Path(__file__).resolve().parents[3]
# a journal written before the chain (schema 1), by hazfleet at e2b8d00: ``hazfleet
# rehearse`` of scenario 1 cut to two rounds (``[run] max_rounds = 2``), seed 3, 200x
OLD_JOURNALS = [Path(__file__).with_name("data") / "journal_schema1.sqlite"]

# a headless mission journaled by a process that SIGKILLs itself after its N-th event
# (argv: path, N, then "key" for an HMAC chain, "belief" for run's stop rule); the journal
# is checkpointed at every round's end, as the service does
_KILLED = """
import os, signal, sys, time
from pathlib import Path
from fleet_link.signing import SigningConfig, passphrase_key
from tests.planner.mission.test_journal import TINY
from hazmodel.world_params import world_params
from planner.experiment.headless import InstantFleet
from planner.mission.chain import ChainKey
from planner.mission.data import MissionConfig
from planner.mission.journal import Journal
from planner.mission.machine import MissionRun
from planner.mission.replay import JournaledMission, mission_meta
from sitl_sim.world import HazardWorld

path, stop_at = Path(sys.argv[1]), int(sys.argv[2])
signing = SigningConfig(passphrase_key("PASS"), time.time)  # a key file holding PASS
key = ChainKey(signing.key, signing.fingerprint) if "key" in sys.argv[3:] else None
world = HazardWorld.draw(TINY.sites.count, world_params(TINY), 2)
cfg = MissionConfig(seed=2, world=True,
                    stop_rule="belief" if "belief" in sys.argv[3:] else "external")
journal = Journal.create(path, mission_meta(TINY, world.positions_km, cfg, command="run"),
                         sync="normal", key=key)
machine = MissionRun(TINY, world.positions_km, cfg)
mission = JournaledMission(machine, journal)
count = 0

def step(event, now):
    global count
    actions = mission.step(event, now)
    count += 1
    if any(a.KIND == "round_ends" for a in actions):
        journal.checkpoint()
    if count == stop_at:
        os.kill(os.getpid(), signal.SIGKILL)
    return actions

InstantFleet(machine, world, step=step).run()
"""


def _killed(tmp: Path, after: int, *, key: bool = False, belief: bool = False) -> Path:
    path = tmp / "journal.sqlite"
    flags = (["key"] if key else []) + (["belief"] if belief else [])
    proc = subprocess.run([sys.executable, "-c", _KILLED, str(path), str(after), *flags],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == -9, proc.stderr[-2000:]
    assert path.with_name(path.name + "-wal").exists()  # killed: the WAL is still there
    return path


def _copy(path: Path, dst: Path) -> Path:
    """The journal with its -wal, -shm and -head, copied to ``dst`` (a folder)."""
    dst.mkdir()
    for f in path.parent.iterdir():
        if f.name.startswith(path.name):
            shutil.copy(f, dst / f.name)
    return dst / path.name


def _one(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def _err_line(capsys) -> str:
    return _one(capsys.readouterr().err)


def _resume(journal: Path, *extra: str) -> subprocess.CompletedProcess:
    """``hazfleet run --resume`` (it refuses or not before it opens a link)."""
    return subprocess.run([sys.executable, "-m", "planner.cli", "run", "--resume", str(journal),
                           "--connect", "udpout:127.0.0.1:9", "--discovery-timeout", "1",
                           "--zenoh-listen", "tcp/127.0.0.1:0", *extra], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)


def test_every_row_is_chained_and_the_head_is_the_last_one(tmp_path, capsys):
    """A new journal is schema 2: every sessions, events and actions row carries a chain
    value (64 hex digits, all different); the head file names the last row written; replay
    checks them and says so."""
    path, _ = _journal(tmp_path / "j.sqlite")
    with JournalReader(path) as reader:
        assert reader.chained and reader.meta["chain"] == {"algorithm": "sha256"}
        rows = [r.chain for r in reader.session_rows()] + \
            [r.chain for r in reader.events()] + [r.chain for r in reader.actions()]
        last = reader.last_chain_row()
        sessions, events, actions = reader.last_seqs()
    assert all(len(c) == 64 for c in rows) and len(set(rows)) == len(rows)
    head, problem = read_head(path)
    assert problem == "" and head is not None
    assert (head.sessions, head.events, head.actions, head.chain) == (sessions, events,
                                                                      actions, last)
    assert main(["replay", str(path)]) == 0
    out = capsys.readouterr().out
    assert f"chain verified (sha256, {len(rows)} rows; head at event {events})" in out


def test_a_killed_sessions_last_event_altered_is_named_by_replay_and_refused_by_resume(
        tmp_path, capsys):
    """Killed after its 40th event, the journal replays (exit 0). Its last event, which has
    no actions yet, edited with sqlite3 (a reading's value, or its time): replay exits 1
    naming events row 40; ``run --resume`` refuses it (exit 1), one line each."""
    path = _killed(tmp_path / "k", 40)
    assert main(["replay", str(path)]) == 0
    capsys.readouterr()
    for i, edit in enumerate(("UPDATE events SET t = t + 1 WHERE seq = 40",
                              "UPDATE events SET body = replace(body, '1', '2') "
                              "WHERE seq = 40")):
        copy = _copy(path, tmp_path / f"edit{i}")
        with sqlite3.connect(copy) as db:
            assert db.execute("SELECT count(*) FROM actions WHERE event_seq = 40").fetchone() \
                == (0,)
            db.execute(edit)
            assert db.total_changes == 1
        assert main(["replay", str(copy)]) == 1
        assert "events row 40 breaks the hash chain" in _err_line(capsys)
        proc = _resume(copy)
        assert proc.returncode == 1, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and "events row 40 breaks the hash chain" in lines[0], lines


@pytest.mark.parametrize("damage", ["truncate", "flip"])
def test_a_damaged_wal_is_a_lost_tail_with_its_count(tmp_path, capsys, damage):
    """A killed session's WAL cut in half or with one byte flipped in its middle: SQLite
    drops every commit from there on without a word. Replay exits 1 saying where the
    journal ends, where its head was, and how many events are missing (exactly those the
    undamaged copy has more); ``--resume`` refuses it unless ``--accept-lost-tail``."""
    path = _killed(tmp_path / "k", 60)
    whole = replay(_copy(path, tmp_path / "whole")).events
    assert whole == 60
    _damage_wal(path, damage)
    assert main(["replay", str(path)]) == 1
    line = _err_line(capsys)
    with JournalReader(path) as reader:
        left = reader.last_seqs()[1]
    assert 0 < left < 60
    assert f"the journal ends at event {left}, its head was recorded at event 60" in line
    assert f"{60 - left} events and " in line
    proc = _resume(path)
    assert proc.returncode == 1 and "--accept-lost-tail" in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    # accepted: restored from what is left, saying what was lost
    restored = restore(path, accept_lost_tail=True)
    assert restored.evidence.lost_tail and f"{60 - left} events" in restored.evidence.error
    journal = Journal.append_to(path, argv="run --resume --accept-lost-tail")
    journal.record_event(1e9, "timer", restored.machine.round, {})
    journal.close()
    result = replay(path)
    assert result.evidence.error == "" and result.events == left + 1  # the head moved on


def _damage_wal(path: Path, damage: str) -> None:
    """Cut the journal's WAL in the middle of its current frames, or flip a byte there."""
    wal = path.with_name(path.name + "-wal")
    data = bytearray(wal.read_bytes())
    start, end = _current_frames(data)
    assert end - start > 2 * 4096  # the commits since the last round's checkpoint
    middle = start + (end - start) // 2
    if damage == "truncate":
        data = data[:middle]
    else:
        data[middle] ^= 0xFF
    wal.write_bytes(bytes(data))


def test_run_resume_accept_lost_tail_says_what_is_lost_and_goes_on(tmp_path):
    """``hazfleet run --resume`` of a journal whose WAL was cut (a run's, stop rule
    ``belief``): refused in one line naming --accept-lost-tail (exit 1); with it, the first
    line says how many events are gone and that it goes on, its session is journaled (the
    argv has the flag) and moves the head on, so the journal then replays clean. (No fleet
    answers here: the resumed run then stops at discovery, exit 1.)"""
    path = _killed(tmp_path / "k", 60, belief=True)
    _damage_wal(path, "truncate")
    with JournalReader(path) as reader:
        left = reader.last_seqs()[1]
    refused = _resume(path)
    assert refused.returncode == 1
    assert "--accept-lost-tail" in _one(refused.stderr)
    proc = _resume(path, "--accept-lost-tail")
    assert proc.returncode == 1, proc.stderr
    first = proc.stderr.splitlines()[0]
    assert f"the journal ends at event {left}, its head was recorded at event 60" in first
    assert f"{60 - left} events and " in first
    assert first.endswith("missing; going on without them (--accept-lost-tail)")
    assert "Traceback" not in proc.stderr
    with JournalReader(path) as reader:
        last = reader.session_rows()[-1]
    assert last.kind == "resume" and "--accept-lost-tail" in last.argv
    result = replay(path)
    assert result.evidence.checked and result.evidence.error == ""
    assert result.evidence.head is not None and result.evidence.head.sessions == last.id


def _current_frames(wal: bytes) -> tuple[int, int]:
    """Where the WAL's current frames lie (after a checkpoint SQLite writes the WAL again
    from its start, with new salts, so older frames may follow the current ones)."""
    page_size = int.from_bytes(wal[8:12], "big")
    salts = wal[16:24]
    start = pos = 32
    while pos + 24 + page_size <= len(wal) and wal[pos + 8:pos + 16] == salts:
        pos += 24 + page_size
    return start, pos


def test_an_edit_rechained_without_the_key_is_found_and_the_key_is_checked(tmp_path, capsys):
    """An HMAC chain (a mission started with a signing key): a reading edited and every
    chain value after it recomputed with SHA-256 (all a forger without the key can do)
    is found with the key (exit 1); without the key replay checks the rest and notes it
    could not check the chain (exit 0); a wrong key is refused (exit 2)."""
    path = _killed(tmp_path / "k", 50, key=True)
    key_file = tmp_path / "fleet.key"
    key_file.write_text("PASS\n")
    assert main(["replay", str(path), "--signing-key", str(key_file)]) == 0
    out = capsys.readouterr().out
    assert "chain verified (hmac-sha256" in out
    assert main(["replay", str(_copy(path, tmp_path / "c"))]) == 0  # no key: the rest checked
    captured = capsys.readouterr()
    assert "chain not checked" in captured.out
    assert "pass --signing-key to check it" in _one(captured.err)
    with sqlite3.connect(path) as db:
        (seq,) = db.execute("SELECT seq FROM events WHERE kind = 'reading' ORDER BY seq DESC "
                            "LIMIT 1").fetchone()
        db.execute("UPDATE events SET body = replace(body, '\"value\":', '\"value\":1') "
                   "WHERE seq = ?", (seq,))
        _rechain_sha256(db)
    assert main(["replay", str(path), "--signing-key", str(key_file)]) == 1
    assert "sessions row 1 breaks the hash chain" in _err_line(capsys)
    wrong = tmp_path / "wrong.key"
    wrong.write_text("OTHER\n")
    assert main(["replay", str(path), "--signing-key", str(wrong)]) == 2
    assert "fingerprint" in _err_line(capsys)


def _rechain_sha256(db: sqlite3.Connection) -> None:
    """What a forger without the key can do: recompute every chain value with SHA-256."""
    from planner.mission.chain import Chainer

    meta = dict(db.execute("SELECT key, value FROM meta"))
    chainer = Chainer({"algorithm": "sha256"}, None)
    prev = chainer.genesis(meta)
    for sid, kind, started, first, argv in db.execute(
            "SELECT id, kind, started_at, first_event, argv FROM sessions ORDER BY id").fetchall():
        prev = chainer.link(prev, "sessions", (sid, kind, started, first, argv))
        db.execute("UPDATE sessions SET chain = ? WHERE id = ?", (prev.hex(), sid))
        for ev in db.execute("SELECT seq, session, t, kind, round, body FROM events "
                             "WHERE session = ? ORDER BY seq", (sid,)).fetchall():
            prev = chainer.link(prev, "events", ev)
            db.execute("UPDATE events SET chain = ? WHERE seq = ?", (prev.hex(), ev[0]))
            for act in db.execute("SELECT seq, event_seq, idx, kind, round, body FROM actions "
                                  "WHERE event_seq = ? ORDER BY idx", (ev[0],)).fetchall():
                prev = chainer.link(prev, "actions", act)
                db.execute("UPDATE actions SET chain = ? WHERE seq = ?", (prev.hex(), act[0]))


def test_a_rechained_sha256_journal_differs_from_its_head(tmp_path, capsys):
    """A SHA-256 chain can be recomputed by anyone; the head beside the file cannot be
    matched unless it is rewritten too: a row edited (the command line a session
    recorded) and every row re-chained is reported as not the recorded head (exit 1).
    Without the head file (a copy), the same edit passes, and replay notes that it cannot
    tell a lost tail."""
    path = _killed(tmp_path / "k", 45)
    with sqlite3.connect(path) as db:
        db.execute("UPDATE sessions SET argv = 'run --forged' WHERE id = 1")
        _rechain_sha256(db)
    assert main(["replay", str(path)]) == 1
    assert "is not the head" in _err_line(capsys)
    head_path(path).unlink()
    assert main(["replay", str(path)]) == 0
    assert "no head file" in _err_line(capsys)


def test_a_removed_row_is_named(tmp_path, capsys):
    """An events row and an actions row deleted in the middle: replay names the gap."""
    path, _ = _journal(tmp_path / "j.sqlite")
    copy = tmp_path / "c.sqlite"
    shutil.copy(path, copy)
    with sqlite3.connect(copy) as db:
        db.execute("DELETE FROM actions WHERE seq = 40")
    assert main(["replay", str(copy)]) == 1
    assert "actions row 40 missing" in _err_line(capsys)
    with sqlite3.connect(path) as db:
        db.execute("DELETE FROM actions WHERE event_seq = 12")
        db.execute("DELETE FROM events WHERE seq = 12")
    assert main(["replay", str(path)]) == 1
    assert "events row 12 missing" in _err_line(capsys)


@pytest.mark.parametrize("old", OLD_JOURNALS, ids=["scenario1_two_rounds"])
def test_an_old_journal_replays_as_before_with_a_one_line_note(tmp_path, capsys, old):
    """A journal of before the chain (schema 1, no chain, copied first): replay exits 0 with the
    same line as before, and one note on stderr that they carry no hash chain."""
    copy = tmp_path / "old.sqlite"
    shutil.copy(old, copy)
    os.chmod(copy, 0o644)
    assert main(["replay", str(copy)]) == 0
    captured = capsys.readouterr()
    assert "replayed identically" in captured.out and "chain" not in captured.out
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "no hash chain" in lines[0], lines
    assert not head_path(copy).exists()


@pytest.mark.parametrize("old", OLD_JOURNALS, ids=["scenario1_two_rounds"])
def test_an_old_journal_resumes_and_stays_without_a_chain(tmp_path, old):
    """A journal of before the chain (schema 1, copied first) is restored with the note, appended to as
    before (its new rows carry no chain, no head file is made) and still replays."""
    copy = tmp_path / "old.sqlite"
    shutil.copy(old, copy)
    os.chmod(copy, 0o644)
    before = replay(copy)
    assert before.ok
    restored = restore(copy)
    assert restored.evidence.note == NO_CHAIN and not restored.evidence.chained
    assert restored.machine.state_summary() == before.machine.state_summary()
    journal = Journal.append_to(copy, argv="run --resume")
    seq = journal.record_event(1e9, "timer", restored.machine.round, {})
    journal.close()
    assert seq == before.events + 1
    with JournalReader(copy) as reader:
        assert reader.version == 1 and not reader.chained
        assert [s[1] for s in reader.sessions()][-1] == "resume"
    after = replay(copy)
    assert after.ok and after.events == before.events + 1
    assert after.evidence.note == NO_CHAIN and not head_path(copy).exists()


def _check_text(path: Path) -> str:
    try:
        with sqlite3.connect(f"file:{path}?mode=ro", uri=True) as db:
            return "\n".join(r[0] for r in db.execute("PRAGMA quick_check"))
    except sqlite3.DatabaseError as error:
        return f"raises {error}"


def test_sqlites_check_text_is_one_line(tmp_path, capsys):
    """A b-tree page's header damaged (its cell content offset): SQLite's quick check
    reports it in several lines (``*** in database main ***``, the page, the pages never
    used); replay (exit 2) and --resume (exit 2) give one line that holds them."""
    path, _ = _journal(tmp_path / "j.sqlite")
    with sqlite3.connect(path) as db:
        (page_size,) = db.execute("PRAGMA page_size").fetchone()
        (pages,) = db.execute("PRAGMA page_count").fetchone()
    whole = path.read_bytes()
    for page in range(1, pages):
        data = bytearray(whole)
        data[page * page_size + 5] ^= 0x55
        path.write_bytes(bytes(data))
        text = _check_text(path)
        if text.count("\n") >= 2 and not text.startswith("raises"):
            break
    else:
        pytest.fail("no page gave a check text of several lines")
    assert main(["replay", str(path)]) == 2
    line = _err_line(capsys)
    assert "corrupt journal (*** in database main ***; Page" in line
    assert "is never used" in line
    proc = _resume(path)
    assert proc.returncode == 2, proc.stderr
    assert "*** in database main ***; Page" in _one(proc.stderr)


def test_a_journal_without_events_is_replaced_and_one_with_events_is_not(tmp_path):
    """A run that stopped before its fleet was found leaves a journal without events (if it
    was killed; otherwise it removes it): a new journal replaces it. One with events stays."""
    path = tmp_path / "j.sqlite"
    Journal.create(path, {"command": "run"}).close()
    journal = Journal.create(path, {"command": "run", "n": 2})
    journal.record_event(1.0, "timer", 0, {})
    journal.close()
    with JournalReader(path) as reader:
        assert reader.meta["n"] == 2
    with pytest.raises(JournalError, match="already there"):
        Journal.create(path, {"command": "run"})
    unused = Journal.create(tmp_path / "u.sqlite", {"command": "run"})
    assert unused.discard_if_unused()
    assert not any(tmp_path.glob("u.sqlite*"))


def test_a_journal_whose_head_belongs_to_another_is_refused(tmp_path):
    """The head file of another journal next to this one: refused as evidence (exit 1)."""
    a, _ = _journal(tmp_path / "a.sqlite", seed=2)
    b, _ = _journal(tmp_path / "b.sqlite", seed=3)
    shutil.copy(head_path(a), head_path(b))
    with pytest.raises(JournalEvidenceError, match="head of another journal"):
        restore(b)


def test_the_chain_covers_any_kind_of_row(tmp_path):
    """Rows of kinds the machine does not know (a later version's events) are chained as
    any others: an edit of one is found."""
    path = tmp_path / "j.sqlite"
    journal = Journal.create(path, {"command": "test"})
    for i in range(3):
        seq = journal.record_event(float(i), "fence_uploaded", 0, {"vehicle": "uav1", "n": i})
        journal.record_actions(seq, [("rally_sent", 0, {"points": [i, i + 1]})])
    journal.close()
    with JournalReader(path) as reader:
        rows = (reader.meta_texts, reader.session_rows(), list(reader.events()),
                list(reader.actions()))
    from planner.mission.chain import Chainer, verify

    chainer = Chainer({"algorithm": "sha256"}, None)
    head, _ = read_head(path)
    assert verify(*rows, chainer, head, "head").error == ""
    with sqlite3.connect(path) as db:
        db.execute("UPDATE actions SET body = ? WHERE seq = 2",
                   (json.dumps({"points": [9, 9]}, separators=(",", ":")),))
    with JournalReader(path) as reader:
        rows = (reader.meta_texts, reader.session_rows(), list(reader.events()),
                list(reader.actions()))
    assert "actions row 2 breaks the hash chain" in verify(*rows, chainer, head, "head").error


def test_the_head_file_keeps_the_newest_complete_record(tmp_path):
    """Records go to two slots in turn: the newest complete one is read; a torn slot (a
    write cut short) falls back to the other; a file of garbage is unreadable, said."""
    from planner.mission.chain import Head, HeadWriter

    path = tmp_path / "j.sqlite"
    writer = HeadWriter(head_path(path))
    heads = [Head(n, "0" * 64, 1, n, 0, "events", n, f"{n:064x}") for n in (1, 2, 3)]
    for head in heads:
        writer.write(head)
    writer.close()
    assert read_head(path) == (heads[2], "")
    data = bytearray(head_path(path).read_bytes())
    assert len(data) == 1024
    data[512 + 40] ^= 1  # record 3 is in slot 1
    head_path(path).write_bytes(bytes(data))
    assert read_head(path) == (heads[1], "")
    head_path(path).write_bytes(b"garbage " * 128)
    head, problem = read_head(path)
    assert head is None and "unreadable" in problem


def test_a_journal_being_written_is_never_taken_for_a_lost_tail(tmp_path):
    """Replays while another thread commits events to the same journal: the head is read
    before the snapshot, so no snapshot is ever older than the head it is checked with."""
    import threading

    path, _ = _journal(tmp_path / "j.sqlite")
    journal = Journal.append_to(path, argv="run --resume")
    done = threading.Event()

    def write() -> None:
        i = 0
        while not done.is_set():
            journal.record_event(1e9 + i, "timer", 9, {})
            i += 1

    writer = threading.Thread(target=write)
    writer.start()
    try:
        seen = set()
        for _ in range(15):
            result = replay(path)
            assert result.evidence.error == "" and result.evidence.checked
            seen.add(result.events)
        assert len(seen) > 1  # the writer went on meanwhile
    finally:
        done.set()
        writer.join()
        journal.close()


def test_one_writer_per_journal(tmp_path):
    """While a journal is open for writing (a running ``run``, even one still finding its
    fleet), a second writer is refused and the journal is not taken for an unused one; a
    killed writer's lock goes with it (the kill test's journal resumes)."""
    from planner.mission.journal import unused_journal

    path = tmp_path / "j.sqlite"
    first = Journal.create(path, {"command": "run"})
    try:
        assert not unused_journal(path)
        with pytest.raises(JournalError, match="another process is writing this journal"):
            Journal.append_to(path)
        with pytest.raises(JournalError, match="already there"):
            Journal.create(path, {"command": "run"})
    finally:
        first.close()
    assert unused_journal(path)
    killed = _killed(tmp_path / "k", 10)
    Journal.append_to(killed).close()
