"""``hazfleet run`` (drive existing vehicles) and ``hazfleet rehearse`` (the one-command SITL mission).

Both print one line per round and a summary to stdout, write ``DIR/summary.json``
and ``DIR/rounds.csv``, and exit 0 when the mission ends (cleared, or at T).
A bad scenario or option: one line on stderr, exit 2. A fleet that cannot be
found or driven: one line on stderr, exit 1.
"""

from __future__ import annotations

import argparse
import asyncio
import csv
import io
import json
import logging
import sys
import time
from pathlib import Path
from typing import Any

from planner.bus import BusConfigError, BusError, add_zenoh_arguments, bus_config_from_args
from planner.errors import PlannerError, ScenarioError
from planner.scenario import load_scenario
from planner.service import REHEARSAL_SPEEDUP as DEFAULT_SPEEDUP
from planner.strategies import STRATEGIES

log = logging.getLogger(__name__)

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


def _fail(line: str, code: int) -> int:
    sys.stderr.write(f"hazfleet: {line}\n")
    sys.stderr.flush()
    return code


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", metavar="SCENARIO", help="scenario TOML file")
    p.add_argument("--seed", type=int, default=0, metavar="N",
                   help="run seed: site layout, solver seeds (and the sim's world) (default 0)")
    p.add_argument("--strategy", default="bucb", choices=sorted(STRATEGIES), metavar="NAME",
                   help=f"sensing strategy ({', '.join(sorted(STRATEGIES))}; default bucb)")


def register(sub: argparse._SubParsersAction) -> None:
    run_p = sub.add_parser(
        "run", help="run a mission on existing vehicles (real, SITL or hazfleet sim)",
        description="Plan every round, send the missions to the vehicles over MAVLink, gather "
        "their readings and reports, and publish the mission's state on Zenoh. Vehicles are "
        "matched to the scenario's roles by HEARTBEAT kind (multicopters uav1.., rovers ugv1.., "
        "by sysid). The mission ends when every site is resolved in the belief, or at T.")
    _common(run_p)
    run_p.add_argument("--connect", action="append", required=True, metavar="URL",
                       help="MAVLink connection (udpin:HOST:PORT or udpout:HOST:PORT; repeatable)")
    run_p.add_argument("--time-scale", type=float, default=1.0, metavar="X",
                       help="vehicle seconds per real second (a simulator's speedup; default 1)")
    run_p.add_argument("--world-sysid", type=int, default=250, metavar="N",
                       help="step a simulator world component with this sysid when one "
                       "heartbeats (default 250; 0: never)")
    run_p.add_argument("--discovery-timeout", type=float, default=10.0, metavar="S",
                       help="how long to wait for the fleet's heartbeats (default 10 s)")
    run_p.add_argument("--out", default="out/run", metavar="DIR",
                       help="where summary.json and rounds.csv go (default out/run)")
    add_zenoh_arguments(run_p)
    run_p.set_defaults(func=run_command)

    reh = sub.add_parser(
        "rehearse", help="rehearse a whole mission in SITL: simulated fleet, planner, bus",
        description="Start the scenario's simulated fleet, the planner service and the Zenoh "
        "bus in one process, run the mission until every hazard is below h_safe (or T), show a "
        "live view, and write DIR/summary.json (the headless engine's metrics, retries, lost "
        "readings) and DIR/rounds.csv.")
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
    add_zenoh_arguments(reh)
    reh.set_defaults(func=rehearse_command)


# ----------------------------------------------------------------------------- rehearse


def rehearse_command(args: argparse.Namespace) -> int:
    try:
        scenario = load_scenario(args.scenario)
        if not 1.0 <= args.speedup <= 1000.0:
            raise ScenarioError(f"--speedup must be in 1..1000, got {args.speedup:g}")
        if not 0.0 <= args.loss < 1.0:
            raise ScenarioError(f"--loss must be in [0, 1), got {args.loss:g}")
        bus_cfg = bus_config_from_args(args, scenario.name, "peer") \
            if (args.zenoh_listen or args.zenoh_connect) else None
    except (ScenarioError, BusConfigError) as error:
        return _fail(str(error), EXIT_USAGE)
    from planner.rehearsal import RehearsalOptions, rehearse, write_outputs

    monitor = args.monitor or ("tui" if sys.stdout.isatty() else "none")
    opts = RehearsalOptions(
        seed=args.seed, strategy=args.strategy, speedup=args.speedup, loss=args.loss,
        monitor=monitor,
        zenoh_listen=tuple(bus_cfg.listen) if bus_cfg and bus_cfg.listen else None,
        zenoh_connect=tuple(bus_cfg.connect) if bus_cfg and bus_cfg.connect else None)
    if monitor == "none":
        print(f"rehearsing {scenario.name} (seed {args.seed}, {args.strategy}, "
              f"speedup {args.speedup:g}x, loss {args.loss:g})", flush=True)
    try:
        result = asyncio.run(rehearse(scenario, opts, on_start=_announce if monitor == "none"
                                      else None))
    except KeyboardInterrupt:
        return _fail("interrupted", EXIT_FAILED)
    except (BusError, PlannerError, OSError) as error:
        return _fail(str(error), EXIT_FAILED)
    summary_path, rounds_path = write_outputs(result, args.out)
    s = result.summary
    print(f"mission ended after round {s['termination_round']}: "
          f"{'cleared' if s['cleared'] else 'not cleared'}; cumulative hazard "
          f"{s['cumulative_hazard']:.1f}, cleaning rate {s['cleaning_rate']:.1f}, final MAE "
          f"{s['final_mae']:.3f}; retries {s['retries']}, readings lost {s['readings_lost']}, "
          f"vehicles lost {s['vehicles_lost']}; {result.wall_s:.1f} s")
    print(f"wrote {summary_path} and {rounds_path}", flush=True)
    return EXIT_OK


