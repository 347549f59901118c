"""Routing benchmark: the default sensing search beside the previous ones, against long PyVRP runs.

For each size (``--sizes``: 20 = scenario 1, 50 = scenario 2, 200, 500, 1000 = the
``missions/scenario*.toml`` of that many sites), at once:

* **instances**: the sensing and cleaning problems BUCB meets in headless runs of the
  search the scenario had before issue 28 (``BASELINES``), seeds
  ``--seed-start`` on (``--seeds``), every round (``--max-rounds``); cached in
  ``--cache`` by scenario and seeds. Of those the search takes (more sites offered than
  the exact solve's 13), ``--instances`` spread over the runs' rounds, early to late
  (sorted by round, the middle one of each equal stretch, swapped for one of another run
  where that brings in a run not yet represented); of the cleaning ones,
  ``--cleaning-instances``;
* **solves**: every sensing instance by the default (the scenario as it is, with
  ``--set``), by the previous default (``PREVIOUS``: ruin and recreate with one search
  and no polish on small instances) and by the search of before issue 28
  (``BASELINES``), from the seed the planner gave it (and that seed plus each of
  ``--seed-offsets``, the gaps over all the solves), one at a
  time on one solver thread: wall and CPU time, and the gap to the reference
  (ref - ours) / ref with the better of the two as the reference (never negative); with
  ``--exact-max-sites``, the gap to the optimum of sub-instances of that many sites;
* **the reference**: plain PyVRP (default parameters, no warm start) for
  ``--reference-seconds`` of CPU (not of wall clock: the machine is shared), seed 1,
  ``--jobs`` at a time, cached in ``--cache``;
* **the round**: the planner's four RoundPlanner steps in BUCB runs of each setting,
  ``--round-seeds`` seeds of ``--round-rounds`` rounds, the settings interleaved:
  the median wall and CPU time.

Usage::

    python benchmarks/routing.py [--sizes 50] [--instances 60] [--seeds 10]
        [--reference-seconds 10] [--jobs 2] [--seed-offsets 0,1,2,3]
        [--set SECTION[.TABLE].KEY=VALUE ...]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import pickle
import random
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import machine_speed  # noqa: E402  (benchmarks/, on the path as this script's folder)
import pyvrp  # noqa: E402

import planner.core as core  # noqa: E402
from hazmodel.errors import ScenarioError  # noqa: E402
from hazmodel.routing import CleaningSettings  # noqa: E402
from hazmodel.scenario import load_scenario, parse_overrides  # noqa: E402
from planner.experiment.headless import run_episode  # noqa: E402
from planner.routing.cleaning import cleaning_instance, solve_cleaning  # noqa: E402
from planner.routing.problems import SensingProblem  # noqa: E402
from planner.routing.sensing import solve_sensing  # noqa: E402
from planner.routing.sensing_instance import sensing_instance  # noqa: E402
from planner.routing.starts import Seeded  # noqa: E402

MISSIONS = ROOT / "missions"
ROUND_STEPS = ("sensing_plan", "ingest_readings", "cleaning_plan", "ingest_reports")


@dataclass
class Captured:
    """One solve as the planner made it: the problem and the rest of its call (the
    settings with the solve's seed, :class:`~planner.routing.starts.Seeded`, and the
    round)."""

    problem: Any
    args: tuple
    kwargs: dict
    seed: int  # the run it came from
    round: int


def capture(scenario, seeds, strategy: str = "bucb", cpu: list[float] | None = None,
            ) -> tuple[list, list, list[float]]:
    """Every sensing and cleaning solve of these runs, and every round's planner time (s,
    wall clock; its CPU time appended to ``cpu`` if given)."""
    sensing: list[Captured] = []
    cleaning: list[Captured] = []
    real_s, real_c = core.solve_sensing, core.solve_cleaning
    rounds: list[float] = []
    state = {"seed": 0, "round": {}, "cpu": {}}

    def grab(store, real):
        def solve(problem, *args, **kwargs):
            r = args[1] if len(args) > 1 else kwargs.get("round_index", 0)
            store.append(Captured(problem, args, kwargs, state["seed"], r))
            return real(problem, *args, **kwargs)
        return solve

    originals = {name: getattr(core.RoundPlanner, name) for name in ROUND_STEPS}

    def timed(name):
        real = originals[name]

        def step(self, round_index, *args, **kwargs):
            t0, c0 = time.perf_counter(), time.process_time()
            out = real(self, round_index, *args, **kwargs)
            for key, now, then in (("round", time.perf_counter(), t0),
                                   ("cpu", time.process_time(), c0)):
                per = state[key]
                per[round_index] = per.get(round_index, 0.0) + now - then
            return out
        return step

    core.solve_sensing, core.solve_cleaning = grab(sensing, real_s), grab(cleaning, real_c)
    for name in ROUND_STEPS:
        setattr(core.RoundPlanner, name, timed(name))
    try:
        for seed in seeds:
            state["seed"], state["round"], state["cpu"] = seed, {}, {}
            run_episode(scenario, strategy, seed)
            rounds.extend(state["round"].values())
            if cpu is not None:
                cpu.extend(state["cpu"].values())
    finally:
        core.solve_sensing, core.solve_cleaning = real_s, real_c
        for name, fn in originals.items():
            setattr(core.RoundPlanner, name, fn)
    return sensing, cleaning, rounds


# --- exact optimum by enumeration (small instances only) ------------------------------


def _held_karp(dist: np.ndarray) -> np.ndarray:
    """Shortest depot tour length through every subset of clients (index 0 = depot)."""
    n = len(dist) - 1
    full = 1 << n
    best = np.full((full, n), np.inf)
    for j in range(n):
        best[1 << j, j] = dist[0, j + 1]
    for mask in range(1, full):
        row = best[mask]
        if not np.isfinite(row).any():
            continue
        for j in range(n):
            if not mask >> j & 1 or not np.isfinite(row[j]):
                continue
            rest = ~mask & (full - 1)
            k = rest
            while k:
                low = k & -k
                nxt = low.bit_length() - 1
                cand = row[j] + dist[j + 1, nxt + 1]
                new = mask | low
                if cand < best[new, nxt]:
                    best[new, nxt] = cand
                k ^= low
    tours = np.zeros(full)
    for mask in range(1, full):
        tours[mask] = min(best[mask, j] + dist[j + 1, 0] for j in range(n) if mask >> j & 1)
    return tours


def _points(problem, sites):
    depot = np.asarray(problem.depot_km, float)
    pts = np.vstack([depot, problem.positions_km[sites]])
    return np.sqrt(((pts[:, None] - pts[None]) ** 2).sum(-1))


def exact_sensing(problem: SensingProblem) -> float:
    sites = np.flatnonzero(problem.values > 0)
    tours = _held_karp(_points(problem, sites))
    masks = np.arange(len(tours))
    value = np.array([problem.values[sites[[j for j in range(len(sites)) if m >> j & 1]]].sum()
                      for m in masks])
    ok = tours <= problem.max_distance_km + 1e-9
    net = np.where(ok, value - problem.cost_per_km * tours, -np.inf)
    net[0] = 0.0
    n_veh = len(problem.vehicles)
    if n_veh != 2:
        raise ValueError("exact sensing is written for two UAVs")
    best = 0.0
    order = np.argsort(-net)
    good = [m for m in order if np.isfinite(net[m])]
    for a in good:
        if net[a] * 2 <= best:
            break
        for b in good:
            if net[a] + net[b] <= best:
                break
            if a & b == 0:
                best = max(best, net[a] + net[b])
                break
    return float(best)


def shrink(problem: SensingProblem, n_sites: int, rng: random.Random) -> SensingProblem:
    """The same instance restricted to ``n_sites`` of its offered sites (for exact solves)."""
    live = np.flatnonzero(problem.values > 0)
    keep = sorted(rng.sample(list(live), min(n_sites, len(live))))
    return SensingProblem(problem.positions_km[keep], problem.values[keep], problem.vehicles,
                          problem.max_distance_km, problem.cost_per_km)


def gap(ours: float, ref: float) -> float:
    ref = max(ref, ours)
    return 0.0 if ref <= 0 else (ref - ours) / ref


# --- the reference: plain PyVRP for a fixed time, cached ------------------------------


def problem_key(problem, seconds: float, seed: int) -> str:
    """A digest of everything that defines the instance, the time and the seed."""
    h = hashlib.sha256()
    h.update(type(problem).__name__.encode())
    h.update(np.ascontiguousarray(problem.positions_km, dtype=float).tobytes())
    if isinstance(problem, SensingProblem):
        h.update(np.ascontiguousarray(problem.values, dtype=float).tobytes())
        extra = (problem.vehicles, problem.max_distance_km, problem.cost_per_km)
    else:
        h.update(np.ascontiguousarray(problem.mu, dtype=float).tobytes())
        extra = (problem.vehicles, problem.capacity, problem.unit_removal, problem.cost_per_km,
                 problem.copy_prize)
    h.update(repr((extra, problem.depot_km, float(seconds), int(seed))).encode())
    return h.hexdigest()[:32]


class MaxCPU:
    """A PyVRP stop after ``seconds`` of this process's CPU time from its first call."""

    def __init__(self, seconds: float):
        self.seconds, self.t0 = seconds, None

    def __call__(self, best_cost) -> bool:
        if self.t0 is None:
            self.t0 = time.process_time()
        return time.process_time() - self.t0 > self.seconds


