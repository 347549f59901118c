"""Journal benchmark: what the SQLite mission journal costs per round, in time and space.

For each scenario (default: 2, the issue's target, and 1) it measures

1. **write speed**: events per second :class:`planner.mission.journal.Journal` commits
   (``record_event`` + ``record_actions``, one transaction per event), fed the
   event/action mix of a real headless mission of that scenario, for
   ``sync=normal`` and ``sync=full``;
2. **cost per headless round**: the mission run headless
   (:class:`planner.experiment.headless.InstantFleet`) with the same seed three times --
   plain (``step=machine.handle``, no journal), journaled with ``sync=normal``,
   journaled with ``sync=full`` -- reported as (journaled - plain) wall time per
   round, and, because solver noise can swamp that difference, also measured
   directly: the time inside the Journal calls (``record_event``,
   ``record_actions``, ``flush``) per round, its worst round, the whole
   journaling overhead of ``JournaledMission.step`` (the Journal calls plus
   turning events and actions into records), the per-round ``Journal.checkpoint()``
   (called after every round's end, as the service does; its WAL checkpoint
   reported apart), and the final ``close`` (once per mission: its flush and WAL
   checkpoint);
3. **cost per rehearsal round** (``--rehearsal``; default scenario 1 only, with
   ``--max-rounds 3``): a rehearsal over MAVLink (SimFleet, loopback UDP, 1000x)
   with a journal; events per round counted in the journal file (sqlite3),
   times the per-event commit cost of 1., plus the Journal calls and the
   service's per-round checkpoints timed directly inside the service (the
   rehearsal's sync);
4. **size**: journal file (plus any ``-wal``) after close, per round and per event;
5. **replay speed**: events per second of :func:`planner.mission.replay.replay`.

1.-3. and 5. are measured for each ``--chains`` (default ``none,sha256,hmac``), side by
side in the same run: ``none`` is the previous default, a journal without a hash chain
(schema 1: written through the same :class:`~planner.mission.journal.Journal`, whose rows
then carry no chain and which keeps no head file); ``sha256`` today's default, and
``hmac`` the chain of a mission with a signing key (HMAC-SHA-256). Replay of a chained
journal includes checking its chain and head.

The target (the issue): the journal costs under 5 ms per round for scenario 2.
Journals are written in a temporary directory under the repo's ``out/``.

Usage::

    .venv/bin/python benchmarks/journal.py [--seeds 3] [--scenarios 2,1]
        [--rehearsal 1|none|1,2] [--max-rounds 3] [--micro-events 2000]
        [--chains none,sha256,hmac]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import sqlite3
import sys
import tempfile
import textwrap
import time
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.journal_chains import (
    CHAINS,
    MICRO_BLOCKS,
    chain_parts,
    open_journal,
    replay_key,
    versus,
    write_speed,
)
from hazmodel.scenario import Scenario, load_scenario
from hazmodel.world_params import world_params
from planner.experiment.headless import InstantFleet
from planner.mission.chain import journal_files
from planner.mission.data import MissionConfig
from planner.mission.events import RoundEnds
from planner.mission.journal import Journal, JournalReader
from planner.mission.machine import MissionRun
from planner.mission.replay import JournaledMission, mission_meta, replay
from planner.service.rehearsal import RehearsalOptions, rehearse
from sitl_sim.world import HazardWorld

ROOT = Path(__file__).resolve().parents[1]
SYNCS = ("normal", "full")
TARGET_MS = 5.0
# ----------------------------------------------------------------------------- timing


class JournalTimer:
    """Wraps one Journal's calls (instance attributes) and adds up their time, in total
    and per round (the round the machine is in when the call is made).

    ``total``/``by_round``: record_event, record_actions and flush (also the flush inside
    ``checkpoint``); ``checkpoint_s``/``checkpoints``/``worst_checkpoint_s``: the WAL
    checkpoint itself (``checkpoint`` minus its flush), kept apart; ``close_s``: close.
    """

    def __init__(self, journal: Journal, machine: MissionRun) -> None:
        self.total = 0.0
        self.close_s = 0.0
        self.checkpoint_s = 0.0
        self.worst_checkpoint_s = 0.0
        self.checkpoints = 0
        self.commits = 0  # record_event calls, and flush calls that had actions to write
        self.by_round: dict[int, float] = defaultdict(float)
        for name in ("record_event", "record_actions", "flush"):
            setattr(journal, name, self._timed(journal, getattr(journal, name), machine))
        real_close = journal.close
        real_checkpoint = journal.checkpoint

        def close() -> None:
            t0 = time.perf_counter()
            real_close()
            self.close_s += time.perf_counter() - t0

        def checkpoint() -> None:
            before = self.total
            t0 = time.perf_counter()
            real_checkpoint()  # its flush is the wrapped one: counted in total
            spent = time.perf_counter() - t0 - (self.total - before)
            self.checkpoints += 1
            self.checkpoint_s += spent
            self.worst_checkpoint_s = max(self.worst_checkpoint_s, spent)

        journal.close = close  # type: ignore[method-assign]
        journal.checkpoint = checkpoint  # type: ignore[method-assign]

    def _timed(self, journal: Journal, fn, machine: MissionRun):
        def call(*args: Any, **kw: Any) -> Any:
            if fn.__name__ == "record_event" or (fn.__name__ == "flush"
                                                 and journal._pending):
                self.commits += 1
            t0 = time.perf_counter()
            try:
                return fn(*args, **kw)
            finally:
                spent = time.perf_counter() - t0
                self.total += spent
                self.by_round[machine.round] += spent
        return call

    def worst_round_s(self) -> float:
        return max((v for r, v in self.by_round.items() if r > 0), default=0.0)


def journal_size(path: Path) -> int:
    """The journal's bytes: the file, its ``-wal`` and its ``-head`` (if any)."""
    return sum(p.stat().st_size for p in journal_files(path) if p.exists()
               and not p.name.endswith("-shm"))