def _announce(service: Any, _fleet: Any, bus_cfg: Any) -> None:
    print(f"bus: {', '.join(bus_cfg.listen)} (watch with: hazfleet monitor --zenoh-connect "
          f"{bus_cfg.listen[0]})", flush=True)

    def on_event(kind: str, info: dict[str, Any]) -> None:
        if kind == "round_closed":
            rec = info["record"]
            print(f"round {rec.round}: {len(rec.readings)} readings, {len(rec.reports)} "
                  f"reports, {rec.sites_resolved_belief} sites resolved", flush=True)

    service.add_listener(on_event)


# ----------------------------------------------------------------------------- run


def run_command(args: argparse.Namespace) -> int:
    try:
        scenario = load_scenario(args.scenario)
        if not args.time_scale >= 1.0:
            raise ScenarioError(f"--time-scale must be >= 1, got {args.time_scale:g}")
        bus_cfg = bus_config_from_args(args, scenario.name, "peer")
        from fleet_link.link import parse_connection_string

        for url in args.connect:
            parse_connection_string(url)
    except (ScenarioError, BusConfigError) as error:
        return _fail(str(error), EXIT_USAGE)
    except Exception as error:  # fleet_link's ConnectionStringError
        return _fail(str(error), EXIT_USAGE)
    try:
        outcome, wall = asyncio.run(_run(scenario, args, bus_cfg))
    except KeyboardInterrupt:
        return _fail("interrupted", EXIT_FAILED)
    except (BusError, PlannerError, OSError) as error:
        return _fail(str(error), EXIT_FAILED)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {"scenario": scenario.name, "strategy": args.strategy, "seed": args.seed,
               "termination_round": outcome.termination_round, "finished": outcome.finished,
               "rounds": len(outcome.rounds), **outcome.counters, "wall_seconds": round(wall, 3)}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    rows = [run_row(rec) for rec in outcome.rounds]
    buf = io.StringIO()
    if rows:
        writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    (out / "rounds.csv").write_text(buf.getvalue(), encoding="utf-8")
    print(f"mission ended after round {outcome.termination_round} "
          f"({'every site resolved' if outcome.finished else 'T reached'}); wrote {out}")
    return EXIT_OK


def run_row(rec: Any) -> dict[str, Any]:
    """rounds.csv of ``hazfleet run``: the RoundTrace columns that need no ground truth."""
    from planner.headless import routes_text

    sensed = {r.site for r in rec.readings}
    visited = sensed | {s for r in rec.cleaning_plan.routes for s in r.sites}
    return {
        "round": rec.round, "mean_variance": rec.mean_variance, "sites_sensed": len(sensed),
        "sensing_ratio": len(sensed) / len(visited) if visited else 0.0,
        "sites_resolved": rec.sites_resolved_belief,
        "sensing_objective": rec.sensing_plan.objective,
        "sensing_feasible": rec.sensing_plan.feasible,
        "cleaning_objective": rec.cleaning_plan.objective,
        "cleaning_feasible": rec.cleaning_plan.feasible,
        "sensing_routes": routes_text(rec.sensing_plan),
        "cleaning_routes": routes_text(rec.cleaning_plan),
        "readings": len(rec.readings), "reports": len(rec.reports),
    }


async def _run(scenario: Any, args: argparse.Namespace, bus_cfg: Any) -> tuple[Any, float]:
    from fleet_link.link import open_link
    from planner.bus import PlannerBus
    from planner.service import PlannerService, ServiceConfig, site_positions

    wall0 = time.monotonic()
    cfg = ServiceConfig(strategy=args.strategy, seed=args.seed, time_scale=args.time_scale,
                        world_sysid=args.world_sysid or None, world_required=False,
                        discovery_timeout_s=args.discovery_timeout)
    links = []
    try:
        for url in args.connect:
            links.append(await open_link(url))
        with PlannerBus(bus_cfg) as bus:
            print(f"bus: {bus_cfg.describe()}", flush=True)
            service = PlannerService(scenario, site_positions(scenario, args.seed), links, cfg,
                                     bus=bus)
            try:
                roles = await service.discover()
                print("fleet: " + ", ".join(f"{r.name}=sysid {r.sysid}" for r in roles),
                      flush=True)
                outcome = await service.run()
                await asyncio.sleep(0.3)  # let subscribers get the last messages
            finally:
                service.close()
    finally:
        for link in links:
            await link.close()
    return outcome, time.monotonic() - wall0


__all__ = ["register", "run_command", "rehearse_command", "run_row", "DEFAULT_SPEEDUP"]
