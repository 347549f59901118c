"""The SITL rehearsal end to end: SimFleet over real UDP, the service, real Zenoh sessions.

Default suite: one seed of the headless equivalence (with two monitors joining in
round 3), a killed UAV, a lossy round, and the ``hazfleet rehearse`` subprocess.
``HAZFLEET_SLOW=1`` adds seeds 0-4 of the equivalence and the full lossy mission.
"""

from __future__ import annotations

import asyncio
import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hazmodel.scenario import load_scenario
from planner.bus.config import BusConfig
from planner.bus.endpoints import free_local_endpoint
from planner.bus.messages import EventMessage
from planner.bus.monitor_side import MessageUpdate, MonitorBus
from planner.experiment.headless import run_episode
from planner.monitor.terminal import MonitorState
from planner.service.rehearsal import RehearsalOptions, rehearse
from tests.processes import stop

ROOT = Path(__file__).resolve().parents[3]
SC1 = ROOT / "missions" / "scenario1.toml"
SLOW = pytest.mark.skipif(not os.environ.get("HAZFLEET_SLOW"),
                          reason="slow: set HAZFLEET_SLOW=1")
FAST = 1000.0  # the highest speedup the sim keeps (telemetry lowered by the rehearsal)


def _client(bus_cfg: BusConfig) -> BusConfig:
    return BusConfig(bus_cfg.mission, "client", connect=bus_cfg.listen, connect_timeout_s=3.0)


async def _collect_events(bus_cfg: BusConfig, events: list[EventMessage]) -> None:
    """Append every event of the events topic to ``events`` until mission_finished."""
    async with MonitorBus(_client(bus_cfg)) as bus:
        async for update in bus.updates():
            if isinstance(update, MessageUpdate) and isinstance(update.message, EventMessage):
                events.append(update.message)
                if update.message.kind == "mission_finished":
                    return


def _assert_equivalent(result, ref) -> None:
    assert result.summary["termination_round"] == ref.metrics.termination_round
    assert result.summary["cleared"] is ref.metrics.cleared
    got = [(r["sensing_routes"], r["cleaning_routes"]) for r in result.rows]
    want = [(r.sensing_routes, r.cleaning_routes) for r in ref.rounds]
    assert got == want
    assert [r["hazard_start"] for r in result.rows] == [r.hazard_start for r in ref.rounds]
    assert result.summary["cumulative_hazard"] == ref.metrics.cumulative_hazard
    # the world sums removals in arrival order, the engine per round: last-ulp differences
    assert math.isclose(result.summary["cleaning_rate"], ref.metrics.cleaning_rate,
                        rel_tol=1e-12)
    # readings travel as float32 (DEBUG_FLOAT_ARRAY): beliefs agree to ~1e-7
    assert result.summary["final_mae"] == pytest.approx(ref.metrics.final_mae, abs=1e-5)
    assert result.summary["retries"] == 0 and result.summary["readings_lost"] == 0


@pytest.mark.asyncio
@pytest.mark.timeout(120)
async def test_rehearsal_matches_headless_and_late_monitors_see_the_current_round():
    """Scenario 1, seed 3, BUCB, no loss: the rehearsal over MAVLink and Zenoh gives the
    headless engine's termination round and routes in every round. Two monitors that
    join when round 3 starts show round >= 3 within a second of joining, and both end
    with the same belief, equal to the planner's final belief."""
    sc = load_scenario(SC1)
    ref = run_episode(sc, "bucb", 3)
    watchers: list[asyncio.Task] = []

    async def watch(bus_cfg: BusConfig) -> tuple[float, MonitorState]:
        loop = asyncio.get_running_loop()
        state = MonitorState(bus_cfg.mission)
        t0 = loop.time()
        joined = math.inf
        async with MonitorBus(_client(bus_cfg)) as bus:
            async for update in bus.updates():
                state.apply(update)
                if joined == math.inf and state.round is not None and state.round.round >= 3 \
                        and state.belief is not None and state.vehicles:
                    joined = loop.time() - t0
                if state.planner_alive is False:  # the planner closed its session
                    break
        return joined, state

    def on_start(service, _fleet, bus_cfg):
        def on_event(kind, info):
            if kind == "round_started" and info["round"] == 3:
                watchers.extend(asyncio.get_running_loop().create_task(watch(bus_cfg))
                                for _ in range(2))
        service.add_listener(on_event)

    result = await rehearse(sc, RehearsalOptions(seed=3, speedup=FAST), on_start=on_start)
    _assert_equivalent(result, ref)
    (t_a, a), (t_b, b) = await asyncio.wait_for(asyncio.gather(*watchers), 10)
    assert t_a < 1.0 and t_b < 1.0, (t_a, t_b)
    final_mu = result.outcome.rounds[-1].mu_after
    for state in (a, b):
        assert state.belief is not None and state.belief.round == ref.metrics.termination_round
        assert np.allclose([s.mu for s in state.belief.sites], final_mu)
    assert a.belief.seq == b.belief.seq
    assert a.round.round == b.round.round == ref.metrics.termination_round