# ----------------------------------------------------------------------------- headless


@dataclass
class HeadlessRun:
    seconds: float
    rounds: int
    events: int = 0
    journal_s: float = 0.0  # inside record_event, record_actions, flush
    close_s: float = 0.0  # the final close (its flush and WAL checkpoint)
    worst_round_s: float = 0.0
    checkpoint_s: float = 0.0  # the per-round WAL checkpoints (minus their flush)
    worst_checkpoint_s: float = 0.0
    checkpoints: int = 0
    overhead_s: float = 0.0  # JournaledMission.step minus machine.handle
    size: int = 0
    path: Path | None = None


def _machine(scenario: Scenario, seed: int) -> tuple[MissionRun, HazardWorld, MissionConfig]:
    world = HazardWorld.draw(scenario.sites.count, world_params(scenario), seed)
    cfg = MissionConfig(strategy="bucb", seed=seed, world=True, stop_rule="external")
    return MissionRun(scenario, world.positions_km, cfg), world, cfg


def headless(scenario: Scenario, seed: int, sync: str | None, path: Path | None,
             chain: str = "sha256") -> HeadlessRun:
    """One headless mission: plain (``sync`` None) or journaled to ``path`` (``chain``)."""
    machine, world, cfg = _machine(scenario, seed)
    if sync is None:
        fleet = InstantFleet(machine, world, step=machine.handle)
        t0 = time.perf_counter()
        fleet.run()
        return HeadlessRun(time.perf_counter() - t0, len(machine.records))
    assert path is not None
    journal = open_journal(path, mission_meta(scenario, world.positions_km, cfg), sync, chain)
    timer = JournalTimer(journal, machine)
    jm = JournaledMission(machine, journal)
    handle_s = step_s = 0.0
    real_handle = machine.handle

    def handle(event: Any, now: float) -> list:
        nonlocal handle_s
        t0 = time.perf_counter()
        out = real_handle(event, now)
        handle_s += time.perf_counter() - t0
        return out

    def step(event: Any, now: float) -> list:
        nonlocal step_s
        t0 = time.perf_counter()
        out = jm.step(event, now)
        step_s += time.perf_counter() - t0
        if any(isinstance(a, RoundEnds) for a in out):
            journal.checkpoint()  # as the service does, after every round's end
        return out

    machine.handle = handle  # type: ignore[method-assign]
    fleet = InstantFleet(machine, world, step=step)
    t0 = time.perf_counter()
    fleet.run()
    journal.close()
    seconds = time.perf_counter() - t0
    return HeadlessRun(seconds, len(machine.records), journal.events_written,
                       timer.total, timer.close_s, timer.worst_round_s(),
                       timer.checkpoint_s, timer.worst_checkpoint_s, timer.checkpoints,
                       step_s - handle_s, journal_size(path), path)


# ----------------------------------------------------------------------------- write speed


def event_mix(path: Path) -> tuple[dict, list[tuple[float, str, int, Any, list]]]:
    """A journal's meta and its events, each with the actions it caused (parsed bodies)."""
    with JournalReader(path) as reader:
        meta = {k: v for k, v in reader.meta.items() if k not in ("schema_version", "chain")}
        acts: dict[int, list] = defaultdict(list)
        for a in reader.actions():
            acts[a.event_seq].append((a.kind, a.round, json.loads(a.body)))
        mix = [(e.t, e.kind, e.round, json.loads(e.body), acts.get(e.seq, []))
               for e in reader.events()]
    return meta, mix


