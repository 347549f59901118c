"""Routing benchmark: solve time and objective gap of the sensing and cleaning VRPPs.

Instances are drawn as in the paper: the sensing and cleaning problems that
BUCB actually meets, captured from headless runs of scenario 1 (20 sites) and
scenario 2 (50 sites) at every round. For each instance the benchmark solves
with the settings the planner uses (the scenario's iteration counts), then with
PyVRP run for ``--reference-seconds`` (the paper's 30 s), and reports

* the median solve time of our setting,
* the mean and worst objective gap to the reference, plain PyVRP with its
  default parameters and no warm start (gap = (ref - ours) / ref, with the
  better of the two as the reference, so a gap is never negative),
* on instances small enough (``--exact-max-sites``), the gap to the proven
  optimum from a brute-force subset enumeration with Held-Karp tours.

Usage::

    python benchmarks/routing.py [--instances 10] [--reference-seconds 30]
"""

from __future__ import annotations

import argparse
import random
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import pyvrp  # noqa: E402
from pyvrp.stop import MaxRuntime  # noqa: E402

import planner.core as core  # noqa: E402
from planner.core import CLEANING, SENSING, solver_settings  # noqa: E402
from planner.headless import run_episode  # noqa: E402
from planner.routing import (  # noqa: E402
    CleaningProblem,
    SensingProblem,
    SolverSettings,
    cleaning_instance,
    sensing_instance,
    solve_cleaning,
    solve_sensing,
)
from planner.scenario import load_scenario  # noqa: E402

MISSIONS = Path(__file__).resolve().parents[1] / "missions"


def capture(scenario_file: str, seeds: range) -> tuple[list, list]:
    """Every sensing and cleaning problem BUCB solves in these runs."""
    sensing, cleaning = [], []
    real_s, real_c = core.solve_sensing, core.solve_cleaning

    def grab_s(problem, settings, round_index=0):
        sensing.append(problem)
        return real_s(problem, settings, round_index)

    def grab_c(problem, settings, round_index=0):
        cleaning.append(problem)
        return real_c(problem, settings, round_index)

    core.solve_sensing, core.solve_cleaning = grab_s, grab_c
    try:
        scenario = load_scenario(MISSIONS / scenario_file)
        for seed in seeds:
            run_episode(scenario, "bucb", seed)
    finally:
        core.solve_sensing, core.solve_cleaning = real_s, real_c
    return sensing, cleaning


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


def reference(problem, seconds: float, seed: int):
    """The paper's setting: plain PyVRP (default parameters, no warm start) for ``seconds``."""
    if isinstance(problem, SensingProblem):
        instance = sensing_instance(problem, SolverSettings())
    else:
        instance = cleaning_instance(problem, SolverSettings(), warm_start=False)
    result = pyvrp.solve(instance.data, MaxRuntime(seconds), seed=seed, collect_stats=False)
    return instance.decode(result.best)


def bench(label, problems, solve, ours_settings, ref_seconds, exact=None, exact_sites=0):
    times, gaps, exact_gaps = [], [], []
    for i, problem in enumerate(problems):
        t0 = time.perf_counter()
        plan = solve(problem, ours_settings)
        times.append(time.perf_counter() - t0)
        assert plan.feasible, f"{label}: infeasible plan on instance {i}"
        ref = reference(problem, ref_seconds, seed=i + 1)
        gaps.append(gap(plan.objective, ref.objective if ref.feasible else -np.inf))
        if exact is not None:
            small = shrink(problem, exact_sites, random.Random(i))
            opt = exact(small)
            mine = solve(small, ours_settings).objective
            exact_gaps.append(gap(mine, opt))
    line = (f"{label:<26} n={len(problems):>3}  median {1000 * statistics.median(times):7.1f} ms"
            f"  mean gap {100 * np.mean(gaps):6.3f}%  worst {100 * max(gaps):6.3f}%"
            f"  (vs PyVRP {ref_seconds:g} s)")
    if exact_gaps:
        line += (f"  | exact {exact_sites} sites: mean gap {100 * np.mean(exact_gaps):.3f}%"
                 f" worst {100 * max(exact_gaps):.3f}%")
    print(line, flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instances", type=int, default=10, help="instances per size and phase")
    ap.add_argument("--reference-seconds", type=float, default=30.0)
    ap.add_argument("--exact-max-sites", type=int, default=10)
    ap.add_argument("--seeds", type=int, default=3, help="BUCB runs to capture instances from")
    args = ap.parse_args(argv)
    sc1 = load_scenario(MISSIONS / "scenario1.toml")
    s_settings = solver_settings(sc1, SENSING)
    c_settings = solver_settings(sc1, CLEANING)
    print(f"our settings: sensing {s_settings}; cleaning {c_settings}")
    rng = random.Random(0)
    for label, file in (("20 sites", "scenario1.toml"), ("50 sites", "scenario2.toml")):
        sensing, cleaning = capture(file, range(args.seeds))
        n_sites = len(sensing[0].positions_km)
        sensing = [p for p in sensing if (p.values > 0).sum() >= min(n_sites, 20) * 0.5]
        cleaning = [p for p in cleaning if p.copies]
        sensing = rng.sample(sensing, min(args.instances, len(sensing)))
        cleaning = rng.sample(cleaning, min(args.instances, len(cleaning)))
        bench(f"sensing {label}", sensing, solve_sensing, s_settings, args.reference_seconds,
              exact_sensing, args.exact_max_sites)
        bench(f"cleaning {label}", cleaning, solve_cleaning, c_settings, args.reference_seconds,
              exact_cleaning, args.exact_max_sites)
    return 0


if __name__ == "__main__":
    sys.exit(main())
