"""Where a mission stands, as plain data: :func:`state_summary` (equal states give equal
summaries: the tests of resume and replay compare them)."""

from __future__ import annotations

from dataclasses import asdict
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from planner.mission.machine import MissionRun

__all__ = ["state_summary"]


def state_summary(run: MissionRun) -> dict[str, Any]:
    """The stage, round, phase, pause, counters, flights, vehicles, timers, closed rounds,
    the vehicles holding the geofence, and the belief of ``run``."""
    planner = run.planner
    b = planner.belief if planner is not None else None
    flights, timers = run.flights.summary()
    return {
        "stage": run.stage.value, "round": run.round, "phase": run.phase,
        "paused": run.paused, "counters": run.counters.as_dict(), "flights": flights,
        "vehicles": {v.name: (v.alive, v.armed, v.rest_until_round, v.recalled, v.homing)
                     for v in run.vehicles.values()},
        "timers": timers,
        "rounds": [(r.round, r.readings, r.reports, r.remaining_belief) for r in run.records],
        "fenced": sorted(run.fencing.fenced), "packs": run.packs.summary(),
        "preflight": sorted(run.preflight.rows.items()),
        "sensing_counts": None if planner is None else planner.sensing_counts.tolist(),
        "mu": None if b is None else b.mu.tolist(),
        "var": None if b is None else b.var.tolist(),
        "ended": None if run.ended is None else asdict(run.ended),
    }