@SLOW
@pytest.mark.asyncio
@pytest.mark.timeout(400)
@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
@pytest.mark.parametrize("strategy", ["bucb", "best"])
async def test_rehearsal_matches_headless_for_seeds_0_to_4(seed, strategy):
    """Scenario 1, BUCB and the model policy (``best``), seeds 0-4, no loss: same
    termination round and routes per round."""
    sc = load_scenario(SC1)
    result = await rehearse(sc, RehearsalOptions(seed=seed, speedup=FAST, strategy=strategy))
    _assert_equivalent(result, run_episode(sc, strategy, seed))


@pytest.mark.asyncio
@pytest.mark.timeout(120)
async def test_a_rehearsal_in_a_world_of_its_own_matches_headless_and_journals_its_truth(
        tmp_path):
    """Scenario 1 with a [truth] (faster growth and spread, noisier sensors, higher
    starts), seed 1, BUCB: the simulated fleet runs on the truth while the planner plans
    with [hazard], as headless; the rows say the truth beside the planner's values, and
    the journal's meta keeps the truth the world ran on."""
    from planner.mission.replay import restore

    truth = {"growth_rate_max": 0.15, "spread_coefficient": 0.02, "noise_std": 10.0,
             "initial_max": 150.0}
    sc = load_scenario(SC1).with_overrides(truth=truth)
    ref = run_episode(sc, "bucb", 1)
    assert ref.rounds[0].hazard_start != run_episode(load_scenario(SC1), "bucb", 1) \
        .rounds[0].hazard_start  # the truth is another world
    journal = tmp_path / "journal.sqlite"
    result = await rehearse(sc, RehearsalOptions(seed=1, speedup=FAST, journal=journal))
    _assert_equivalent(result, ref)
    assert result.rows[0]["rho_max"] == 0.15
    assert (result.rows[0]["truth_noise_std"], result.rows[0]["assumed_noise_std"]) == (10.0, 5.0)
    assert result.summary["truth_initial_max"] == 150.0
    restored = restore(journal)
    assert restored.meta["scenario"]["truth"] == truth
    assert restored.machine.scenario.truth is None


@pytest.mark.asyncio
@pytest.mark.timeout(120)
async def test_killed_uav_is_dropped_the_mission_goes_on_and_its_readings_are_kept():
    """uav1 is killed in round 2 after two readings: the events topic says vehicle_lost
    for uav1, round 3 senses with uav2 only, and every reading uav1 made before dying
    (the sim's own log) is in round 2's ingested readings, as are uav2's."""
    sc = load_scenario(SC1).with_overrides(run={"max_rounds": 3})
    events: list[EventMessage] = []
    tasks: list[asyncio.Task] = []
    seen: list[int] = []
    world_log = {}

    def on_start(service, fleet, bus_cfg):
        tasks.append(asyncio.get_running_loop().create_task(_collect_events(bus_cfg, events)))
        world_log["fleet"] = fleet

        def on_event(kind, info):
            if kind == "reading" and info["round"] == 2 and info["vehicle"] == "uav1":
                seen.append(info["site"])
                if len(seen) == 2:
                    fleet.kill(1)
        service.add_listener(on_event)

    result = await rehearse(sc, RehearsalOptions(seed=0, speedup=FAST), on_start=on_start)
    await asyncio.wait_for(asyncio.gather(*tasks), 10)
    fleet = world_log["fleet"]
    rounds = result.outcome.rounds
    assert len(rounds) == 3 and result.summary["vehicles_lost"] == 1
    lost = [e for e in events if e.kind == "vehicle_lost"]
    assert [(e.vehicle, e.round) for e in lost] == [("uav1", 2)]
    r2 = rounds[1]
    assert {o.vehicle: o.status for o in r2.sensing} == {"uav1": "lost", "uav2": "finished"}
    made = {(rec.sysid, rec.site) for rec in fleet.world.readings if rec.round == 2}
    by_uav1 = {s for sysid, s in made if sysid == 1}
    ingested = {r.site for r in r2.readings}
    assert set(seen[:2]) <= by_uav1  # what it sent before dying ...
    assert len(by_uav1) < len(r2.sensing_plan.route_of("uav1").sites)  # (it died en route)
    assert {s for _, s in made} <= ingested  # ... and every reading made reached the belief
    assert [r.vehicle for r in rounds[2].sensing_plan.routes] == ["uav2"]
    assert len(rounds[2].readings) > 0


