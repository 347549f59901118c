"""Routing benchmark: round time, solve time and objective gap of the sensing and cleaning VRPPs.

Instances are drawn as in the paper: the sensing and cleaning problems that
BUCB actually meets, captured from headless runs of scenario 1 (20 sites) and
scenario 2 (50 sites) at every round, each with what the planner passed with
it (its settings and its warm start, if any: the instance is solved exactly as
the planner solved it). The same runs time the planner's whole round (the four
:class:`~planner.core.RoundPlanner` steps: scoring and the sensing solve, the
belief update, the cleaning solve, the cleaning reports). For each sampled
instance the benchmark solves again with the planner's call, then with PyVRP
run for ``--reference-seconds`` (the paper's 30 s), and reports

* the median round time and the median solve time of our setting,
* the mean and worst objective gap to the reference, plain PyVRP with its
  default parameters and no warm start (gap = (ref - ours) / ref, with the
  better of the two as the reference, so a gap is never negative),
* on instances small enough (``--exact-max-sites``), the gap to the proven
  optimum from a brute-force subset enumeration with Held-Karp tours.

Our solves are timed first, one at a time; the reference solves run after
them, ``--jobs`` at a time (each a process; under load a MaxRuntime reference
does fewer iterations, which can only shrink the gaps: say so with the
figures). References are cached in ``--cache`` (default ``out/bench-cache``)
by instance, seconds and seed, so a rerun on the same instances costs nothing.

Usage::

    python benchmarks/routing.py [--instances 30] [--seeds 10] [--seed-start 0] [--reference-seconds 30]
        [--sizes 20,50] [--phases sensing,cleaning] [--jobs 2]
        [--set routing.sensing.solver=pyvrp --set routing.sensing.iterations=400 ...]

``--set SECTION[.TABLE].KEY=VALUE`` (repeatable, as ``hazfleet experiment --set``) changes a key
of the scenarios before the runs: the instances are then those the planner meets with
that setting, solved with it (new instances: new references, unless cached).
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
from pyvrp.stop import MaxRuntime  # noqa: E402

import planner.core as core  # noqa: E402
from hazmodel.errors import ScenarioError  # noqa: E402
from hazmodel.routing import CleaningSettings  # noqa: E402
from hazmodel.scenario import load_scenario, parse_overrides  # noqa: E402
from planner.experiment.headless import run_episode  # noqa: E402
from planner.routing.cleaning import cleaning_instance, solve_cleaning  # noqa: E402
from planner.routing.problems import CleaningProblem, SensingProblem  # noqa: E402
from planner.routing.sensing import solve_sensing  # noqa: E402
from planner.routing.sensing_instance import sensing_instance  # noqa: E402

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


def capture(scenario, seeds, strategy: str = "bucb") -> tuple[list, list, list[float]]:
    """Every sensing and cleaning solve of these runs, and every round's planner time (s)."""
    sensing: list[Captured] = []
    cleaning: list[Captured] = []
    real_s, real_c = core.solve_sensing, core.solve_cleaning
    rounds: list[float] = []
    state = {"seed": 0, "round": {}}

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
            t0 = time.perf_counter()
            out = real(self, round_index, *args, **kwargs)
            per = state["round"]
            per[round_index] = per.get(round_index, 0.0) + time.perf_counter() - t0
            return out
        return step

    core.solve_sensing, core.solve_cleaning = grab(sensing, real_s), grab(cleaning, real_c)
    for name in ROUND_STEPS:
        setattr(core.RoundPlanner, name, timed(name))
    try:
        for seed in seeds:
            state["seed"], state["round"] = seed, {}
            run_episode(scenario, strategy, seed)
            rounds.extend(state["round"].values())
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


def exact_cleaning(problem: CleaningProblem) -> float:
    """Optimum of our cleaning model: each UGV picks copies it may take (own or shared)."""
    copies = problem.copies
    sites = sorted({c.site for c in copies})
    col = {s: j for j, s in enumerate(sites)}
    tours = _held_karp(_points(problem, np.array(sites)))
    n_veh = len(problem.vehicles)
    if n_veh != 2:
        raise ValueError("exact cleaning is written for two UGVs")
    # per vehicle: the copy it would take at each site (at most one), its demand and value
    nets, shared_bits = [], 0
    for c in copies:
        if c.owner is None:
            shared_bits |= 1 << col[c.site]
    for v in range(n_veh):
        demand = np.zeros(len(sites))
        value = np.zeros(len(sites))
        for c in copies:
            if c.owner in (None, v):
                demand[col[c.site]], value[col[c.site]] = c.demand, c.value
        net = np.full(len(tours), -np.inf)
        for m in range(len(tours)):
            idx = [j for j in range(len(sites)) if m >> j & 1]
            if demand[idx].sum() <= problem.capacity + 1e-9:
                net[m] = value[idx].sum() - problem.cost_per_km * tours[m]
        net[0] = 0.0
        nets.append(net)
    best = 0.0
    order_a = [m for m in np.argsort(-nets[0]) if np.isfinite(nets[0][m])]
    order_b = [m for m in np.argsort(-nets[1]) if np.isfinite(nets[1][m])]
    top_b = nets[1][order_b[0]]
    for a in order_a:
        if nets[0][a] + top_b <= best:
            break
        for b in order_b:
            if nets[0][a] + nets[1][b] <= best:
                break
            if a & b & shared_bits == 0:
                best = max(best, nets[0][a] + nets[1][b])
                break
    return float(best)


