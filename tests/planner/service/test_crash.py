"""A planner killed with SIGKILL and resumed: ``hazfleet run --journal`` against a separate
``hazfleet sim`` process, then ``hazfleet run --resume``, as a field team would.

Every wait is on a condition (the journal, read-only, or the process's exit) with a
generous deadline; nothing asserts a duration.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from hazmodel.scenario import load_scenario
from planner.bus.endpoints import free_local_endpoint
from planner.experiment.headless import run_episode
from planner.mission.journal import JournalError, JournalReader
from tests.processes import stop

ROOT = Path(__file__).resolve().parents[3]
SC1 = ROOT / "missions" / "scenario1.toml"
SPEEDUP = "500"
# the sim's telemetry at 500x would be thousands of datagrams a second per vehicle: capped
SEED = 1


def _hazfleet(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "planner.cli", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


class Sim:
    """``hazfleet sim`` in its own process, with its world's log written on exit."""

    def __init__(self, tmp: Path) -> None:
        self.record = tmp / "world.jsonl"
        self.proc = _hazfleet("sim", str(SC1), "--base-port", "0", "--speedup", SPEEDUP,
                              "--seed", str(SEED), "--record", str(self.record),
                              "--telemetry-hz", "10")
        lines = [self.proc.stdout.readline().strip() for _ in range(5)]
        self.connects = [ln.split("connect=")[1] for ln in lines if "connect=" in ln]
        assert len(self.connects) == 5, lines

    def args(self) -> list[str]:
        return [a for c in self.connects for a in ("--connect", c)]

    def stop(self) -> list[dict]:
        stop(self.proc, grace_s=20)
        if not self.record.exists():
            return []
        return [json.loads(line) for line in self.record.read_text().splitlines()]


def _run(sim: Sim, tmp: Path, out: str, endpoint: str, *extra: str) -> subprocess.Popen:
    return _hazfleet("run", *extra, *sim.args(), "--time-scale", SPEEDUP, "--zenoh-listen",
                     endpoint, "--out", str(tmp / out))


def _journal_rows(path: Path, sql: str, args: tuple = ()) -> list[tuple]:
    """Rows of a query on a read-only snapshot of the journal ([] while it does not exist)."""
    try:
        with JournalReader(path) as reader:
            return list(reader._query(sql, args))
    except JournalError:
        return []