# ----------------------------------------------------------------------------- rehearsal


@dataclass
class RehearsalRun:
    sync: str
    rounds: int
    events: int
    worst_round_events: int
    commits: int
    journal_s: float
    worst_round_s: float
    wall_s: float
    size: int
    step_s: float = 0.0
    checkpoint_s: float = 0.0
    worst_checkpoint_s: float = 0.0
    checkpoints: int = 0


def rehearsal(scenario: Scenario, seed: int, sync: str, max_rounds: int,
              path: Path) -> RehearsalRun:
    timers: list[JournalTimer] = []
    services: list = []

    def on_start(service, _fleet, _bus) -> None:
        services.append(service)
        timers.append(JournalTimer(service.mission.journal, service.machine))

    opts = RehearsalOptions(seed=seed, speedup=1000, journal=path, journal_sync=sync,
                            max_rounds=max_rounds)
    result = asyncio.run(rehearse(scenario, opts, on_start=on_start))
    rounds = len(result.outcome.rounds)
    with sqlite3.connect(f"file:{path}?mode=ro", uri=True) as db:
        (events,) = db.execute("SELECT COUNT(*) FROM events").fetchone()
        per_round = [c for _, c in db.execute(
            "SELECT round, COUNT(*) FROM events WHERE round > 0 GROUP BY round")]
    timer = timers[0]
    return RehearsalRun(sync, rounds, int(events), max(per_round, default=0), timer.commits,
                        timer.total, timer.worst_round_s(), result.wall_s,
                        journal_size(path), sum(s for _, s in services[0].step_seconds),
                        timer.checkpoint_s, timer.worst_checkpoint_s, timer.checkpoints)


# ----------------------------------------------------------------------------- report


def table(title: str, head: list[str], rows: list[list[str]]) -> None:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
    print(f"\n{title}")
    print("  ".join(h.rjust(w) for h, w in zip(head, widths)))
    for r in rows:
        print("  ".join(c.rjust(w) for c, w in zip(r, widths)))


def meets(ms: float) -> str:
    return "yes" if ms < TARGET_MS else "NO"


