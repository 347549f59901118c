"""``hazfleet run`` (drive vehicles), ``hazfleet rehearse`` (the one-command SITL mission) and
``hazfleet replay`` (check a journal).

``run`` and ``rehearse`` print one line per round and a summary, write
``DIR/summary.json``, ``DIR/rounds.csv`` and the journal (``DIR/journal.sqlite``
unless ``--journal`` says otherwise), and exit 0 when the mission ends (cleared, or
at T). Ctrl-C or SIGTERM stops within a couple of seconds, writes the rounds so far
and where it stopped, keeps the journal, and exits 130 or 143. A bad scenario or
option: one line on stderr, exit 2. A fleet that cannot be found or driven: one
line, exit 1. ``run --resume JOURNAL`` continues a mission whose planner died.

``--signing-key FILE`` (or ``$HAZFLEET_SIGNING_KEY``) signs every MAVLink link
(``rehearse``: the simulated fleet holds the same key); the summary then carries
the links' signing counters under ``"signing"`` and the last line says what was
dropped. The journal records the command line, so the file's path, never the key.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import signal
import sys
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from fleet_link.errors import SigningKeyError
from fleet_link.signing import add_signing_argument, signing_config_from_args, signing_line
from hazmodel.errors import ScenarioError
from hazmodel.scenario import load_scenario
from planner.bus.endpoints import DEFAULT_ENDPOINT, default_or_free_endpoint
from planner.bus.errors import BusConfigError, BusError
from planner.bus.options import add_zenoh_arguments, bus_config_from_args
from planner.errors import PlannerError, one_line
from planner.metrics import belief_row, name_columns
from planner.mission.chain import journal_files
from planner.mission.journal import JournalError, JournalEvidenceError
from planner.service.config import REHEARSAL_SPEEDUP as DEFAULT_SPEEDUP
from planner.strategies.registry import STRATEGIES, describe_strategies

log = logging.getLogger(__name__)

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
EXIT_SIGNAL = {signal.SIGINT: 130, signal.SIGTERM: 143}


def _fail(line: str, code: int) -> int:
    sys.stderr.write(f"hazfleet: {one_line(line, 2000)}\n")
    sys.stderr.flush()
    return code


def _common(p: argparse.ArgumentParser, *, scenario_optional: bool = False) -> None:
    if scenario_optional:
        p.add_argument("scenario", metavar="SCENARIO", nargs="?", default=None,
                       help="scenario TOML file (with --resume: taken from the journal)")
    else:
        p.add_argument("scenario", metavar="SCENARIO", help="scenario TOML file")
    p.add_argument("--seed", type=int, default=0, metavar="N",
                   help="run seed: site layout, solver seeds (and the sim's world) (default 0)")
    p.add_argument("--strategy", default="bucb", choices=list(STRATEGIES), metavar="NAME",
                   help="the strategy that plans the rounds (default bucb; the list below)")
    describe_strategies(p, "--strategy NAME")
    p.add_argument("--skip-preflight", action="store_true",
                   help="fly without the preflight check (heartbeat, pre-arm check, 3D fix, "
                   "charged pack, home, geofence) that otherwise refuses a fleet not ready")


def _journal_args(p: argparse.ArgumentParser, sync: str) -> None:
    p.add_argument("--journal", metavar="FILE", default=None,
                   help="the mission journal (SQLite; default OUT/journal.sqlite)")
    p.add_argument("--journal-sync", choices=("full", "normal"), default=sync,
                   help="full: every event reaches the disk before it is acted on (survives "
                   "a power loss; ~0.3 ms an event); normal: committed, survives a killed "
                   f"planner, not a power loss (default {sync})")


def register(sub: argparse._SubParsersAction) -> None:
    run_p = sub.add_parser(
        "run", help="run a mission on existing vehicles (real, SITL or hazfleet sim)",
        description="Plan every round, send the missions to the vehicles over MAVLink, gather "
        "their readings and reports, and publish the mission's state on Zenoh. Vehicles are "
        "matched to the scenario's roles by HEARTBEAT kind (multicopters uav1.., rovers ugv1.., "
        "by sysid). The mission ends when every site is resolved in the belief, or at T. "
        "Every event is journaled; --resume JOURNAL continues a mission whose planner died.")
    _common(run_p, scenario_optional=True)
    run_p.add_argument("--connect", action="append", required=True, metavar="URL",
                       help="MAVLink connection (udpin:HOST:PORT or udpout:HOST:PORT; repeatable)")
    run_p.add_argument("--time-scale", type=float, default=1.0, metavar="X",
                       help="vehicle seconds per real second (a simulator's speedup; default 1)")
    run_p.add_argument("--world-sysid", type=int, default=None, metavar="N",
                       help="step a simulator world component with this sysid when one "
                       "heartbeats (default 250, or the journal's on --resume; 0: never)")
    run_p.add_argument("--discovery-timeout", type=float, default=10.0, metavar="S",
                       help="how long to wait for the fleet's heartbeats (default 10 s)")
    run_p.add_argument("--out", default="out/run", metavar="DIR",
                       help="where summary.json and rounds.csv go (default out/run)")
    run_p.add_argument("--resume", metavar="JOURNAL", default=None,
                       help="continue the mission this journal recorded (appends to it)")
    run_p.add_argument("--accept-lost-tail", action="store_true",
                       help="with --resume: go on from a journal that ends before the head "
                       "recorded beside it (its lost rows are said, then gone)")
    _journal_args(run_p, "full")
    add_zenoh_arguments(run_p)
    add_signing_argument(run_p)
    run_p.set_defaults(func=run_command)

    reh = sub.add_parser(
        "rehearse", help="rehearse a whole mission in SITL: simulated fleet, planner, bus",
        description="Start the scenario's simulated fleet, the planner service and the Zenoh "
        "bus in one process, run the mission until every hazard is below h_safe (or T), show a "
        "live view, and write DIR/summary.json (the headless engine's metrics, retries, lost "
        "readings), DIR/rounds.csv and the journal.")
    _common(reh)
    reh.add_argument("--speedup", type=float, default=DEFAULT_SPEEDUP, metavar="X",
                     help=f"sim seconds per real second, 1..1000 (default {DEFAULT_SPEEDUP:g}: "
                     "scenario 1 in about a minute)")
    reh.add_argument("--monitor", choices=("tui", "none"), default=None,
                     help="live terminal dashboard (default: tui when stdout is a terminal)")
    reh.add_argument("--loss", type=float, default=0.0, metavar="P",
                     help="packet loss probability on every link, both ways (default 0)")
    reh.add_argument("--out", default="out/rehearsal", metavar="DIR",
                     help="where summary.json and rounds.csv go (default out/rehearsal)")
    _journal_args(reh, "normal")
    add_zenoh_arguments(reh)
    add_signing_argument(reh)
    reh.set_defaults(func=rehearse_command)

    rep = sub.add_parser(
        "replay", help="check a mission journal: replay its events, compare every action",
        description="Check the journal's hash chain and its end against the head recorded "
        "beside it (FILE-head), feed its recorded events to a fresh mission machine and check "
        "that every recorded action and belief comes out the same. Exit 0 when all match, 1 "
        "when a row breaks the chain, rows recorded in the head are missing, or at the first "
        "divergence, 2 when the file is not a journal, is corrupt or truncated. Safe on a "
        "journal a running mission is still writing (a read-only snapshot).")
    rep.add_argument("journal", metavar="FILE", help="the journal (journal.sqlite)")
    rep.add_argument("--json", action="store_true",
                     help="print one JSON object: rounds, last_closed_round, finished")
    add_signing_argument(rep)
    rep.set_defaults(func=replay_command)


# ----------------------------------------------------------------------------- signals


def _run_stoppable(main: Callable[[asyncio.Event], Awaitable[Any]]) -> tuple[Any, int | None]:
    """Run ``main(stop)``; SIGINT/SIGTERM set ``stop``. Returns (result, signal or None)."""
    got: list[int] = []

    async def wrapper() -> Any:
        loop = asyncio.get_running_loop()
        stop = asyncio.Event()

        def on_signal(signum: int) -> None:
            if not got:
                got.append(signum)
                sys.stderr.write(f"hazfleet: {signal.Signals(signum).name}: stopping\n")
                sys.stderr.flush()
            stop.set()

        for signum in EXIT_SIGNAL:
            loop.add_signal_handler(signum, on_signal, signum)
        try:
            return await main(stop)
        finally:
            for signum in EXIT_SIGNAL:
                loop.remove_signal_handler(signum)

    result = asyncio.run(wrapper())
    return result, (got[0] if got else None)


# ----------------------------------------------------------------------------- rehearse


def rehearse_command(args: argparse.Namespace) -> int:
    try:
        scenario = load_scenario(args.scenario)
        if not 1.0 <= args.speedup <= 1000.0:
            raise ScenarioError(f"--speedup must be in 1..1000, got {args.speedup:g}")
        if not 0.0 <= args.loss < 1.0:
            raise ScenarioError(f"--loss must be in [0, 1), got {args.loss:g}")
        bus_cfg = bus_config_from_args(args, scenario.name, "peer") \
            if (args.zenoh_listen or args.zenoh_connect or args.zenoh_auth or args.zenoh_multicast
                or args.zenoh_tls_cert or args.zenoh_insecure) else None
        signing = signing_config_from_args(args, wall_clock=time.time)
    except (ScenarioError, BusConfigError, SigningKeyError) as error:
        return _fail(str(error), EXIT_USAGE)
    from planner.service.rehearsal import RehearsalOptions, rehearse
    from planner.service.wiring import write_mission_files

    out = Path(args.out)
    journal = Path(args.journal) if args.journal else out / "journal.sqlite"
    # a rehearsal's journal is disposable, like its summary: a rerun into the same folder
    # starts a new one (hazfleet run never overwrites a journal: it may be resumed)
    if journal.exists():
        from planner.mission.journal import JournalReader

        try:
            with JournalReader(journal) as old:
                command = old.meta.get("command")
        except JournalError:
            command = None
        if command != "rehearse":
            return _fail(f"{journal}: exists and is not a rehearsal's journal; choose another "
                         "--journal or --out", EXIT_USAGE)
    for stale in journal_files(journal):
        stale.unlink(missing_ok=True)
    monitor = args.monitor or ("tui" if sys.stdout.isatty() else "none")
    opts = RehearsalOptions(
        seed=args.seed, strategy=args.strategy, speedup=args.speedup, loss=args.loss,
        monitor=monitor,
        # where `run` listens and `monitor` looks, unless given or taken (then a free port)
        zenoh_listen=tuple(bus_cfg.listen) if bus_cfg and args.zenoh_listen
        else (default_or_free_endpoint(),),
        zenoh_connect=tuple(bus_cfg.connect) if bus_cfg and bus_cfg.connect else None,
        zenoh_auth=bus_cfg.auth if bus_cfg else None, zenoh_tls=bus_cfg.tls if bus_cfg else None,
        zenoh_insecure=bool(bus_cfg and bus_cfg.insecure),
        journal=journal, journal_sync=args.journal_sync, signing=signing,
        preflight=not args.skip_preflight)
    if monitor == "none":
        print(f"rehearsing {scenario.name} (seed {args.seed}, {args.strategy}, "
              f"speedup {args.speedup:g}x, loss {args.loss:g}); journal {journal}", flush=True)
    elif opts.zenoh_listen[0] != DEFAULT_ENDPOINT:  # the dashboard hides the bus line
        print(f"bus: {opts.zenoh_listen[0]} ({DEFAULT_ENDPOINT} is taken or not asked for): "
              f"{_watch_hint(opts.zenoh_listen[0], opts.zenoh_auth)}", file=sys.stderr,
              flush=True)
    try:
        result, signum = _run_stoppable(lambda stop: rehearse(
            scenario, opts, on_start=_announce if monitor == "none" else None, stop=stop))
    except (BusError, PlannerError, OSError) as error:
        return _fail(str(error), EXIT_FAILED)
    summary_path, rounds_path = write_mission_files(out, result.summary, result.rows)
    s = result.summary
    if signum is not None:
        print(f"interrupted in {s.get('stopped_in', '?')}: {s['rounds']} round(s) closed; "
              f"wrote {summary_path}, {rounds_path} and {journal}", flush=True)
        return EXIT_SIGNAL[signum]
    print(f"mission ended after round {s['termination_round']}: "
          f"{'cleared' if s['cleared'] else 'not cleared'}; cumulative hazard "
          f"{s['cumulative_hazard']:.1f}, cleaning rate {s['cleaning_rate']:.1f}, final MAE "
          f"{s['final_mae']:.3f}; retries {s['retries']}, readings lost {s['readings_lost']}, "
          f"vehicles lost {s['vehicles_lost']}; {result.wall_s:.1f} s")
    if signing is not None:
        print(signing_line(_Totals(s["signing"])), flush=True)
    print(f"wrote {summary_path}, {rounds_path} and {journal}", flush=True)
    return EXIT_OK


class _Totals:
    """A summary's ``"signing"`` dict seen as counters (for :func:`signing_line`)."""

    def __init__(self, body: dict[str, Any]) -> None:
        self.__dict__.update({k: v for k, v in body.items() if isinstance(v, int)})