def shrink(problem, n_sites: int, rng: random.Random):
    """The same instance restricted to ``n_sites`` of its offered sites (for exact solves)."""
    live = np.flatnonzero(problem.values > 0 if isinstance(problem, SensingProblem)
                          else problem.mu > 0)
    keep = sorted(rng.sample(list(live), min(n_sites, len(live))))
    pos = problem.positions_km[keep]
    if isinstance(problem, SensingProblem):
        return SensingProblem(pos, problem.values[keep], problem.vehicles,
                              problem.max_distance_km, problem.cost_per_km)
    return CleaningProblem(pos, problem.mu[keep], problem.vehicles, problem.capacity,
                           problem.unit_removal, problem.cost_per_km, problem.copy_prize)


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


def reference(problem, seconds: float, seed: int) -> tuple[float, bool, int]:
    """The paper's setting: plain PyVRP (default parameters, no warm start) for ``seconds``.

    Returns the objective, feasibility and the iterations PyVRP made."""
    if isinstance(problem, SensingProblem):
        instance = sensing_instance(problem)
    else:
        instance = cleaning_instance(problem, CleaningSettings(), warm_start=False)
    if instance is None:
        return 0.0, True, 0
    result = pyvrp.solve(instance.data, MaxRuntime(seconds), seed=seed, collect_stats=False)
    plan = instance.decode(result.best)
    return float(plan.objective), bool(plan.feasible), int(result.num_iterations)


def _reference_job(job: tuple) -> tuple[str, dict]:
    key, problem, seconds, seed = job
    objective, feasible, iters = reference(problem, seconds, seed)
    return key, {"objective": objective, "feasible": feasible, "iterations": iters,
                 "seconds": seconds, "load": os.getloadavg()[0]}


def references(jobs: list[tuple], cache: Path, workers: int) -> dict[str, dict]:
    """Reference results for (key, problem, seconds, seed) jobs, from the cache or solved."""
    cache.mkdir(parents=True, exist_ok=True)
    out: dict[str, dict] = {}
    todo = []
    for job in jobs:
        path = cache / f"{job[0]}.json"
        if path.exists():
            out[job[0]] = json.loads(path.read_text())
        elif job[0] not in {j[0] for j in todo}:
            todo.append(job)
    if todo:
        total = sum(j[2] for j in todo)
        print(f"reference solves: {len(todo)} to run ({len(out)} cached), "
              f"about {total / max(workers, 1) / 60:.1f} min with {workers} at a time",
              flush=True)
        with ProcessPoolExecutor(max_workers=max(workers, 1)) as pool:
            for key, res in pool.map(_reference_job, todo):
                tmp = cache / f"{key}.json.tmp"
                tmp.write_text(json.dumps(res))
                tmp.replace(cache / f"{key}.json")
                out[key] = res
    return out


def ours(item: Captured):
    solve = solve_sensing if isinstance(item.problem, SensingProblem) else solve_cleaning
    return solve(item.problem, *item.args, **item.kwargs)