@pytest.mark.asyncio
@pytest.mark.timeout(120)
async def test_a_vehicles_failsafe_warning_reaches_the_events_topic_once():
    """uav1's battery fails after its first reading in round 1: the simulated autopilot's
    STATUSTEXT (CRITICAL) arrives on the events topic as one ``vehicle_says`` error event
    for uav1 in round 1, with the autopilot's words. The failsafe flies it home and it
    disarms: its flight ends as ``aborted`` (not at its deadline), keeping the readings it
    made, and with a fresh pack it senses again in round 2."""
    sc = load_scenario(SC1).with_overrides(run={"max_rounds": 2})
    events: list[EventMessage] = []
    tasks: list[asyncio.Task] = []
    failed: list[int] = []

    def on_start(service, fleet, bus_cfg):
        tasks.append(asyncio.get_running_loop().create_task(_collect_events(bus_cfg, events)))

        def on_event(kind, info):
            if kind == "reading" and info["vehicle"] == "uav1" and not failed:
                failed.append(info["round"])
                fleet.fail_battery(1)
        service.add_listener(on_event)

    result = await rehearse(sc, RehearsalOptions(seed=0, speedup=FAST), on_start=on_start)
    await asyncio.wait_for(asyncio.gather(*tasks), 10)
    assert failed == [1]
    said = [(e.kind, e.vehicle, e.level, e.round, e.message) for e in events
            if e.kind == "vehicle_says"]
    assert said == [("vehicle_says", "uav1", "error", 1,
                     "Failsafe: battery low, returning to launch")]
    rounds = result.outcome.rounds
    assert len(rounds) == 2
    r1 = {o.vehicle: o for o in rounds[0].sensing}
    assert r1["uav1"].status == "aborted" and r1["uav2"].status == "finished"
    assert 1 <= len(r1["uav1"].received) < len(r1["uav1"].sites)
    assert r1["uav1"].elapsed_s < r1["uav1"].deadline_s / 2  # ended early, not timed out
    assert [e.vehicle for e in events if e.kind == "vehicle_aborted"] == ["uav1"]
    assert result.summary["vehicles_aborted"] == 1 and result.summary["vehicles_timed_out"] == 0
    assert "uav1" in [r.vehicle for r in rounds[1].sensing_plan.routes]
    assert {o.vehicle: o.status for o in rounds[1].sensing}["uav1"] == "finished"


@pytest.mark.asyncio
@pytest.mark.timeout(120)
async def test_a_lossy_round_is_counted_not_fatal():
    """20% loss on every link (vehicles and world), three rounds of scenario 1: every
    flight finishes, and the summary counts protocol retries and lost readings/reports
    (three rounds: in one round's 13 readings and 8 reports, with the string-removal
    search's routes, some runs lost none)."""
    sc = load_scenario(SC1).with_overrides(run={"max_rounds": 3})
    result = await rehearse(sc, RehearsalOptions(seed=1, speedup=FAST, loss=0.2))
    s = result.summary
    recs = result.outcome.rounds
    assert len(recs) == 3
    assert all(o.status == "finished" for rec in recs for o in rec.sensing + rec.cleaning)
    assert s["retries"] > 0
    assert s["readings_lost"] + s["reports_lost"] > 0
    assert s["readings_received"] + s["readings_lost"] == sum(
        len(r.sites) for rec in recs for r in rec.sensing_plan.routes)
    assert s["reports_received"] + s["reports_lost"] == sum(
        len(r.sites) for rec in recs for r in rec.cleaning_plan.routes)