def _wait(what: str, cond, deadline_s: float = 120.0, proc: subprocess.Popen | None = None):
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        got = cond()
        if got:
            return got
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"{what}: the planner exited ({proc.returncode}): "
                                 f"{proc.stderr.read()[-2000:]}")
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def _control(endpoint: str, action: str) -> bool:
    proc = subprocess.run([sys.executable, "-m", "planner.cli", "control", action, "--mission",
                           "scenario1", "--zenoh-connect", endpoint, "--timeout", "3"],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    return proc.returncode == 0


def _finish(proc: subprocess.Popen, what: str) -> None:
    try:
        _out, err = proc.communicate(timeout=240)
    except subprocess.TimeoutExpired:
        proc.kill()
        _out, err = proc.communicate()
        raise AssertionError(f"{what} did not finish: {err[-2000:]}") from None
    assert proc.returncode == 0, f"{what}: exit {proc.returncode}: {err[-2000:]}"


def _kill(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL


def _replay(journal: Path) -> dict:
    proc = subprocess.run([sys.executable, "-m", "planner.cli", "replay", str(journal), "--json"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout)


def _accepted_before(journal: Path) -> list[tuple[int, str, int, float]]:
    """Every reading and report the killed planner had journaled and taken: the machine
    rebuilt from the journal's events (a reading's own events row is committed before the
    machine acts on it; the action that records its acceptance may not be written yet)."""
    from planner.mission.replay import restore

    machine = restore(journal).machine
    out = [(rec.round, "sensing", r.site, r.value) for rec in machine.records
           for r in rec.readings]
    out += [(rec.round, "cleaning", r.site, float(r.hazard_remains)) for rec in machine.records
            for r in rec.reports]
    if machine.round not in [rec.round for rec in machine.records]:
        for flight in machine.flights.current.values():  # the phase it was killed in
            out += [(flight.round, flight.phase, site, value)
                    for site, value in flight.values.items()]
        if machine.phase == "cleaning":  # its sensing is in the round's readings already
            out += [(machine.round, "sensing", r.site, r.value) for r in machine.book.readings]
    return out


def _check_no_double_cleaning(world_log: list[dict]) -> None:
    """The world applied no (round, rover, site) cleaning twice: no cleaning mission ran
    again in a round after the resume."""
    visits = Counter((r["round"], r["sysid"], r["site"]) for r in world_log
                     if r["kind"] == "cleaning")
    assert visits and max(visits.values()) == 1, [k for k, n in visits.items() if n > 1]


@pytest.mark.timeout(400)
def test_killed_between_rounds_the_resumed_mission_is_the_uninterrupted_one(tmp_path):
    """The operator pauses the mission (it holds after round 1); the planner is SIGKILLed
    there; ``hazfleet run --resume`` rebuilds it from the journal, the operator resumes it,
    and the mission ends exactly as an uninterrupted one: the headless engine's termination
    round and routes in every round, no reading or report lost, replay clean."""
    sim = Sim(tmp_path)
    journal = tmp_path / "run" / "journal.sqlite"
    endpoint = free_local_endpoint()
    world_log: list[dict] = []
    try:
        first = _run(sim, tmp_path, "run", endpoint, str(SC1), "--seed", str(SEED))
        _wait("the control queryable", lambda: _control(endpoint, "pause"), proc=first)
        _wait("the pause after a round", lambda: _journal_rows(
            journal, "SELECT seq FROM actions WHERE kind = 'publish' AND body LIKE "
            "'%\"kind\":\"paused\"%'"), proc=first)
        _kill(first)
        endpoint2 = free_local_endpoint()
        second = _run(sim, tmp_path, "run2", endpoint2, "--resume", str(journal))
        _wait("the resumed planner's control", lambda: _control(endpoint2, "resume"),
              proc=second)
        _finish(second, "the resumed planner")
    finally:
        world_log = sim.stop()
    ref = run_episode(load_scenario(SC1), "bucb", SEED)
    summary = json.loads((tmp_path / "run2" / "summary.json").read_text())
    assert summary["finished"] is True
    assert summary["termination_round"] == ref.metrics.termination_round
    assert summary["resumes"] == 1
    for key in ("readings_lost", "reports_lost", "readings_unobserved", "vehicles_lost",
                "vehicles_timed_out", "vehicles_aborted", "upload_failures", "start_failures"):
        assert summary[key] == 0, key
    got = _replay(journal)
    assert got["finished"] is True and got["last_closed_round"] == ref.metrics.termination_round
    want = [(r.sensing_routes, r.cleaning_routes) for r in ref.rounds]
    have = [("|".join(f"{v}:{'-'.join(map(str, s))}" for v, s in r["sensing_routes"].items()),
             "|".join(f"{v}:{'-'.join(map(str, s))}" for v, s in r["cleaning_routes"].items()))
            for r in got["rounds"]]
    assert have == want
    _check_no_double_cleaning(world_log)


@pytest.mark.timeout(400)
@pytest.mark.parametrize("phase,kind", [("sensing", "hazard"), ("cleaning", "cleaning")])
def test_killed_mid_flight_the_resumed_mission_finishes_and_loses_nothing_journaled(
        tmp_path, phase, kind):
    """SIGKILL while round 2's UAVs fly (after a reading) or while its rovers clean (after a
    report): the resumed planner finishes the mission; every reading and report the killed
    planner had journaled is in the final journal's rounds; the world cleaned no site twice
    for one rover and round; ``hazfleet replay`` passes on the final journal."""
    sim = Sim(tmp_path)
    journal = tmp_path / "run" / "journal.sqlite"
    world_log: list[dict] = []
    try:
        first = _run(sim, tmp_path, "run", free_local_endpoint(), str(SC1), "--seed",
                     str(SEED))
        _wait(f"a {phase} reading in round 2", lambda: _journal_rows(
            journal, "SELECT seq FROM events WHERE kind = 'reading' AND round = 2 AND body "
            f"LIKE '%\"kind\":\"{kind}\"%'"), proc=first)
        _kill(first)
        before = _accepted_before(journal)
        assert any(r == 2 and p == phase for r, p, _, _ in before)
        second = _run(sim, tmp_path, "run2", free_local_endpoint(), "--resume", str(journal))
        _finish(second, "the resumed planner")
    finally:
        world_log = sim.stop()
    summary = json.loads((tmp_path / "run2" / "summary.json").read_text())
    assert summary["resumes"] == 1
    assert summary["finished"] is True, summary
    # nothing failed: each vehicle was found holding the mission the journal says it flew
    # (PX4 UAVs and ArduPilot rovers alike), so no flight ended as aborted or failed
    assert summary["vehicles_aborted"] == 0 and summary["start_failures"] == 0, summary
    resumed = _journal_rows(journal, "SELECT body FROM events WHERE kind = 'resumed'")
    assert len(resumed) == 1
    role = "uav" if phase == "sensing" else "ugv"  # the vehicles flying when it was killed
    held = {r["vehicle"]: r["mission_id"] for r in json.loads(resumed[0][0])["reports"]
            if r["vehicle"].startswith(role)}
    uploads = {}
    for (body,) in _journal_rows(journal, "SELECT body FROM events WHERE kind = 'upload_done' "
                                 "AND session = 1 AND round = 2"):
        b = json.loads(body)
        if b["ok"] and b["vehicle"].startswith(role):
            uploads[b["vehicle"]] = b["mission_id"]
    assert held and held == uploads, (held, uploads)
    got = _replay(journal)
    assert got["finished"] is True
    by_round = {r["round"]: r for r in got["rounds"]}
    for round_index, ph, site, value in before:
        rec = by_round[round_index]
        if ph == "sensing":
            assert [site, value] in rec["readings"], (round_index, site)
        else:
            assert site in [s for s, _ in rec["reports"]], (round_index, site)
    _check_no_double_cleaning(world_log)


@pytest.mark.timeout(400)
def test_sigterm_stops_run_cleanly_and_resume_finishes_the_mission(tmp_path):
    """SIGTERM once round 2 flies (a reading of it journaled): ``hazfleet run`` stops within
    the deadline, exits 143, names the round it stopped in (round 2, or a later one if round 2
    closed before the signal landed), writes summary.json (interrupted) and
    rounds.csv for exactly the rounds closed, and keeps a journal that replays to the
    same place; ``--resume`` of it finishes the mission."""
    sim = Sim(tmp_path)
    journal = tmp_path / "run" / "journal.sqlite"
    try:
        first = _run(sim, tmp_path, "run", free_local_endpoint(), str(SC1), "--seed",
                     str(SEED))
        _wait("a reading in round 2", lambda: _journal_rows(
            journal, "SELECT seq FROM events WHERE kind = 'reading' AND round = 2"), proc=first)
        first.send_signal(signal.SIGTERM)
        out, err = first.communicate(timeout=60)
        assert first.returncode == 143, err[-2000:]
        assert "SIGTERM" in err
        where = re.search(r"interrupted in round (\d+), (\w+)", out)
        assert where, out[-2000:]
        stopped, stage = int(where.group(1)), where.group(2)
        assert stopped >= 2  # a reading of round 2 was on disk before the signal
        # in flight (or waiting for the truth) the named round is open; waiting for the
        # world's step, a verdict or the operator, it has closed
        closed = stopped if stage in ("world", "verdict", "paused") else stopped - 1
        summary = json.loads((tmp_path / "run" / "summary.json").read_text())
        assert summary["interrupted"] is True and summary["rounds"] == closed
        assert summary["stopped_in"].startswith(f"round {stopped}, {stage}")
        rows = (tmp_path / "run" / "rounds.csv").read_text().splitlines()
        assert len(rows) == 1 + closed  # the header and one row per closed round
        assert _replay(journal)["last_closed_round"] == closed
        second = _run(sim, tmp_path, "run2", free_local_endpoint(), "--resume", str(journal))
        _finish(second, "the resumed planner")
    finally:
        sim.stop()
    summary = json.loads((tmp_path / "run2" / "summary.json").read_text())
    assert summary["finished"] is True and summary["resumes"] == 1
    assert _replay(journal)["finished"] is True
