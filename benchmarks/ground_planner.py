"""What the detours cost: the planner's time per round with and without no-go zones.

For 50 sites (scenario 2) and 200 sites (``missions/scenario200.toml``), no-go zones
are drawn over one run's layout (``--seed``): ``--zones-per-km2`` zones of
``--zone-radius-m``, squares and circles alternately, apart from each other, home and the
map's edge; every site within ``area.margin_m`` of a zone is moved straight out of it (the
same count, about the same density). The sites are written as a team's sites file, the
operating area (the map and 20 m) and the zones as a QGroundControl ``.plan``. BUCB then
runs headless for ``--rounds`` rounds twice on the same sites, in this one process:

* ``straight legs``: ``[sites] file`` alone, routed as every scenario without an
  ``[area]`` is (Euclidean distances): the previous default;
* ``zones``: with ``[area] plan`` too: every route on the shortest paths around the
  zones.

One round of ``straight legs`` runs first, unmeasured (the process's first solves pay for
imports and caches).

Printed per size and configuration: the CPU time (``time.process_time``, one solver
thread) of the four :class:`~planner.core.RoundPlanner` steps per round (median and
mean over the rounds), how many times the mission's distance matrix was built
(:meth:`hazmodel.ground.Ground.network`: once per mission, never per round) and how long
that took, the share of site pairs whose straight line crosses a zone, and how much
longer the routes planned around the zones are than their straight legs. Timings move
with the machine's load: compare only figures printed by one run.

    python benchmarks/ground_planner.py [--sizes 50,200] [--rounds 6] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SIZES = {50: "scenario2.toml", 200: "scenario200.toml"}


def place_zones(xy: np.ndarray, half: float, count: int, radius: float, margin_km: float,
                seed: int) -> tuple[list[tuple[np.ndarray, float]], np.ndarray]:
    """``count`` zones of ``radius`` km (centre, radius) drawn from ``seed`` apart from
    each other, home and the map's edge, and the sites ``xy`` with every site that falls
    within ``margin_km`` of one moved straight out of it (the same count, about the same
    density)."""
    rng = np.random.default_rng(seed)
    keep = radius + margin_km + 0.02  # a moved site's distance from its zone's centre
    lo = -half + keep + 0.01
    chosen: list[np.ndarray] = []
    while len(chosen) < count:
        c = rng.uniform(lo, -lo, 2)
        if np.hypot(*c) > keep + 0.05 and all(np.hypot(*(c - o)) > 2 * keep + 0.02
                                              for o in chosen):
            chosen.append(c)
    moved = np.array(xy, dtype=float)
    for c in chosen:
        d = moved - c
        r = np.hypot(d[:, 0], d[:, 1])
        near = r < keep
        moved[near] = c + d[near] / np.maximum(r[near], 1e-9)[:, None] * keep
    return [(c, radius) for c in chosen], moved


def write_ground(folder: Path, base: Path, xy: np.ndarray, home, half: float,
                 zones) -> Path:
    """The sites file, the .plan and the scenario (``base`` plus both) in ``folder``."""
    from hazmodel.geodesy import geodetic_of

    def ll(points):
        lat, lon = geodetic_of(np.asarray(points)[:, 0], np.asarray(points)[:, 1], home)
        return [[float(a), float(b)] for a, b in zip(lat, lon)]

    features = [{"type": "Feature", "properties": {"name": f"site {i}"},
                 "geometry": {"type": "Point", "coordinates": [lon, lat]}}
                for i, (lat, lon) in enumerate(ll(xy))]
    (folder / "sites.geojson").write_text(json.dumps(
        {"type": "FeatureCollection", "features": features}))
    edge = half + 0.02
    polygons = [{"inclusion": True, "version": 1,
                 "polygon": ll([(-edge, -edge), (edge, -edge), (edge, edge), (-edge, edge)])}]
    circles = []
    for k, (c, r) in enumerate(zones or ()):
        if k % 2 == 0:  # a square inside the gap's circle
            h = r / np.sqrt(2.0)
            polygons.append({"inclusion": False, "version": 1, "polygon": ll(
                [(c[0] - h, c[1] - h), (c[0] + h, c[1] - h), (c[0] + h, c[1] + h),
                 (c[0] - h, c[1] + h)])})
        else:
            circles.append({"inclusion": False, "version": 1,
                            "circle": {"center": ll([c])[0], "radius": 1000.0 * r}})
    (folder / "area.plan").write_text(json.dumps({
        "fileType": "Plan", "version": 1, "groundStation": "hazfleet benchmark",
        "geoFence": {"version": 2, "polygons": polygons, "circles": circles},
        "rallyPoints": {"version": 2, "points": []},
        "mission": {"version": 2, "items": [], "plannedHomePosition": list(home)}}))
    text = base.read_text().replace("[sites]\n", '[sites]\nfile = "sites.geojson"\n', 1)
    path = folder / ("ground.toml" if zones is not None else "straight.toml")
    path.write_text(text + ('\n[area]\nplan = "area.plan"\n' if zones is not None else ""))
    return path


def detour(records, positions: np.ndarray, km: np.ndarray) -> float:
    """How much longer the planned routes are around the zones than on straight legs."""
    around = straight = 0.0
    for rec in records:
        for plan in (rec.sensing_plan, rec.cleaning_plan):
            for r in plan.routes:
                if r.sites:
                    nodes = [0, *(int(s) + 1 for s in r.sites), 0]
                    stops = np.vstack([[0.0, 0.0], positions[list(r.sites)], [0.0, 0.0]])
                    straight += float(np.hypot(*np.diff(stops, axis=0).T).sum())
                    around += float(km[nodes[:-1], nodes[1:]].sum())
    return around / straight - 1.0 if straight else 0.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="50,200")
    ap.add_argument("--rounds", type=int, default=6, help="rounds per run (max_rounds)")
    ap.add_argument("--repeats", type=int, default=3,
                    help="runs of each configuration, taken in turn")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--zones-per-km2", type=float, default=4.0)
    ap.add_argument("--zone-radius-m", type=float, default=120.0)
    args = ap.parse_args(argv)
    os.environ["HAZFLEET_SOLVER_THREADS"] = "1"  # CPU time of one thread, no pool
    sys.path.insert(0, str(ROOT))

    import hazmodel.ground as ground_mod
    from benchmarks.planner_time import time_steps
    from hazmodel.layout import scenario_positions
    from hazmodel.scenario import load_scenario
    from planner.experiment.headless import run_episode_detail

    spent = time_steps({"round": 0.0, "builds": 0}, "round")  # the four RoundPlanner steps
    real_network = ground_mod.Ground.network

    def network(self, points_km):  # counts the mission matrices built
        spent["builds"] += 1
        return real_network(self, points_km)

    ground_mod.Ground.network = network

    def run(sc, out: dict) -> None:
        def on_round(_trace):
            out["ms"].append(1000.0 * spent["round"])
            spent["round"] = 0.0

        spent["round"] = 0.0
        detail = run_episode_detail(sc, "bucb", args.seed, on_round=on_round)
        out["missions"] += 1
        out["records"] = detail.records

    print(f"seed {args.seed}, BUCB, {args.rounds} rounds x {args.repeats} runs per "
          f"configuration, load average {os.getloadavg()[0]:.2f}", flush=True)
    print("\n| sites | configuration | zones | pairs crossing a zone | routes' detour | "
          "planner ms/round median (mean) | vs straight | matrix builds | matrix build |")
    print("|---|---|---|---|---|---|---|---|---|")
    for n in (int(s) for s in args.sizes.split(",")):
        base_path = ROOT / "missions" / SIZES[n]
        base = load_scenario(base_path)
        half = base.sites.half_width_km
        home = (base.home.lat, base.home.lon, base.home.alt)
        zones, xy = place_zones(scenario_positions(base, args.seed), half,
                                max(1, round(args.zones_per_km2 * (2 * half) ** 2)),
                                args.zone_radius_m / 1000.0, base.area.margin_m / 1000.0,
                                args.seed)
        with tempfile.TemporaryDirectory() as tmp:
            straight, ground = (load_scenario(write_ground(
                Path(tmp), base_path, xy, home, half, zones if area else None))
                .with_overrides(run={"max_rounds": args.rounds}) for area in (False, True))
        assert np.allclose(scenario_positions(ground, args.seed), xy, atol=1e-9)
        assert straight.area.fence is None and ground.area.fence is not None
        run(straight.with_overrides(run={"max_rounds": 1}), {"ms": [], "missions": 0})
        spent["builds"] = 0
        results = {k: {"ms": [], "missions": 0} for k in ("straight", "zones")}
        for _ in range(args.repeats):  # in turn, so both meet the same load
            run(straight, results["straight"])
            run(ground, results["zones"])
        builds = spent["builds"]
        t0 = time.process_time()  # what one mission's matrix costs, built afresh
        net = ground_mod.Ground(ground.area.fence, home, ground.area.margin_m).network(xy)
        build_ms = 1000.0 * (time.process_time() - t0)
        i, j = np.triu_indices(n + 1, 1)
        crossing = float((~net.visible[i, j]).mean())
        ref = statistics.median(results["straight"]["ms"])
        for label, r in results.items():
            ms = r["ms"]
            zoned = label == "zones"
            geo = (f"{len(zones)} | {100 * crossing:.1f}% | "
                   f"{100 * detour(r['records'], xy, net.km):+.1f}%" if zoned else "0 | - | -")
            print(f"| {n} | {label} | {geo} | {statistics.median(ms):.0f} "
                  f"({statistics.mean(ms):.0f}) | {statistics.median(ms) / ref:.2f}x | "
                  + (f"{builds} for {r['missions']} missions ({len(ms)} rounds) | "
                     f"{build_ms:.0f} ms |" if zoned else "- | - |"), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