def reference(problem, seconds: float, seed: int = 1) -> tuple[float, bool, int]:
    """Plain PyVRP (default parameters, no warm start) for ``seconds`` of CPU.

    Returns the objective, feasibility and the iterations PyVRP made."""
    if isinstance(problem, SensingProblem):
        instance = sensing_instance(problem)
    else:
        instance = cleaning_instance(problem, CleaningSettings(), warm_start=False)
    if instance is None:
        return 0.0, True, 0
    result = pyvrp.solve(instance.data, MaxCPU(seconds), seed=seed, collect_stats=False)
    plan = instance.decode(result.best)
    return float(plan.objective), bool(plan.feasible), int(result.num_iterations)


def reference_key(problem, seconds: float) -> str:
    return problem_key(problem, seconds, 1) + "-cpu"


def _reference_job(job: tuple) -> tuple[str, dict]:
    key, problem, seconds = job
    t0 = time.process_time()
    objective, feasible, iters = reference(problem, seconds)
    return key, {"objective": objective, "feasible": feasible, "iterations": iters,
                 "cpu": time.process_time() - t0, "load": os.getloadavg()[0]}


def references(problems: list, seconds: float, cache: Path, workers: int) -> dict[str, dict]:
    """The reference of each problem, from the cache or solved (``workers`` at a time)."""
    cache.mkdir(parents=True, exist_ok=True)
    out: dict[str, dict] = {}
    todo: dict[str, Any] = {}
    for problem in problems:
        key = reference_key(problem, seconds)
        path = cache / f"{key}.json"
        if path.exists():
            out[key] = json.loads(path.read_text())
        else:
            todo[key] = problem
    if todo:
        print(f"reference solves: {len(todo)} to run ({len(out)} cached), about "
              f"{len(todo) * seconds / max(workers, 1) / 60:.1f} min of CPU each of {workers}",
              flush=True)
        with ProcessPoolExecutor(max_workers=max(workers, 1)) as pool:
            for key, res in pool.map(_reference_job, [(k, p, seconds) for k, p in todo.items()]):
                tmp = cache / f"{key}.json.tmp"
                tmp.write_text(json.dumps(res))
                tmp.replace(cache / f"{key}.json")
                out[key] = res
    return out