def time_ours(label: str, items: list[Captured], exact=None, exact_sites: int = 0) -> dict:
    times, objectives, exact_gaps = [], [], []
    for i, item in enumerate(items):
        t0 = time.perf_counter()
        plan = ours(item)
        times.append(time.perf_counter() - t0)
        assert plan.feasible, f"{label}: infeasible plan on instance {i}"
        objectives.append(plan.objective)
        if exact is not None and exact_sites:
            small = shrink(item.problem, exact_sites, random.Random(i))
            settings = item.args[0] if item.args else item.kwargs["solve"]
            solve = solve_sensing if isinstance(small, SensingProblem) else solve_cleaning
            exact_gaps.append(gap(solve(small, settings).objective, exact(small)))
    return {"times": times, "objectives": objectives, "exact_gaps": exact_gaps}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instances", type=int, default=30, help="instances per size and phase")
    ap.add_argument("--reference-seconds", type=float, default=30.0)
    ap.add_argument("--exact-max-sites", type=int, default=10)
    ap.add_argument("--seeds", type=int, default=10, help="BUCB runs to capture instances from")
    ap.add_argument("--seed-start", type=int, default=0,
                    help="first BUCB seed (another sample: a check on seeds not tuned on)")
    ap.add_argument("--sizes", default="20,50", help="site counts: 20 (scenario 1), 50 (2)")
    ap.add_argument("--phases", default="sensing,cleaning")
    ap.add_argument("--jobs", type=int, default=1, help="reference solves at a time")
    ap.add_argument("--cache", type=Path, default=ROOT / "out" / "bench-cache")
    ap.add_argument("--dump", type=Path, help="pickle the sampled instances here")
    ap.add_argument("--set", action="append", default=[], dest="overrides",
                    metavar="SECTION[.TABLE].KEY=VALUE",
                    help="change a key of the scenarios (repeatable)")
    args = ap.parse_args(argv)
    try:
        overrides = parse_overrides(args.overrides)
    except ScenarioError as exc:
        ap.error(str(exc))
    files = {20: "scenario1.toml", 50: "scenario2.toml"}
    sizes = [int(s) for s in args.sizes.split(",")]
    phases = args.phases.split(",")
    print(f"load average {os.getloadavg()[0]:.2f} at the start; "
          f"{args.instances} instances per row from {args.seeds} BUCB seeds "
          f"({args.seed_start}-{args.seed_start + args.seeds - 1})"
          + (f"; with {' '.join(args.overrides)}" if overrides else ""), flush=True)
    print(machine_speed.describe(), "(at the start)", flush=True)
    rng = random.Random(0)
    rows, jobs, dump = [], [], {}
    for n in sizes:
        scenario = load_scenario(MISSIONS / files[n])
        if overrides:
            try:
                scenario = scenario.with_overrides(**overrides)
            except ScenarioError as exc:
                ap.error(str(exc))
        t0 = time.perf_counter()
        sensing, cleaning, rounds = capture(scenario, range(args.seed_start, args.seed_start + args.seeds))
        load = os.getloadavg()[0]
        print(f"round, {n} sites: median {1000 * statistics.median(rounds):.1f} ms, mean "
              f"{1000 * statistics.fmean(rounds):.1f} ms over {len(rounds)} rounds "
              f"({args.seeds} BUCB runs in {time.perf_counter() - t0:.1f} s; "
              f"load {load:.2f})", flush=True)
        pools = {
            "sensing": [c for c in sensing
                        if (c.problem.values > 0).sum() >= min(n, 20) * 0.5],
            "cleaning": [c for c in cleaning if c.problem.copies],
        }
        for phase in phases:
            items = rng.sample(pools[phase], min(args.instances, len(pools[phase])))
            dump[f"{phase}{n}"] = items
            exact = exact_sensing if phase == "sensing" else exact_cleaning
            res = time_ours(f"{phase} {n}", items, exact, args.exact_max_sites)
            res["load"] = os.getloadavg()[0]
            res["keys"] = [problem_key(c.problem, args.reference_seconds, i + 1)
                           for i, c in enumerate(items)]
            jobs += [(k, c.problem, args.reference_seconds, i + 1)
                     for i, (k, c) in enumerate(zip(res["keys"], items))]
            rows.append((f"{phase} {n} sites", res, len({c.seed for c in items})))
    if args.dump:
        args.dump.write_bytes(pickle.dumps(dump))
    refs = references(jobs, args.cache, args.jobs)
    for label, res, n_seeds in rows:
        gaps = []
        for k, obj in zip(res["keys"], res["objectives"]):
            ref = refs[k]
            gaps.append(gap(obj, ref["objective"] if ref["feasible"] else -np.inf))
        ref_load = statistics.fmean(refs[k]["load"] for k in res["keys"])
        line = (f"{label:<20} n={len(gaps):>3} ({n_seeds} seeds)  median "
                f"{1000 * statistics.median(res['times']):6.1f} ms (load {res['load']:.2f})  "
                f"mean gap {100 * np.mean(gaps):6.3f}%  worst {100 * max(gaps):6.3f}%  "
                f"(vs PyVRP {args.reference_seconds:g} s, load {ref_load:.2f})")
        if res["exact_gaps"]:
            line += (f"  | exact {args.exact_max_sites} sites: mean gap "
                     f"{100 * np.mean(res['exact_gaps']):.3f}% "
                     f"worst {100 * max(res['exact_gaps']):.3f}%")
        print(line, flush=True)
    print(machine_speed.describe(), "(at the end)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