def _watch_hint(endpoint: str, auth: Any) -> str:
    """The monitor command that finds a planner listening on ``endpoint``."""
    where = "" if endpoint == DEFAULT_ENDPOINT else f" --zenoh-connect {endpoint}"
    who = " --zenoh-user NAME" if auth is not None else ""
    return f"watch with: hazfleet monitor{where}{who}"


def _announce(service: Any, _fleet: Any, bus_cfg: Any) -> None:
    print(f"bus: {', '.join(bus_cfg.listen)} ({_watch_hint(bus_cfg.listen[0], bus_cfg.auth)})",
          flush=True)
    service.add_listener(_print_round)


def _print_round(kind: str, info: dict[str, Any]) -> None:
    if kind == "preflight":
        from planner.service.preflight_cli import format_table

        table = info["table"]
        print(format_table(table) + "\npreflight: "
              + ("every check passed" if table.ok else "FAILED: nothing flown"), flush=True)
    elif kind == "round_closed":
        rec = info["record"]
        print(f"round {rec.round}: {len(rec.readings)} readings, {len(rec.reports)} "
              f"reports, {rec.sites_resolved_belief} sites resolved", flush=True)


# ----------------------------------------------------------------------------- run


def run_command(args: argparse.Namespace) -> int:
    from fleet_link.endpoint import parse_connection_string
    from planner.mission.data import MissionConfig
    from planner.mission.journal import unused_journal
    from planner.mission.replay import restore
    from planner.service.config import ServiceConfig
    from planner.service.wiring import chain_key

    machine = None
    said: list[str] = []  # what the resume has to say of the journal, once it goes on
    try:
        for url in args.connect:
            parse_connection_string(url)
        if not args.time_scale >= 1.0:
            raise ScenarioError(f"--time-scale must be >= 1, got {args.time_scale:g}")
        if args.accept_lost_tail and not args.resume:
            raise ScenarioError("--accept-lost-tail goes with --resume JOURNAL")
        signing = signing_config_from_args(args, wall_clock=time.time)
        if args.resume:
            restored = restore(args.resume, key=chain_key(signing),
                               accept_lost_tail=args.accept_lost_tail)
            machine, meta = restored.machine, restored.meta
            if restored.evidence.error:  # a lost tail, accepted: say what is gone
                said.append(f"{restored.evidence.error}; going on without them "
                            "(--accept-lost-tail)")
            if restored.evidence.note:
                said.append(f"note: {restored.evidence.note}")
            if machine.config.stop_rule != "belief":
                raise ScenarioError(f"{args.resume} is a {meta.get('command', 'rehearsal')}'s "
                                    "journal (its stop rule is the simulator's truth): "
                                    "hazfleet run resumes only what hazfleet run started")
            scenario = machine.scenario
            if args.scenario is not None and load_scenario(args.scenario) != scenario:
                raise ScenarioError(f"{args.scenario} is not the scenario {args.resume} "
                                    "recorded")
            mc: MissionConfig = machine.config
            world = meta.get("world_sysid") if args.world_sysid is None else args.world_sysid
            cfg = ServiceConfig(mission=mc, world_sysid=(world or None) if mc.world else None,
                                world_required=False, discovery_timeout_s=args.discovery_timeout)
            journal_path = Path(args.resume)
        else:
            if args.scenario is None:
                raise ScenarioError("a SCENARIO file is needed (or --resume JOURNAL)")
            scenario = load_scenario(args.scenario)
            world = 250 if args.world_sysid is None else args.world_sysid
            cfg = ServiceConfig(mission=MissionConfig(strategy=args.strategy, seed=args.seed,
                                                      time_scale=args.time_scale,
                                                      preflight=not args.skip_preflight),
                                world_sysid=world or None, world_required=False,
                                discovery_timeout_s=args.discovery_timeout)
            journal_path = Path(args.journal) if args.journal else \
                Path(args.out) / "journal.sqlite"
            if journal_path.exists() and journal_path.stat().st_size > 0 \
                    and not unused_journal(journal_path):
                raise ScenarioError(f"{journal_path}: a journal is already there; resume it "
                                    "with --resume, or choose another --journal or --out")
        bus_cfg = bus_config_from_args(args, scenario.name, "peer")
    except JournalEvidenceError as error:  # the chain breaks, or the tail is lost
        return _fail(str(error), EXIT_FAILED)
    except JournalError as error:
        return _fail(str(error), EXIT_USAGE)
    except (ScenarioError, BusConfigError, PlannerError, SigningKeyError) as error:
        return _fail(str(error), EXIT_USAGE)
    except Exception as error:  # fleet_link's ConnectionStringError
        return _fail(str(error), EXIT_USAGE)
    for line in said:
        print(f"hazfleet: {args.resume}: {line}", file=sys.stderr, flush=True)
    try:
        (outcome, wall, links), signum = _run_stoppable(
            lambda stop: _run(scenario, args, cfg, bus_cfg, journal_path, machine, stop,
                              signing))
    except (BusError, PlannerError, OSError) as error:
        return _fail(str(error), EXIT_FAILED)
    from planner.service.wiring import link_signing_summary, write_mission_files

    out = Path(args.out)
    summary = {"scenario": scenario.name, "strategy": cfg.mission.strategy,
               "seed": cfg.mission.seed,
               "termination_round": outcome.termination_round, "finished": outcome.finished,
               "rounds": len(outcome.rounds), **outcome.counters,
               "journal": str(journal_path), "wall_seconds": round(wall, 3)}
    if signing is not None:
        summary["signing"] = link_signing_summary(links)
    if outcome.ended is None:
        summary.update(interrupted=True, stopped_in=outcome.stopped_in)
    rows = [belief_row(rec) for rec in outcome.rounds]
    names = scenario.site_names()
    if any(names):  # the team's named sites: the routes by name too
        rows = [{**row, **name_columns(row, names)} for row in rows]
    write_mission_files(out, summary, rows)
    if signum is not None:
        kept = f"journal {journal_path}; continue with --resume" if journal_path.exists() \
            else "no journal: the mission never began"
        print(f"interrupted in {outcome.stopped_in}: {len(outcome.rounds)} round(s) closed; "
              f"wrote {out} ({kept})", flush=True)
        return EXIT_SIGNAL[signum]
    if signing is not None:
        print(signing_line(_Totals(summary["signing"])), flush=True)
    if outcome.ended is not None and outcome.ended.error:
        return _fail(outcome.ended.error, EXIT_FAILED)
    print(f"mission ended after round {outcome.termination_round} "
          f"({'every site resolved' if outcome.finished else outcome.ended.reason}); "
          f"wrote {out}", flush=True)
    return EXIT_OK


