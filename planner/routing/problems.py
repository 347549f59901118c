"""The two VRPPs with profits as validated problems, and their solution as a plan.

Objective of both (docs/method.md, VRPP): ``max sum_i pi_i x_i - c sum_ij d_ij z_ij``;
every route starts and ends at the depot (the origin).

* :class:`SensingProblem` (UAVs): visit value ``S~_i``, at most one vehicle per site,
  route length at most ``D_m``.
* :class:`CleaningProblem` (UGVs): visit value ``mu_i R_i`` and demand ``R_i`` against
  the capacity ``Q_m``. A site with ``mu_i > Q_unit`` may be served by several UGVs: it
  becomes copies (:class:`CleaningCopy`) with decreasing demand
  ``min(Q_unit, mu_i - (k-1) Q_unit)``; each copy of a multi-copy site belongs to one
  UGV, so no UGV takes two copies of one site. A single-copy site is open to every UGV.

Problems are frozen dataclasses validated on construction (a precise
:class:`~planner.errors.RoutingError`). A :class:`Plan` holds one :class:`Route` per
vehicle, the objective and whether the solution is feasible.

``d_ij`` is the straight line between the points, or, when a problem carries a
``travel`` (:class:`planner.routing.travel.Travel`: a scenario with an operating area),
the shortest path around the no-go zones that the mission's matrix holds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np

from planner.errors import RoutingError

if TYPE_CHECKING:
    from planner.routing.travel import Travel


@dataclass(frozen=True)
class Route:
    """One vehicle's route: the ordered sites it visits (depot to depot)."""

    vehicle: str
    sites: tuple[int, ...]
    distance_km: float
    loads: tuple[float, ...] = ()  # cleaning: planned load per visit, same order as sites


@dataclass(frozen=True)
class Plan:
    """A solved VRPP: routes per vehicle, the objective and whether it is feasible."""

    phase: Literal["sensing", "cleaning"]
    routes: tuple[Route, ...]
    objective: float  # sum of collected visit values - c * total km
    feasible: bool
    round: int = 0

    def route_of(self, vehicle: str) -> Route:
        for route in self.routes:
            if route.vehicle == vehicle:
                return route
        raise KeyError(vehicle)

    @property
    def visited(self) -> tuple[int, ...]:
        """Every site visited by any vehicle, in vehicle order (with repeats for copies)."""
        return tuple(s for r in self.routes for s in r.sites)


def _as_points(name: str, values, n: int | None = None) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise RoutingError(f"{name} must have shape (n, 2), got {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise RoutingError(f"{name} has {arr.shape[0]} rows, expected {n}")
    if not np.all(np.isfinite(arr)):
        raise RoutingError(f"{name} contains a non-finite coordinate")
    return arr


def _as_values(name: str, values, n: int) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.shape != (n,):
        raise RoutingError(f"{name} must have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise RoutingError(f"{name} contains a non-finite value")
    if np.any(arr < 0):
        i = int(np.flatnonzero(arr < 0)[0])
        raise RoutingError(f"{name}[{i}] is negative ({arr[i]})")
    return arr


def _check_travel(travel: Travel | None, n: int) -> None:
    if travel is not None and travel.n_sites != n:
        raise RoutingError(f"the travel matrix is of {travel.n_sites} sites, the problem has {n}")


def _check_vehicles(vehicles: tuple[str, ...]) -> None:
    if not vehicles:
        raise RoutingError("at least one vehicle is needed")
    if len(set(vehicles)) != len(vehicles):
        raise RoutingError(f"vehicle names must be unique: {vehicles}")


@dataclass(frozen=True)
class SensingProblem:
    """The UAV sensing VRPP. Sites with value 0 are not offered to the solver."""

    positions_km: np.ndarray  # (N, 2), depot at the origin
    values: np.ndarray  # (N,) visit values S~_i >= 0
    vehicles: tuple[str, ...]
    max_distance_km: float  # D_m
    cost_per_km: float = 1.0  # c
    depot_km: tuple[float, float] = (0.0, 0.0)
    travel: Travel | None = None  # the mission's paths around no-go zones (None: straight)

    def __post_init__(self):
        pos = _as_points("positions_km", self.positions_km)
        object.__setattr__(self, "positions_km", pos)
        _check_travel(self.travel, len(pos))
        object.__setattr__(self, "values", _as_values("values", self.values, len(pos)))
        object.__setattr__(self, "vehicles", tuple(self.vehicles))
        _check_vehicles(self.vehicles)
        if not self.max_distance_km > 0:
            raise RoutingError(f"max_distance_km must be > 0 (got {self.max_distance_km})")
        if not self.cost_per_km > 0:
            raise RoutingError(f"cost_per_km must be > 0 (got {self.cost_per_km})")


@dataclass(frozen=True)
class CleaningProblem:
    """The UGV cleaning VRPP, from the belief means ``mu`` (0 = not offered)."""

    positions_km: np.ndarray  # (N, 2)
    mu: np.ndarray  # (N,) belief means
    vehicles: tuple[str, ...]
    capacity: float  # Q_m
    unit_removal: float  # Q_unit
    cost_per_km: float = 1.0
    copy_prize: Literal["site", "remaining"] = "site"
    depot_km: tuple[float, float] = (0.0, 0.0)
    travel: Travel | None = None  # the mission's paths around no-go zones (None: straight)
    copies: tuple[CleaningCopy, ...] = field(init=False, repr=False)

    def __post_init__(self):
        pos = _as_points("positions_km", self.positions_km)
        object.__setattr__(self, "positions_km", pos)
        _check_travel(self.travel, len(pos))
        object.__setattr__(self, "mu", _as_values("mu", self.mu, len(pos)))
        object.__setattr__(self, "vehicles", tuple(self.vehicles))
        _check_vehicles(self.vehicles)
        for name in ("capacity", "unit_removal", "cost_per_km"):
            if not getattr(self, name) > 0:
                raise RoutingError(f"{name} must be > 0 (got {getattr(self, name)})")
        object.__setattr__(self, "copies", tuple(self._make_copies()))

    def _make_copies(self):
        n_veh = len(self.vehicles)
        q = self.unit_removal
        for site in np.flatnonzero(self.mu > 0):
            mu = float(self.mu[site])
            n_copies = min(n_veh, math.ceil(mu / q))
            for k in range(1, n_copies + 1):
                demand = min(q, mu - (k - 1) * q)  # decreasing demand
                if demand <= 0:
                    break
                mean = mu if self.copy_prize == "site" else mu - (k - 1) * q
                owner = None if n_copies == 1 else (site + k - 1) % n_veh
                yield CleaningCopy(int(site), k, demand, mean * demand, owner)


@dataclass(frozen=True)
class CleaningCopy:
    """Copy ``k`` of a site: planned load (demand), visit value, owning vehicle (None = any)."""

    site: int
    k: int
    demand: float
    value: float
    owner: int | None

