"""Travel on the team's ground: one mission's distance matrix around the no-go zones.

A scenario with an operating area (``[area]``, :mod:`hazmodel.ground`) is routed on
shortest paths that keep inside the area and out of every no-go zone: :class:`Travel`
holds, for the depot (node 0) and every site (node ``s + 1``), the matrix of those
lengths in km (:attr:`Travel.km`) and in the solvers' integer units
(:attr:`Travel.units`, ``ceil(10^4 km)`` as :func:`planner.routing.pyvrp_data.int_distances`
makes them), built once per mission by :func:`mission_travel` and handed to every
round's VRPPs (the ``travel`` of :class:`~planner.routing.problems.SensingProblem` and
:class:`~planner.routing.problems.CleaningProblem`); the solvers take their rows as they
take the Euclidean matrix's. A leg the planner may no longer take (a fence breach on it,
:meth:`Travel.without`) costs :data:`~planner.routing.pyvrp_data.UNREACHABLE` in the
integer matrix: more than any range and any prize. A scenario without an area has no
Travel: its routes are the Euclidean ones of before, computed as before.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hazmodel.ground import Network
from planner.errors import RoutingError
from planner.routing.pyvrp_data import UNREACHABLE, int_distances

__all__ = ["Travel", "mission_travel"]

Point = tuple[float, float]


@dataclass(frozen=True)
class Travel:
    """Shortest paths between the depot and the sites of one mission (module docstring)."""

    network: Network
    km: np.ndarray  # (N + 1, N + 1), node 0 the depot
    units: np.ndarray  # the same in PyVRP's integer units, banned legs UNREACHABLE
    banned: frozenset[tuple[int, int]] = frozenset()  # (node, node), both directions

    @classmethod
    def of(cls, network: Network) -> Travel:
        km = np.array(network.km, dtype=float)
        if not np.isfinite(km).all():
            raise RoutingError("a site cannot be reached around the no-go zones")
        km.setflags(write=False)
        units = int_distances(km)
        units.setflags(write=False)
        return cls(network, km, units)

    @property
    def n_sites(self) -> int:
        return len(self.km) - 1

    def depot_km(self) -> np.ndarray:
        """Every site's distance from the depot (km), the way there."""
        return self.km[0, 1:]

    def without(self, a: int, b: int) -> Travel:
        """This travel with the leg between nodes ``a`` and ``b`` (0: the depot, ``s + 1``:
        site ``s``) no longer taken, either way."""
        pair = (min(a, b), max(a, b))
        if pair in self.banned or a == b:
            return self
        units = self.units.copy()
        units[a, b] = units[b, a] = UNREACHABLE
        units.setflags(write=False)
        return Travel(self.network, self.km, units, self.banned | {pair})

    def route_km(self, sites: Sequence[int]) -> float:
        """The length (km) of the route from the depot through ``sites`` and back."""
        if not len(sites):
            return 0.0
        stops = np.array([0, *(int(s) + 1 for s in sites), 0])
        return float(self.km[stops[:-1], stops[1:]].sum())

    def legs_km(self, sites: Sequence[int]) -> np.ndarray:
        """The length of each leg of the route through ``sites`` from the depot, without
        the way back (``len(sites)`` values)."""
        stops = np.array([0, *(int(s) + 1 for s in sites)])
        return self.km[stops[:-1], stops[1:]]

    def route_corners(self, sites: Sequence[int]) -> tuple[tuple[Point, ...], ...]:
        """The detour corners (km) of every leg of the route through ``sites`` from the
        depot and back: ``len(sites) + 1`` tuples, the last the way home."""
        return self.network.route_corners(tuple(int(s) for s in sites))

    def route_path(self, sites: Sequence[int]) -> tuple[Point, ...]:
        """The route as flown (km): the depot, each leg's corners and its site, ..., the
        way home's corners and the depot."""
        nodes = self.network.nodes
        path: list[Point] = [(0.0, 0.0)]
        for leg, end in zip(self.route_corners(sites), [*(int(s) + 1 for s in sites), 0]):
            path.extend(leg)
            path.append((float(nodes[end, 0]), float(nodes[end, 1])))
        return tuple(path)


def mission_travel(network: Network | None) -> Travel | None:
    """The Travel of a mission's network (None: no area, Euclidean routes)."""
    return None if network is None else Travel.of(network)