def scenario_file(name: str) -> Path:
    name = name.strip()
    p = Path(name)
    if p.suffix == ".toml":
        return p if p.is_absolute() else ROOT / p
    return ROOT / "missions" / f"scenario{name.removeprefix('scenario')}.toml"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="headless seeds per scenario (default 3)")
    ap.add_argument("--scenarios", default="2,1",
                    help="comma-separated scenario numbers or .toml files (default 2,1)")
    ap.add_argument("--rehearsal", default="1", metavar="SCENARIOS",
                    help="scenarios to rehearse over MAVLink with a journal "
                         "(default 1; 'none' to skip)")
    ap.add_argument("--max-rounds", type=int, default=3, help="rounds per rehearsal (default 3)")
    ap.add_argument("--micro-events", type=int, default=2000,
                    help="events per write-speed measurement (default 2000)")
    ap.add_argument("--chains", default=",".join(CHAINS),
                    help="the journal's hash chains to measure side by side (default "
                    f"{','.join(CHAINS)}; none = the previous default, no chain)")
    ap.add_argument("--dir", type=Path, default=ROOT / "out",
                    help="where the temporary journals go (default out/)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    names = [s for s in args.scenarios.split(",") if s.strip()]
    chains = [c.strip() for c in args.chains.split(",") if c.strip()]
    if not chains or any(c not in CHAINS for c in chains):
        ap.error(f"--chains: a comma-separated list of {', '.join(CHAINS)}")
    rehearse_names = ({scenario_file(s) for s in args.rehearsal.split(",") if s.strip()}
                      if args.rehearsal.lower() != "none" else set())
    args.dir.mkdir(parents=True, exist_ok=True)

    micro_rows, cost_rows, size_rows, reh_rows, part_rows = [], [], [], [], []
    with tempfile.TemporaryDirectory(dir=args.dir, prefix="journal-bench-") as tmp:
        tmpdir = Path(tmp)
        print(f"journal benchmark: SQLite {sqlite3.sqlite_version}, journals in {tmpdir}, "
              f"{args.seeds} seed(s); target < {TARGET_MS:g} ms per round (scenario 2)",
              flush=True)
        for name in names:
            file = scenario_file(name)
            sc = load_scenario(file)
            label = f"{sc.name} ({sc.sites.count} sites)"
            keys = [(sync, chain) for sync in SYNCS for chain in chains]
            runs: dict[tuple[str, str] | None, list[HeadlessRun]] = {None: []}
            runs.update({k: [] for k in keys})
            headless(sc, 0, None, None)  # warm-up (imports, compiled solvers): not counted
            for seed in range(args.seeds):
                for key in (None, *keys):  # interleaved, so drift hits all of them alike
                    if key is None:
                        runs[None].append(headless(sc, seed, None, None))
                        continue
                    sync, chain = key
                    path = tmpdir / f"{sc.name}-{seed}-{sync}-{chain}.sqlite"
                    runs[key].append(headless(sc, seed, sync, path, chain))
            plain_rounds = [r.rounds for r in runs[None]]
            for key in keys:
                if [r.rounds for r in runs[key]] != plain_rounds:
                    print(f"warning: {sc.name} {key}: rounds differ from the plain runs "
                          f"({[r.rounds for r in runs[key]]} vs {plain_rounds})")
            meta, mix = event_mix(runs[keys[0]][0].path)
            acts_per_event = sum(len(m[4]) for m in mix) / len(mix)
            per_event: dict[tuple[str, str], float] = {}
            if not part_rows:
                part_rows = chain_parts(mix, tmpdir / "parts.sqlite-head")
            for sync in SYNCS:
                n = args.micro_events if sync == "normal" else max(200, args.micro_events // 4)
                spent = dict.fromkeys(chains, 0.0)
                for block in range(MICRO_BLOCKS):  # the chains interleaved, block by block
                    for chain in chains:
                        spent[chain] += write_speed(
                            meta, mix, sync, n // MICRO_BLOCKS,
                            tmpdir / f"micro-{sc.name}-{sync}-{chain}-{block}.sqlite", chain)
                for chain in chains:
                    per_event[(sync, chain)] = spent[chain] / MICRO_BLOCKS
                    micro_rows.append([label, sync, chain, str(n), f"{acts_per_event:.2f}",
                                       f"{1 / per_event[(sync, chain)]:,.0f}",
                                       f"{per_event[(sync, chain)] * 1e6:.1f}",
                                       versus(per_event, (sync, chain), 1e6, ".1f")])
            rounds = sum(plain_rounds)
            plain_s = sum(r.seconds for r in runs[None])
            direct: dict[tuple[str, str], float] = {}
            for key in keys:
                direct[key] = sum(r.journal_s for r in runs[key]) / rounds
            for key in keys:
                sync, chain = key
                rs = runs[key]
                events = sum(r.events for r in rs)
                diff_ms = (sum(r.seconds for r in rs) - plain_s) / rounds * 1e3
                direct_ms = direct[key] * 1e3
                worst_ms = max(r.worst_round_s for r in rs) * 1e3
                over_ms = sum(r.overhead_s for r in rs) / rounds * 1e3
                close_ms = sum(r.close_s for r in rs) / len(rs) * 1e3
                ckpt_ms = sum(r.checkpoint_s for r in rs) / max(sum(r.checkpoints for r in rs),
                                                               1) * 1e3
                ckpt_worst_ms = max(r.worst_checkpoint_s for r in rs) * 1e3
                est_ms = events / rounds * per_event[key] * 1e3
                cost_rows.append([
                    label, sync, chain, str(rounds), f"{events / rounds:.1f}",
                    f"{plain_s:.2f}", f"{sum(r.seconds for r in rs):.2f}",
                    f"{diff_ms:.2f}", f"{direct_ms:.2f}", versus(direct, key, 1e3, ".2f"),
                    f"{worst_ms:.2f}", f"{over_ms:.2f}",
                    f"{ckpt_ms:.2f}", f"{ckpt_worst_ms:.2f}", f"{close_ms:.1f}",
                    f"{est_ms:.2f}",
                    f"{meets(diff_ms)}/{meets(direct_ms)}/{meets(worst_ms)}"])
                size = sum(r.size for r in rs)
                t0 = time.perf_counter()
                replayed = checked = 0
                for r in rs:
                    res = replay(r.path, key=replay_key(chain))
                    if not res.ok:
                        print(f"warning: {r.path.name} does not replay: {res.problem()}")
                    if chain != "none" and not res.evidence.checked:
                        print(f"warning: {r.path.name}: its chain was not checked")
                    replayed += res.events
                    checked += res.actions_checked
                replay_s = time.perf_counter() - t0
                size_rows.append([label, sync, chain, f"{size / len(rs) / 1024:.0f}",
                                  f"{size / rounds / 1024:.1f}", f"{size / events:.0f}",
                                  f"{replayed / replay_s:,.0f}",
                                  f"{replay_s / rounds * 1e3:.2f}", str(checked)])
            if file in rehearse_names:
                for sync in SYNCS:
                    rr = rehearsal(sc, 0, sync, args.max_rounds,
                                   tmpdir / f"rehearsal-{sc.name}-{sync}.sqlite")
                    epr = rr.events / max(rr.rounds, 1)
                    reh_per_event = per_event.get((sync, "sha256"),
                                                  per_event[(sync, chains[0])])
                    est_ms = epr * reh_per_event * 1e3
                    cpr = rr.commits / max(rr.rounds, 1)
                    direct_ms = rr.journal_s / max(rr.rounds, 1) * 1e3
                    reh_rows.append([
                        label, sync, str(rr.rounds), f"{rr.wall_s:.1f}", f"{epr:.1f}",
                        str(rr.worst_round_events), f"{cpr:.1f}", f"{est_ms:.2f}",
                        f"{cpr * reh_per_event * 1e3:.2f}", f"{direct_ms:.2f}",
                        f"{rr.worst_round_s * 1e3:.2f}",
                        f"{rr.checkpoint_s / max(rr.checkpoints, 1) * 1e3:.2f}",
                        f"{rr.worst_checkpoint_s * 1e3:.2f}",
                        f"{rr.step_s / max(rr.rounds, 1) * 1e3:.1f}",
                        f"{rr.size / max(rr.rounds, 1) / 1024:.1f}",
                        f"{meets(est_ms)}/{meets(direct_ms)}"])
            print(f"{label}: done", flush=True)

    table("1. write speed: record_event + record_actions, one commit per event, "
          "the event/action mix of the scenario's headless mission (seed 0)",
          ["scenario", "sync", "chain", "events", "actions/event", "events/s", "us/event",
           "us vs none"], micro_rows)
    if part_rows:
        table("   the chain's parts (best of 5; an event commits itself and the previous "
              "event's actions)", ["part", "us"], part_rows)
    table(f"2. cost per round, headless mission (InstantFleet), {args.seeds} seed(s) summed; "
          "ms per round",
          ["scenario", "sync", "chain", "rounds", "events/round", "plain s", "journaled s",
           "diff ms", "journal ms", "vs none ms", "worst round ms", "step overhead ms",
           "ckpt ms/round", "worst ckpt ms", "close ms/mission", "est ms",
           f"< {TARGET_MS:g} ms (diff/journal/worst)"], cost_rows)
    print(textwrap.indent(textwrap.fill(
        "diff = (journaled - plain wall time) / rounds (solver noise included); journal = "
        "time inside record_event, record_actions and flush / rounds; vs none = journal "
        "minus that of the previous default (no chain) at the same sync; worst round = the "
        "most journal time in one round; step overhead = journal + records "
        "(JournaledMission.step - machine.handle); ckpt = Journal.checkpoint() after each "
        "round's end, as the service calls it (the WAL checkpoint only: its flush is in "
        "journal), mean and worst; close = the final close (flush + WAL checkpoint), once "
        "per mission; ckpt and close are not in journal, worst round or step overhead, only "
        "in diff; est = events/round x the time per event of 1.", 100), "   "))
    table("3. size and replay (headless journals)",
          ["scenario", "sync", "chain", "KB/mission", "KB/round", "B/event", "replay events/s",
           "replay ms/round", "actions checked"], size_rows)
    if reh_rows:
        table(f"4. rehearsal over MAVLink (SimFleet, loopback UDP, 1000x, seed 0, "
              f"--max-rounds {args.max_rounds}); ms per round",
              ["scenario", "sync", "rounds", "wall s", "events/round", "worst round events",
               "commits/round", "est ms", "est commits ms", "journal ms", "worst round ms",
               "ckpt ms/round", "worst ckpt ms", "service steps ms", "KB/round",
               f"< {TARGET_MS:g} ms (est/journal)"], reh_rows)
        print(textwrap.indent(textwrap.fill(
            "The rehearsal's journal has the default chain (sha256). est = events/round "
            "(counted in the journal file) x the time per event of 1.; commits = record_event "
            "calls plus the service's idle flushes that wrote actions; est commits = "
            "commits/round x the time per event of 1.; journal = the Journal calls timed "
            "inside the service (its executor thread, so GIL waits count) / rounds; ckpt = "
            "the service's Journal.checkpoint() after each round's end (the WAL checkpoint "
            "only), mean and worst, not in journal; service steps = the service's "
            "step_seconds (machine + journal) / rounds.", 100), "   "))
    return 0


if __name__ == "__main__":
    sys.exit(main())