async def _run(scenario: Any, args: argparse.Namespace, cfg: Any, bus_cfg: Any,
               journal_path: Path, machine: Any, stop: asyncio.Event,
               signing: Any = None) -> tuple[Any, float, list[Any]]:
    from planner.mission.replay import mission_meta
    from planner.service.config import site_positions
    from planner.service.wiring import (
        JournalSpec,
        chain_key,
        open_mission,
        run_until_stopped,
        unless_stopped,
    )

    wall0 = time.monotonic()
    if machine is not None:
        positions, meta = machine.positions_km, None  # appended to the resumed journal
    else:
        positions = site_positions(scenario, cfg.mission.seed)
        meta = mission_meta(scenario, positions, cfg.mission_config(), command="run",
                            world_sysid=cfg.world_sysid)
    journal = JournalSpec(journal_path, meta, args.journal_sync, " ".join(sys.argv[1:]),
                          chain_key(signing))
    async with open_mission(scenario, positions, args.connect, cfg, bus_cfg, journal=journal,
                            machine=machine, signing=signing) as service:
        print(f"bus: {bus_cfg.describe()}", flush=True)
        roles = await unless_stopped(service.discover(), stop)
        if roles is None:  # stopped while finding the fleet (a new journal is then removed)
            m = service.machine
            outcome = service.outcome(stopped_in=f"round {m.round}, finding the fleet")
            return outcome, time.monotonic() - wall0, service.links
        print("fleet: " + ", ".join(f"{r.name}=sysid {r.sysid}" for r in roles), flush=True)
        if service.resuming:
            m = service.machine
            print(f"resuming {journal_path} in round {m.round} ({m.stage.value})", flush=True)
        service.add_listener(_print_round)
        outcome = await run_until_stopped(service, stop)
        await asyncio.sleep(0.3)  # let subscribers get the last messages
    return outcome, time.monotonic() - wall0, service.links