def ours(item: Captured):
    solve = solve_sensing if isinstance(item.problem, SensingProblem) else solve_cleaning
    return solve(item.problem, *item.args, **item.kwargs)


# --- sizes, previous defaults, instances ----------------------------------------------

FILES = {20: "scenario1.toml", 50: "scenario2.toml", 200: "scenario200.toml",
         500: "scenario500.toml", 1000: "scenario1000.toml"}
_PYVRP_LARGE = {"solver": "pyvrp", "starts": 1, "drop_add": False, "penalty_scale": 0.0,
                "history_length": 100, "penalty_updates": 500}
#: the sensing search each size had before issue 28 (1,000 sites: 500's, as the issue
#: tried it; the team-orienteering search did not finish a run there)
BASELINES: dict[int, dict] = {
    20: {"solver": "ils"}, 50: {"solver": "ils"},
    200: {**_PYVRP_LARGE, "iterations": 1500}, 500: {**_PYVRP_LARGE, "iterations": 750},
    1000: {**_PYVRP_LARGE, "iterations": 750}}


#: the sensing default before small instances ran two searches a start
#: and polished their plans (one search of all the iterations, as issue 28 left it)
PREVIOUS: dict = {"solver": "sisr", "small_starts": 1, "polish_max_sites": 0}
#: the rows of the table: the default, the previous default, before issue 28
SETTINGS = ("default", "previous", "before")


