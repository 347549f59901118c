"""The battery model both sides agree on: what a sortie costs a pack, and what a pack allows.

A pack is ``[fleet] uav_endurance_min`` / ``ugv_endurance_min`` of work at cruise. The
simulator drains it (``sitl_sim/kinematics.py``) and the planner plans within it
(``planner/packs.py``) by the same rule, :class:`PackModel`:

* a pack drains at one rate, 100 % per endurance, whenever the vehicle works: moving,
  in the air (a multicopter hovering at a site draws what it draws cruising), or holding
  at a mission item (a rover's cleaning dwell); armed and idle on the ground it draws
  nothing a sortie would notice, and disarmed nothing;
* so a sortie of ``d`` km through ``n`` sites costs ``d / speed + n * dwell`` seconds of
  the pack, plus, for a UAV, its climb to the survey altitude (3 m/s) and its descent at
  home (1.5 m/s);
* the planner keeps ``battery_reserve_pct`` (default 20) for the unexpected; what is
  above it, less the climb, is the vehicle's range (never more than ``D_m`` for a UAV);
* the vehicle's own low-battery failsafe sits at half the reserve
  (:func:`failsafe_pct`), so a plan within the reserve never trips it;
* a pack is worth a sortie while its range is at least half a fresh pack's
  (:data:`USEFUL_FRACTION`); below that, with ``battery_swap_min``, the vehicle is
  swapped; without it, it flies on what it has until that reaches no site.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:
    from hazmodel.scenario import Scenario

__all__ = ["CLIMB_MPS", "DESCENT_MPS", "FRESH_PCT", "USEFUL_FRACTION", "PackModel",
           "check_packs", "failsafe_pct", "pack_model", "reported_pct"]

#: a multicopter's climb and descent rates (the simulator flies them)
CLIMB_MPS = 3.0
DESCENT_MPS = 1.5
#: a pack is worth a sortie while its range is at least this share of a fresh pack's
USEFUL_FRACTION = 0.5
#: a reading at or above this is a fresh pack (a swap is done)
FRESH_PCT = 95


def reported_pct(pct: float) -> int:
    """The whole percent a vehicle reports for a pack at ``pct`` (SYS_STATUS and
    BATTERY_STATUS's ``battery_remaining``): rounded down, float noise forgiven."""
    return max(0, min(100, math.floor(pct + 1e-6)))


def failsafe_pct(reserve_pct: float) -> float:
    """The level of the vehicles' low-battery failsafe: half the planner's reserve."""
    return reserve_pct / 2.0


@dataclass(frozen=True)
class PackModel:
    """One kind's pack (see the module docstring). ``endurance_s``: a full pack's work
    at cruise; ``overhead_s``: what every sortie costs besides its path and dwells (a
    UAV's climb and descent); ``max_km``: the kind's route limit (``D_m``; None: none)."""

    kind: Literal["uav", "ugv"]
    endurance_s: float
    speed_mps: float
    dwell_s: float
    overhead_s: float
    reserve_pct: float
    max_km: float | None = None

    def sortie_s(self, distance_km: float, n_sites: int) -> float:
        """The pack's seconds a sortie of ``distance_km`` through ``n_sites`` sites costs."""
        if n_sites == 0 and distance_km == 0:
            return 0.0
        return distance_km * 1000.0 / self.speed_mps + n_sites * self.dwell_s + self.overhead_s

    def sortie_pct(self, distance_km: float, n_sites: int) -> float:
        """The percent of a pack that sortie costs."""
        return 100.0 * self.sortie_s(distance_km, n_sites) / self.endurance_s

    def budget_s(self, pct: float) -> float:
        """The seconds of a pack at ``pct`` above the reserve (0 at or below it)."""
        return max(0.0, (pct - self.reserve_pct) / 100.0 * self.endurance_s)

    def range_km(self, pct: float) -> float:
        """The distance a pack at ``pct`` flies above the reserve, net of the sortie's
        overhead and before any dwell (capped at ``max_km``; 0: none)."""
        km = max(0.0, self.budget_s(pct) - self.overhead_s) * self.speed_mps / 1000.0
        return km if self.max_km is None else min(km, self.max_km)

    def fits(self, pct: float, distance_km: float, n_sites: int) -> bool:
        """Whether the sortie fits above the reserve of a pack at ``pct``."""
        return self.sortie_s(distance_km, n_sites) <= self.budget_s(pct) + 1e-9

    def useful(self, pct: float) -> bool:
        """Whether a pack at ``pct`` is worth a sortie (:data:`USEFUL_FRACTION`)."""
        return self.range_km(pct) >= USEFUL_FRACTION * self.range_km(100.0) - 1e-12

    def time_left_s(self, pct: float) -> float:
        """The work a pack at ``pct`` has left down to empty (what BATTERY_STATUS says)."""
        return max(0.0, pct) / 100.0 * self.endurance_s


def pack_model(scenario: Scenario, kind: Literal["uav", "ugv"]) -> PackModel | None:
    """The pack of ``kind`` the scenario sets (None: its endurance is not set, so the
    kind plans as before, on ``D_m`` alone)."""
    fl = scenario.fleet
    minutes = fl.uav_endurance_min if kind == "uav" else fl.ugv_endurance_min
    if minutes is None:
        return None
    if kind == "uav":
        alt = fl.survey_altitude_m
        return PackModel("uav", minutes * 60.0, fl.uav_speed_mps, fl.sensing_dwell_s,
                         alt / CLIMB_MPS + alt / DESCENT_MPS, fl.battery_reserve_pct,
                         fl.uav_max_distance_km)
    return PackModel("ugv", minutes * 60.0, fl.ugv_speed_mps, fl.cleaning_dwell_s, 0.0,
                     fl.battery_reserve_pct)


def farthest_unreachable(model: PackModel, distances_km: list[float]) -> float | None:
    """The farthest of ``distances_km`` (from the depot) a fresh pack cannot reach, sense
    once and come back from (None: every one is reachable)."""
    worst = max(distances_km, default=0.0)
    return None if model.fits(100.0, 2.0 * worst, 1) else worst


def check_packs(scenario: Scenario) -> str | None:
    """Why the scenario's packs cannot work (one line), or None."""
    fl = scenario.fleet
    uav = pack_model(scenario, "uav")
    if uav is None or scenario.sites.points:  # a team's sites: the ground's own reach check
        return None
    worst = farthest_unreachable(uav, [scenario.sites.half_width_km * math.sqrt(2.0)])
    if worst is None:
        return None
    need = uav.sortie_s(2.0 * worst, 1) / (1.0 - fl.battery_reserve_pct / 100.0) / 60.0
    return (f"fleet.uav_endurance_min = {fl.uav_endurance_min:g}: a fresh pack cannot reach "
            f"a site {worst:.3g} km from the depot and come back above the "
            f"{fl.battery_reserve_pct:g} % reserve (climb and a dwell included); "
            f"use at least {math.ceil(need * 10) / 10:g}")