@SLOW
@pytest.mark.asyncio
@pytest.mark.timeout(600)
async def test_with_20_percent_loss_the_rehearsal_still_clears_every_site():
    """20% loss on every link: scenario 1 still clears every site; retries and lost
    readings are counted in the summary."""
    sc = load_scenario(SC1)
    result = await rehearse(sc, RehearsalOptions(seed=1, speedup=FAST, loss=0.2))
    s = result.summary
    assert s["cleared"] is True and s["termination_round"] < sc.run.max_rounds
    assert s["retries"] > 0 and s["readings_lost"] > 0


@pytest.mark.timeout(120)
def test_hazfleet_rehearse_subprocess_writes_the_files_and_exits(tmp_path):
    """``hazfleet rehearse missions/scenario1.toml --monitor none --out DIR`` (at 1000x,
    seed 3) exits 0 without hanging, and writes summary.json with the engine's metric
    fields and rounds.csv with one row per round."""
    out = tmp_path / "out"
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "planner.cli", "rehearse", str(SC1), "--monitor", "none",
         "--out", str(out), "--speedup", "1000", "--seed", "3",
         "--zenoh-listen", free_local_endpoint()],
        cwd=ROOT, capture_output=True, text=True, timeout=100)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    for key in ("termination_round", "cleared", "cumulative_hazard", "cleaning_rate",
                "final_mae", "retries", "readings_lost"):
        assert key in summary
    assert summary["cleared"] is True
    rows = list(csv.DictReader((out / "rounds.csv").open()))
    assert len(rows) == summary["termination_round"]
    assert rows[0]["sensing_routes"].startswith("uav1:")
    assert "mission ended after round" in proc.stdout
    assert time.monotonic() - t0 < 100
    # the journal: replay gives every recorded action back; one reading changed is named
    journal = out / "journal.sqlite"
    rep = subprocess.run([sys.executable, "-m", "planner.cli", "replay", str(journal)],
                         cwd=ROOT, capture_output=True, text=True, timeout=100)
    assert rep.returncode == 0, rep.stderr
    import sqlite3

    with sqlite3.connect(journal) as db:
        seq, body = db.execute("SELECT seq, body FROM events WHERE kind = 'reading' "
                               "ORDER BY seq LIMIT 1 OFFSET 5").fetchone()
        changed = json.loads(body)
        changed["value"] = changed["value"] + 0.5
        db.execute("UPDATE events SET body = ? WHERE seq = ?", (json.dumps(changed), seq))
    rep = subprocess.run([sys.executable, "-m", "planner.cli", "replay", str(journal)],
                         cwd=ROOT, capture_output=True, text=True, timeout=100)
    assert rep.returncode == 1
    assert f"events row {seq}," in rep.stderr and len(rep.stderr.strip().splitlines()) == 1


@pytest.mark.timeout(120)
@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_an_interrupted_rehearsal_keeps_what_it_did(tmp_path, sig, code):
    """Ctrl-C (SIGINT) or SIGTERM after round 1 closed: ``hazfleet rehearse`` stops, says
    where, writes summary.json (interrupted, where it stopped) and rounds.csv with the rounds
    closed, keeps a journal that replays, and exits 130 / 143."""
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "planner.cli", "rehearse", str(SC1), "--monitor", "none",
         "--out", str(out), "--speedup", "200", "--seed", "3",
         "--zenoh-listen", free_local_endpoint()],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = []
        while True:
            line = proc.stdout.readline()
            assert line, (lines, proc.stderr.read()[-2000:])
            lines.append(line)
            if line.startswith("round 1:"):
                break
    finally:
        rest, err = stop(proc, sig, grace_s=60)
    assert proc.returncode == code, err[-2000:]
    assert "interrupted in round" in rest and signal.Signals(sig).name in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["stopped_in"].startswith("round ")
    rows = list(csv.DictReader((out / "rounds.csv").open()))
    assert len(rows) == summary["rounds"] >= 1
    rep = subprocess.run([sys.executable, "-m", "planner.cli", "replay", str(out / "journal.sqlite"),
                          "--json"], cwd=ROOT, capture_output=True, text=True, timeout=100)
    assert rep.returncode == 0, rep.stderr
    assert json.loads(rep.stdout)["last_closed_round"] >= len(rows)


def _sockets() -> int:
    fd_dir = Path("/proc/self/fd")
    count = 0
    for fd in fd_dir.iterdir():
        try:
            count += os.readlink(fd).startswith("socket:")
        except OSError:
            pass
    return count


