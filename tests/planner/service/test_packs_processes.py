"""Packs and the preflight check with the planner and the simulator in separate processes,
as a field team runs them: ``hazfleet run`` refuses a fleet with a vehicle without a 3D
fix or on a low pack (the table, exit 1, nothing uploaded); a planner killed with SIGKILL
while a pack is being swapped resumes (``--resume``) with the packs where they were, and
the swapped vehicle rejoins.

Every wait is on a condition (the journal read-only, a process's exit) with a generous
deadline; every process is stopped (tests/processes.py).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from planner.bus.endpoints import free_local_endpoint
from planner.mission.replay import restore
from tests.planner.service.packs_journal import check_uploads_within_packs, in_order
from tests.planner.service.test_crash import _finish, _journal_rows, _kill, _replay, _wait
from tests.processes import stop

ROOT = Path(__file__).resolve().parents[3]
SPEEDUP = "500"
PACKS_TOML = """name = "packs1"
[sites]
count = 20
[fleet]
uavs = 2
ugvs = 2
uav_endurance_min = 4
battery_swap_min = 3
"""


def _hazfleet(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "planner.cli", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _sim(scenario: Path, *faults: str) -> tuple[subprocess.Popen, list[str]]:
    proc = _hazfleet("sim", str(scenario), "--base-port", "0", "--speedup", SPEEDUP,
                     "--telemetry-hz", "10", *(a for f in faults for a in ("--fault", f)))
    lines = [proc.stdout.readline().strip() for _ in range(5)]
    connects = [a for ln in lines if "connect=" in ln
                for a in ("--connect", ln.split("connect=")[1])]
    assert len(connects) == 10, lines
    return proc, connects


def test_run_refuses_a_fleet_not_ready_with_the_table_and_uploads_nothing(tmp_path):
    """uav1 has no 3D fix, ugv2 starts on a 40 % pack: the table names both, exit 1, and
    the journal holds the check and no upload, arm or start."""
    sc1 = str(ROOT / "missions" / "scenario1.toml")
    sim, connects = _sim(ROOT / "missions" / "scenario1.toml", "1:no-gps-fix", "4:pack=40")
    try:
        alone = subprocess.run([sys.executable, "-m", "planner.cli", "preflight", sc1,
                                *connects], cwd=ROOT, capture_output=True, text=True,
                               timeout=180)
        run = subprocess.run([sys.executable, "-m", "planner.cli", "run", sc1, *connects,
                              "--time-scale", SPEEDUP, "--zenoh-listen", free_local_endpoint(),
                              "--out", str(tmp_path / "out")],
                             cwd=ROOT, capture_output=True, text=True, timeout=180)
    finally:
        stop(sim, grace_s=20)
    assert alone.returncode == 1, alone.stderr[-2000:]
    assert alone.stdout.splitlines()[0].split() == ["vehicle", "heartbeat", "armable", "gps",
                                                    "battery", "home", "fence"]
    assert "uav1     ok         pre-arm check fails  fix type 1" in alone.stdout
    assert alone.stdout.strip().endswith("preflight: FAILED")
    assert run.returncode == 1, run.stderr[-2000:]
    table = [ln.split() for ln in run.stdout.splitlines() if ln.startswith(("uav", "ugv"))]
    rows = {r[0]: " ".join(r[1:]) for r in table}
    assert rows["uav1"].startswith("ok pre-arm check fails fix type 1 ok ok"), run.stdout
    assert rows["ugv2"].startswith("ok ok ok 40 % ok"), run.stdout
    assert rows["uav2"].split() == ["ok"] * 5 + ["-"]
    assert "preflight: FAILED: nothing flown" in run.stdout
    assert run.stderr.strip().splitlines()[-1] == \
        "hazfleet: preflight failed: uav1, ugv2 (nothing flown)"
    kinds = [k for _w, k, _b, _s in in_order(tmp_path / "out" / "journal.sqlite")]
    assert kinds.count("check_preflight") == 4 and "preflight_table" in kinds
    assert not {"upload", "arm", "start", "upload_fence"} & set(kinds)


def test_killed_while_a_pack_is_swapped_the_resumed_mission_carries_on(tmp_path):
    """SIGKILL the planner once a swap was asked and its fresh pack is not yet reported;
    ``--resume``: the restored machine still waits for that swap, the vehicle rejoins
    when its fresh pack is reported, every sortie fits its pack, the mission ends and the
    journal replays."""
    scenario = tmp_path / "packs1.toml"
    scenario.write_text(PACKS_TOML)
    sim, connects = _sim(scenario)
    journal = tmp_path / "run" / "journal.sqlite"
    try:
        first = _hazfleet("run", str(scenario), *connects, "--time-scale", SPEEDUP,
                          "--zenoh-listen", free_local_endpoint(), "--out", str(tmp_path / "run"),
                          "--seed", "2")

        def swapping() -> bool:
            rows = _journal_rows(journal, "SELECT e.seq, a.kind, a.body, e.kind, e.body FROM "
                                 "events e LEFT JOIN actions a ON a.event_seq = e.seq "
                                 "ORDER BY e.seq, a.idx")
            asked: set[str] = set()
            for _seq, akind, abody, ekind, ebody in rows:
                if ekind == "battery" and json.loads(ebody)["pct"] == 100:
                    asked.discard(json.loads(ebody)["vehicle"])
                if akind == "swap_pack":
                    asked.add(json.loads(abody)["vehicle"])
            return bool(asked)

        _wait("a swap under way", swapping, 180.0, first)
        _kill(first)
        machine = restore(journal).machine
        waiting = set(machine.packs.swapping)
        assert waiting and machine.ended is None
        second = _hazfleet("run", "--resume", str(journal), *connects, "--time-scale",
                           SPEEDUP, "--zenoh-listen", free_local_endpoint(),
                           "--out", str(tmp_path / "run2"))
        _finish(second, "the resumed run")
    finally:
        stop(sim, grace_s=20)
    rows = in_order(journal)
    resumed = [r for r in rows if r[3] == 2]
    assert resumed and resumed[0][1] == "fleet_found"
    fresh = {b["vehicle"] for w, k, b, s in resumed if k == "battery" and b["pct"] >= 95}
    assert waiting <= fresh  # the swaps under way finished after the resume
    later = {b["vehicle"] for w, k, b, s in resumed if k == "upload"}
    assert waiting <= later  # and those vehicles flew again
    final = restore(journal).machine
    assert final.ended is not None and not final.ended.error
    assert check_uploads_within_packs(journal, final.scenario, final.positions_km) > 0
    assert final.counters.battery_failsafes == 0
    assert _replay(journal)["ok"]