def scenarios(n: int, overrides: dict) -> dict[str, Any]:
    """The default, the previous default and the search of before issue 28 at ``n`` sites."""
    base = load_scenario(MISSIONS / FILES[n])
    default = base.with_overrides(**overrides) if overrides else base
    return {"default": default,
            "previous": base.with_overrides(routing={"sensing": PREVIOUS}),
            "before": base.with_overrides(routing={"sensing": BASELINES[n]})}


def cached_capture(scenario, seeds: range, cache: Path) -> tuple[list, list]:
    """The sensing and cleaning solves of BUCB's runs of ``scenario`` from ``seeds``."""
    digest = hashlib.sha256(
        (scenario.model_dump_json() + repr((seeds.start, seeds.stop))).encode()).hexdigest()
    path = cache / f"capture-{digest[:24]}.pkl"
    if path.exists():
        return pickle.loads(path.read_bytes())
    sensing, cleaning, _ = capture(scenario, seeds)
    cache.mkdir(parents=True, exist_ok=True)
    path.write_bytes(pickle.dumps((sensing, cleaning)))
    return sensing, cleaning


def spread(pool: list, k: int) -> list:
    """``k`` of ``pool`` sorted by (round, seed): the middle one of each equal stretch;
    then, while fewer runs are represented than ``k`` allows, a stretch whose pick shares
    its run with another pick takes instead its instance nearest the middle from a run
    not yet represented (early stretches first)."""
    pool = sorted(pool, key=lambda c: (c.round, c.seed))
    if len(pool) <= k:
        return pool
    edges = np.linspace(0, len(pool), k + 1).astype(int)
    picks = [(a + b) // 2 for a, b in zip(edges[:-1], edges[1:])]
    want = min(k, len({c.seed for c in pool}))
    for j, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
        seeds = [pool[i].seed for i in picks]
        if len(set(seeds)) >= want:
            break
        if seeds.count(pool[picks[j]].seed) < 2:
            continue
        others = [i for i in range(a, b) if pool[i].seed not in seeds]
        if others:
            picks[j] = min(others, key=lambda i: (abs(i - picks[j]), i))
    return [pool[i] for i in picks]


def searched(item: Captured) -> bool:
    """Whether the search (not the exact solve, not nothing) takes this sensing instance."""
    inst = sensing_instance(item.problem)
    return inst is not None and inst.data.num_clients > 13


def with_settings(item: Captured, settings, offset: int = 0) -> Captured:
    """The same solve with another solver's settings, from the seed the planner gave it
    (plus ``offset``: the same instance from other seeds)."""
    solve = item.args[0]
    return Captured(item.problem, (Seeded(settings, solve.seed + offset), *item.args[1:]),
                    item.kwargs, item.seed, item.round)


def timed(items: list[Captured]) -> dict:
    """Each item solved once: wall and CPU seconds, objectives (every plan feasible)."""
    wall, cpu, objectives = [], [], []
    with machine_speed.one_solver_thread():
        for item in items:
            t0, c0 = time.perf_counter(), time.process_time()
            plan = ours(item)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
            assert plan.feasible, f"infeasible plan (seed {item.seed}, round {item.round})"
            objectives.append(plan.objective)
    return {"wall": wall, "cpu": cpu, "objectives": objectives}


def gaps(objectives: list[float], problems: list, refs: dict, seconds: float) -> list[float]:
    out = []
    for o, p in zip(objectives, problems):
        ref = refs[reference_key(p, seconds)]
        out.append(gap(o, ref["objective"] if ref["feasible"] else -np.inf))
    return out


def exact_gaps(items: list[Captured], settings, sites: int) -> list[float]:
    """The gap of ``settings``' search to the optimum on a sub-instance of ``sites``."""
    out = []
    for i, item in enumerate(items):
        small = shrink(item.problem, sites, random.Random(i))
        solve = Seeded(settings.model_copy(update={"exact_max_sites": 0}), 1)
        out.append(gap(solve_sensing(small, solve).objective, exact_sensing(small)))
    return out


def round_times(settings: dict, seeds: int, rounds: int) -> dict[str, tuple[list, list]]:
    """The planner's round in BUCB runs of each setting, interleaved: (wall, CPU) lists."""
    out: dict[str, tuple[list, list]] = {name: ([], []) for name in settings}
    for seed in range(seeds):
        for name, sc in settings.items():
            cpu: list[float] = []
            _, _, wall = capture(sc.with_overrides(run={"max_rounds": rounds}), [seed],
                                 cpu=cpu)
            out[name][0].extend(wall)
            out[name][1].extend(cpu)
    return out


def ms(values: list[float]) -> str:
    return f"{1000 * statistics.median(values):.0f}" if values else "-"
def pct(values: list[float]) -> str:
    return f"{100 * np.mean(values):.3f}% ({100 * max(values):.3f}%)" if values else "-"


def measure(n: int, args, overrides: dict) -> dict:
    """One size: instances, both searches' solves, the cleaning solves, the rounds."""
    settings = scenarios(n, overrides)
    t0 = time.perf_counter()
    sensing, cleaning = cached_capture(settings["before"], range(args.seed_start,
                                                       args.seed_start + args.seeds),
                                       args.cache)
    sens = spread([c for c in sensing if searched(c)], args.instances)
    clean = spread([c for c in cleaning if c.problem.copies], args.cleaning_instances)
    row: dict[str, Any] = {"n": n, "sens": sens, "clean": clean, "runs": args.seeds,
                           "seeds": len({c.seed for c in sens}),
                           "rounds_span": (sens[0].round, sens[-1].round) if sens else (0, 0)}
    for name, sc in settings.items():
        row[name] = timed([with_settings(c, sc.routing.sensing, off)
                           for off in args.offsets for c in sens])
        if args.exact_max_sites:
            row[name]["exact"] = exact_gaps(sens, sc.routing.sensing, args.exact_max_sites)
    row["cleaning"] = timed(clean)
    row["rounds"] = round_times(settings, args.round_seeds, args.round_rounds)
    row["load"] = os.getloadavg()[0]
    print(f"{n} sites: {len(sens)} sensing instances ({row['seeds']} seeds, rounds "
          f"{row['rounds_span'][0]}-{row['rounds_span'][1]}), {len(clean)} cleaning, in "
          f"{time.perf_counter() - t0:.0f} s (load {row['load']:.1f})", flush=True)
    return row


def report(rows: list[dict], refs: dict, args) -> None:
    s = args.reference_seconds
    print(f"\n| sites | sensing search | round median, ms (CPU) | sensing solve, ms (CPU) | "
          f"sensing gap mean (worst) | exact {args.exact_max_sites}-site gap | cleaning solve, "
          f"ms (CPU) | cleaning gap mean (worst) |")
    print("|---|---|---|---|---|---|---|---|")
    for row in rows:
        problems = [c.problem for c in row["sens"]] * len(args.offsets)
        cg = gaps(row["cleaning"]["objectives"], [c.problem for c in row["clean"]], refs, s)
        for name in SETTINGS:
            r, (wall, cpu) = row[name], row["rounds"][name]
            label = {"default": "sisr (default)", "previous": "sisr, one search (previous)",
                     "before": f"{BASELINES[row['n']]['solver']} (before issue 28)"}[name]
            print(f"| {row['n']} | {label} | {ms(wall)} ({ms(cpu)}) | {ms(r['wall'])} "
                  f"({ms(r['cpu'])}) | {pct(gaps(r['objectives'], problems, refs, s))} | "
                  f"{pct(r.get('exact', []))} | {ms(row['cleaning']['wall'])} "
                  f"({ms(row['cleaning']['cpu'])}) | {pct(cg)} |")
    runs = ", ".join(f"{row['n']}: {row['runs']}" for row in rows)
    solves = f"; each solved from {len(args.offsets)} seeds (the planner's plus " \
        f"{args.seed_offsets})" if args.offsets != [0] else ""
    print(f"\nreference: plain PyVRP for {s:g} s of CPU (seed 1){solves}; instances from the "
          f"BUCB runs of before issue 28 from seed {args.seed_start} ({runs} runs); rounds from "
          f"{args.round_seeds} seeds x {args.round_rounds} rounds of each; load "
          f"{os.getloadavg()[0]:.1f}", flush=True)


def parser(sizes: str, instances: int) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default=sizes, help="site counts: " + ", ".join(map(str, FILES)))
    ap.add_argument("--instances", default=str(instances),
                    help="sensing instances per size (one number, or one per size)")
    ap.add_argument("--cleaning-instances", type=int, default=5)
    ap.add_argument("--seeds", default="10", help="BUCB runs per size (one, or one per size)")
    ap.add_argument("--seed-start", type=int, default=0)
    ap.add_argument("--reference-seconds", type=float, default=10.0, help="of CPU")
    ap.add_argument("--seed-offsets", default="0", help="solve every instance from the "
                    "planner's seed plus each of these (the gaps over all the solves)")
    ap.add_argument("--exact-max-sites", type=int, default=0)
    ap.add_argument("--round-seeds", type=int, default=2)
    ap.add_argument("--round-rounds", type=int, default=8)
    ap.add_argument("--jobs", type=int, default=1, help="reference solves at a time")
    ap.add_argument("--cache", type=Path, default=ROOT / "out" / "bench-cache")
    ap.add_argument("--set", action="append", default=[], dest="overrides",
                    metavar="SECTION[.TABLE].KEY=VALUE", help="change a key of the default")
    return ap