# ----------------------------------------------------------------------------- replay


def replay_command(args: argparse.Namespace) -> int:
    from planner.mission.replay import replay, rounds_summary
    from planner.service.wiring import chain_key

    try:
        signing = signing_config_from_args(args, wall_clock=time.time)
        result = replay(args.journal, key=chain_key(signing))
    except SigningKeyError as error:
        return _fail(str(error), EXIT_USAGE)
    except JournalError as error:
        return _fail(str(error), EXIT_USAGE)
    evidence = result.evidence
    if evidence.note:
        sys.stderr.write(f"hazfleet: {args.journal}: note: {evidence.note}\n")
        sys.stderr.flush()
    if args.json:
        body = rounds_summary(result.machine)
        body.update(ok=result.ok, events=result.events, actions_checked=result.actions_checked,
                    unrecorded_tail=result.unrecorded_tail,
                    chain={"present": evidence.chained, "checked": evidence.checked,
                           "algorithm": evidence.algorithm, "rows": evidence.rows,
                           "head_event": evidence.head.events if evidence.head else None})
        if result.divergence is not None:
            body["divergence"] = result.divergence.describe()
        if evidence.error:
            body["evidence_error"] = evidence.error
        print(json.dumps(body))
    if not result.ok:
        return _fail(f"{args.journal}: {result.problem()}", EXIT_FAILED)
    if not args.json:
        m = result.machine
        state = ("finished" if m.ended.finished else m.ended.reason) if m.ended else \
            f"in progress (round {m.round}, {m.stage.value})"
        tail = (f"; the actions of events row(s) {', '.join(map(str, result.unrecorded_tail))} "
                "were never written (the planner stopped first)") if result.unrecorded_tail else ""
        chain = f"; {evidence.summary()}" if evidence.chained else ""
        print(f"{args.journal}: {result.events} events, {result.actions_checked} actions "
              f"replayed identically; {len(m.records)} round(s) closed; mission {state}"
              f"{chain}{tail}")
    return EXIT_OK


__all__ = ["register", "run_command", "rehearse_command", "replay_command"]
