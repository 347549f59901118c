"""Round latency of the planner service: its own time per round, and reading -> belief on the bus.

Rehearses a scenario (default 2: 50 sites, 2 UAVs, 2 rovers) in-process --
SimFleet over loopback UDP, the service, a PlannerBus -- with a MonitorBus in
the same process timing every belief message it takes off its queue. All
clocks are ``time.monotonic``. The service is observed from outside, with
what it offers: its ``step_seconds`` (the time of each machine step, in its
executor: the mission machine plus the journal, if any), its listeners
(``round_started``, ``reading``, ``round_closed``, ...), and two thin wrappers
set in ``on_start`` that timestamp each event when it is fed to the service's
queue (its arrival) and each machine step (which event, which actions).
Per round it prints:

* the planner's own time: the machine steps that solve (sensing; cleaning,
  which also ingests the readings and publishes the belief), the step that
  ingests the cleaning reports (``update``), the protocol time of both phases
  (from the end of the solve step to the arrival of the last vehicle's start
  acknowledgement: mission build, upload + verify, arm, start -- the slowest
  vehicle counts, as the phase waits for all) and the world's round signal
  (SignalRound -> WorldStepped); vehicle travel excluded. ``steps`` is the sum
  of every machine step of the round (``step_seconds``: every reading too);
* end of sensing -> belief at the monitor: from the arrival of the event that
  closed the sensing phase (the last UAV's mission is over) to the updated
  belief taken off the monitor's queue: the service's own reading-to-belief
  latency (queue, ingest, publish, Zenoh transport);
* last reading -> belief at the monitor: from the arrival of the round's last
  accepted reading; this includes the UAV's flight home and landing after its
  last site (the phase waits for the mission to end), so it is mostly travel;
  and the same from every reading (includes the other UAV's remaining route).

Usage::

    python benchmarks/round_latency.py [--rounds 4] [--speedup 1000] [--seed 0] [--loss 0]
        [--scenario 2]
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hazmodel.scenario import load_scenario
from planner.bus.config import BusConfig
from planner.bus.messages import BeliefMessage
from planner.bus.monitor_side import MessageUpdate, MonitorBus
from planner.mission.events import (
    CommandDone,
    ReadingAccepted,
    RoundBegins,
    SignalRound,
    Upload,
    WorldStepped,
)
from planner.mission.publish import PublishBelief
from planner.service.rehearsal import RehearsalOptions, rehearse

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class Step:
    """One machine step: when its event arrived (was fed), when the step ran, what it did."""

    arrived: float
    began: float
    ended: float
    event: Any
    actions: list
    seconds: float = 0.0  # the service's step_seconds entry for it


@dataclass
class Round:
    round: int
    steps: list[Step] = field(default_factory=list)
    started_at: float | None = None  # the round_started listener
    closed_at: float | None = None  # the round_closed listener
    readings_heard: int = 0  # the reading listener


def _first(steps: list[Step], pred) -> Step | None:
    return next((s for s in steps if any(pred(a) for a in s.actions)), None)


def analyse(rnd: Round, prev_steps: list[Step]) -> dict[str, float | None]:
    """The round's figures (seconds) from its steps (and the previous round's, for the signal)."""
    steps = rnd.steps
    out: dict[str, float | None] = {}
    solve = {p: _first(steps, lambda a, p=p: isinstance(a, Upload) and a.phase == p)
             for p in ("sensing", "cleaning")}
    beliefs = [s for s in steps
               if any(isinstance(a, PublishBelief) for a in s.actions)]
    close_s = beliefs[0] if beliefs else None
    close_c = beliefs[1] if len(beliefs) > 1 else None
    out["solve_s"] = solve["sensing"].seconds if solve["sensing"] else None
    out["solve_c"] = solve["cleaning"].seconds if solve["cleaning"] else None
    out["update"] = close_c.seconds if close_c else None
    for p, end_step in (("sensing", close_s), ("cleaning", close_c)):
        st = solve[p]
        if st is None:
            out[f"proto_{p[0]}"] = out[f"travel_{p[0]}"] = None
            continue
        flights = {a.flight for a in st.actions if isinstance(a, Upload)}
        acks = [s.arrived for s in steps if isinstance(s.event, CommandDone)
                and s.event.command == "start" and s.event.flight in flights]
        out[f"proto_{p[0]}"] = max(acks) - st.ended if acks else None
        out[f"travel_{p[0]}"] = (end_step.arrived - max(acks)
                                 if acks and end_step is not None else None)
    sig = _first(prev_steps + steps,
                 lambda a: isinstance(a, SignalRound) and a.round == rnd.round)
    stepped = next((s for s in steps if isinstance(s.event, WorldStepped)
                    and s.event.round == rnd.round), None)
    if stepped is None:  # the answer is the step that begins this round: in the previous list
        stepped = next((s for s in prev_steps if isinstance(s.event, WorldStepped)
                        and s.event.round == rnd.round), None)
    out["signal"] = stepped.arrived - sig.ended if sig and stepped else None
    out["steps"] = sum(s.seconds for s in steps)
    out["sensing_closed"] = close_s.arrived if close_s else None
    out["readings"] = [s.arrived for s in steps for a in s.actions
                       if isinstance(a, ReadingAccepted) and a.phase == "sensing"]
    return out


def _ms(x: float | None, width: int, digits: int = 0) -> str:
    return f"{'-':>{width}}" if x is None else f"{x * 1000:>{width - 2}.{digits}f}ms"


async def main(args: argparse.Namespace) -> None:
    name = args.scenario.removeprefix("scenario")
    sc = load_scenario(ROOT / "missions" / f"scenario{name}.toml")
    beliefs: list[tuple[float, int, int]] = []  # (arrival at the monitor, round, seq)
    tasks: list[asyncio.Task] = []
    timeline: list[Step] = []
    services: list = []
    rounds: dict[int, Round] = {}

    async def watch(bus_cfg: BusConfig) -> None:
        client = BusConfig(bus_cfg.mission, "client", connect=bus_cfg.listen)
        async with MonitorBus(client) as bus:
            async for update in bus.updates():
                if isinstance(update, MessageUpdate) and isinstance(update.message,
                                                                    BeliefMessage):
                    beliefs.append((time.monotonic(), update.message.round, update.message.seq))

    def on_start(service, _fleet, bus_cfg: BusConfig) -> None:
        services.append(service)
        fed: dict[int, float] = {}
        real_feed, real_step = service.feed, service.mission.step

        def feed(event: Any) -> None:  # the loop's thread
            fed[id(event)] = time.monotonic()
            real_feed(event)

        def step(event: Any, now: float) -> list:  # the service's executor thread
            began = time.monotonic()
            arrived = fed.pop(id(event), began)  # FleetFound, TimerFired: made, not fed
            actions = real_step(event, now)
            timeline.append(Step(arrived, began, time.monotonic(), event, actions))
            return actions

        def on_event(kind: str, info: dict[str, Any]) -> None:
            r = info.get("round")
            if r is None:
                return
            rec = rounds.setdefault(r, Round(r))
            if kind == "round_started":
                rec.started_at = time.monotonic()
            elif kind == "round_closed":
                rec.closed_at = time.monotonic()
            elif kind == "reading":
                rec.readings_heard += 1

        service.feed = feed
        service.mission.step = step
        service.add_listener(on_event)
        tasks.append(asyncio.get_running_loop().create_task(watch(bus_cfg)))

    opts = RehearsalOptions(seed=args.seed, speedup=args.speedup, loss=args.loss,
                            max_rounds=args.rounds)
    result = await rehearse(sc, opts, on_start=on_start)
    for task in tasks:
        task.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)

    seconds = [s for _, s in services[0].step_seconds]
    if len(seconds) != len(timeline):
        print(f"warning: {len(seconds)} step_seconds for {len(timeline)} steps seen")
    for st, s in zip(timeline, seconds):
        st.seconds = s
    current = 0
    by_round: dict[int, list[Step]] = {0: []}
    for st in timeline:  # a step belongs to the round it begins, else to the current one
        for a in st.actions:
            if isinstance(a, RoundBegins):
                current = a.round
        by_round.setdefault(current, []).append(st)

    print(f"{sc.name} ({sc.sites.count} sites), seed {args.seed}, {args.speedup:g}x, "
          f"loss {args.loss:g}: {len(result.outcome.rounds)} rounds in {result.wall_s:.1f} s, "
          f"{len(timeline)} machine steps")
    print(f"{'round':>5} {'solve s':>8} {'solve c':>8} {'update':>8} {'proto s':>8} "
          f"{'proto c':>8} {'signal':>8} {'own ms':>8} {'steps':>8} {'travel':>7} {'wall':>6} "
          f"{'end->bus':>9} {'last rd->bus':>12} {'every rd->bus p50/max':>22}")
    own_all, last_all, end_all = [], [], []
    for rec in result.outcome.rounds:
        r = rec.round
        info = rounds.get(r, Round(r))
        f = analyse(Round(r, by_round.get(r, [])), by_round.get(r - 1, []))
        parts = [f[k] for k in ("solve_s", "solve_c", "update", "proto_s", "proto_c", "signal")]
        own = sum(x for x in parts if x is not None)
        travel = sum(x for x in (f["travel_s"], f["travel_c"]) if x is not None)
        first = min((t for t, rr, _ in beliefs if rr == r), default=None)
        last_ms = every = end_ms = "-"
        if first is not None and f["sensing_closed"] is not None:
            end = (first - f["sensing_closed"]) * 1000
            end_all.append(end)
            end_ms = f"{end:.1f} ms"
        arrivals = f["readings"]
        if arrivals and first is not None:
            lat = (first - max(arrivals)) * 1000
            last_all.append(lat)
            last_ms = f"{lat:.1f} ms"
            per = sorted((first - a) * 1000 for a in arrivals)
            every = f"{statistics.median(per):.0f} / {per[-1]:.0f} ms"
        if len(arrivals) != info.readings_heard:
            print(f"warning: round {r}: {len(arrivals)} readings in the steps, "
                  f"{info.readings_heard} heard by the listener")
        wall = (info.closed_at - info.started_at
                if info.closed_at is not None and info.started_at is not None else None)
        own_all.append(own * 1000)
        print(f"{r:>5} {_ms(f['solve_s'], 8)} {_ms(f['solve_c'], 8)} {_ms(f['update'], 8, 1)} "
              f"{_ms(f['proto_s'], 8)} {_ms(f['proto_c'], 8)} {_ms(f['signal'], 8, 1)} "
              f"{own * 1000:>6.0f}ms {_ms(f['steps'], 8)} {travel:>6.2f}s "
              f"{'-' if wall is None else f'{wall:.2f}s':>6} "
              f"{end_ms:>9} {last_ms:>12} {every:>22}")
    if own_all:
        print(f"planner's own time per round: median {statistics.median(own_all):.0f} ms, "
              f"max {max(own_all):.0f} ms (vehicle travel excluded)")
    if end_all:
        print(f"end of sensing -> updated belief at the monitor: median "
              f"{statistics.median(end_all):.1f} ms, max {max(end_all):.1f} ms")
    if last_all:
        print(f"last reading -> updated belief at the monitor (incl. the flight home): median "
              f"{statistics.median(last_all):.1f} ms, max {max(last_all):.1f} ms")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--speedup", type=float, default=1000.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--loss", type=float, default=0.0)
    parser.add_argument("--scenario", default="2", help="scenario number (default 2)")
    logging.basicConfig(level=logging.WARNING)
    asyncio.run(main(parser.parse_args()))