def run(ap: argparse.ArgumentParser, argv=None) -> int:
    args = ap.parse_args(argv)
    try:
        overrides = parse_overrides(args.overrides)
    except ScenarioError as exc:
        ap.error(str(exc))
    sizes = [int(s) for s in args.sizes.split(",")]
    if any(n not in FILES for n in sizes):
        ap.error(f"--sizes: each one of {', '.join(map(str, FILES))}")
    per = {k: [int(x) for x in getattr(args, k).split(",")] for k in ("instances", "seeds")}
    try:
        args.offsets = [int(x) for x in args.seed_offsets.split(",")]
    except ValueError:
        ap.error(f"--seed-offsets: integers separated by commas (got {args.seed_offsets!r})")
    print(f"load average {os.getloadavg()[0]:.2f} at the start", flush=True)
    print(machine_speed.describe(1), "(at the start)", flush=True)
    rows = []
    for i, n in enumerate(sizes):
        one = argparse.Namespace(**{**vars(args), **{k: v[min(i, len(v) - 1)]
                                                      for k, v in per.items()}})
        rows.append(measure(n, one, overrides))
    problems = [c.problem for row in rows for c in row["sens"] + row["clean"]]
    refs = references(problems, args.reference_seconds, args.cache, args.jobs)
    report(rows, refs, args)
    print(machine_speed.describe(1), "(at the end)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(run(parser("50", 60)))