@pytest.mark.asyncio
@pytest.mark.timeout(60)
async def test_a_rehearsal_closes_every_socket_it_opened():
    """After a rehearsal (UDP links, the sim's sockets, the Zenoh session) the process
    holds no more sockets than before it (baseline taken after a first rehearsal, as
    Zenoh's runtime starts once per process)."""
    sc = load_scenario(SC1).with_overrides(run={"max_rounds": 1})
    await rehearse(sc, RehearsalOptions(seed=0, speedup=FAST))
    before = _sockets()
    result = await rehearse(sc, RehearsalOptions(seed=0, speedup=FAST))
    assert len(result.outcome.rounds) == 1
    assert _sockets() == before


@pytest.mark.timeout(240)
def test_hazfleet_run_drives_a_hazfleet_sim_fleet_to_the_headless_result(tmp_path):
    """`hazfleet run` against a separate `hazfleet sim` process (UDP, both CLIs as a user
    runs them): the mission ends with every site resolved, in the headless engine's
    termination round, and writes its summary."""
    sim = subprocess.Popen(
        [sys.executable, "-m", "planner.cli", "sim", str(SC1), "--base-port", "0",
         "--speedup", "500", "--seed", "1", "--telemetry-hz", "10"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
    )
    try:
        lines = [sim.stdout.readline().strip() for _ in range(5)]
        connects = [ln.split("connect=")[1] for ln in lines if "connect=" in ln]
        assert len(connects) == 5, lines
        args = [a for c in connects for a in ("--connect", c)]
        run = subprocess.run(
            [sys.executable, "-m", "planner.cli", "run", str(SC1), "--seed", "1", *args,
             "--time-scale", "500", "--zenoh-listen", "tcp/127.0.0.1:0",
             "--out", str(tmp_path / "run")],
            capture_output=True, text=True, cwd=ROOT, timeout=200,
        )
        assert run.returncode == 0, run.stderr[-2000:]
        summary = json.loads((tmp_path / "run" / "summary.json").read_text())
        ref = run_episode(load_scenario(SC1), "bucb", 1)
        assert summary["finished"] is True
        assert summary["termination_round"] == ref.metrics.termination_round
    finally:
        stop(sim, grace_s=10)
    assert sim.returncode == 0


@pytest.mark.asyncio
@pytest.mark.timeout(120)
async def test_operator_recall_and_abort_over_zenoh():
    """Over a real Zenoh session: ``recall uav1`` during round 1 is acknowledged, sends uav1
    home (its flight ends aborted) and round 2 senses without it; a recall of a vehicle the
    mission does not have is refused with the reason; ``abort`` ends the mission with every
    vehicle sent home. Each command shows on the events topic as ``operator``."""
    from planner.bus.monitor_side import send_control

    sc = load_scenario(SC1)
    events: list[EventMessage] = []
    tasks: list[asyncio.Task] = []
    acks: list[dict] = []

    def on_start(service, _fleet, bus_cfg):
        tasks.append(asyncio.get_running_loop().create_task(_collect_events(bus_cfg, events)))
        client = _client(bus_cfg)

        async def control(action, vehicle=None):
            acks.append(await send_control(client, action, vehicle, who="test"))

        def on_event(kind, info):
            if kind == "reading" and info["round"] == 1 and info["vehicle"] == "uav1" \
                    and not acks:
                acks.append({})  # once
                tasks.append(asyncio.get_running_loop().create_task(control("recall", "uav1")))
                tasks.append(asyncio.get_running_loop().create_task(control("recall", "uav9")))
            elif kind == "round_started" and info["round"] == 2:
                tasks.append(asyncio.get_running_loop().create_task(control("abort")))
        service.add_listener(on_event)

    result = await rehearse(sc, RehearsalOptions(seed=0, speedup=FAST), on_start=on_start)
    await asyncio.wait_for(asyncio.gather(*tasks), 20)
    replies = {(a.get("action"), a.get("vehicle")): a for a in acks if a}
    assert replies[("recall", "uav1")]["accepted"] is True
    assert replies[("recall", "uav9")]["accepted"] is False
    assert "uav9" in replies[("recall", "uav9")]["reason"]
    assert replies[("abort", None)]["accepted"] is True
    rounds = result.outcome.rounds
    assert {o.vehicle: o.status for o in rounds[0].sensing}["uav1"] == "aborted"
    ended = result.outcome.ended
    assert ended is not None and ended.reason == "aborted by the operator"
    ops = [e for e in events if e.kind == "operator"]
    assert [e.vehicle for e in ops][:1] == ["uav1"] and any("abort" in e.message for e in ops)
