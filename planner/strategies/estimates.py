"""What a learning policy believes of the world's parameters: one :class:`Estimate` per
scenario-level parameter (the configured value it started from, its posterior mean and
standard deviation), per round a :class:`WorldEstimates`.

A strategy that learns the world online (``best``: :mod:`planner.strategies.learning`)
returns them from :meth:`planner.strategies.base.Strategy.world_estimates` after each
round's reports; the planner hands them on (:meth:`planner.core.RoundPlanner.world_estimates`)
to the journal, the bus, the map and the report. A strategy that learns nothing returns
None.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

__all__ = ["ESTIMATED", "Estimate", "WorldEstimates"]

#: the parameters a policy may estimate, in the order they are shown (the scenario's
#: ``[hazard]`` keys, and the sensors' noise, ``[belief] noise_std``)
ESTIMATED: tuple[str, ...] = ("growth_rate_max", "spread_coefficient", "carrying_capacity",
                              "initial_max", "noise_std")


@dataclass(frozen=True)
class Estimate:
    """One parameter's estimate: the configured value (the prior's centre), the posterior
    mean and standard deviation."""

    name: str
    prior: float
    mean: float
    std: float

    def __post_init__(self) -> None:
        if self.name not in ESTIMATED:
            raise ValueError(f"unknown estimated parameter {self.name!r} "
                             f"(one of {', '.join(ESTIMATED)})")


@dataclass(frozen=True)
class WorldEstimates:
    """Every estimate a policy holds after round ``round`` (its reports taken)."""

    round: int
    estimates: tuple[Estimate, ...]

    def as_dict(self) -> dict[str, dict[str, float]]:
        """``{name: {"prior": ..., "mean": ..., "std": ...}}`` (JSON-ready)."""
        return {e.name: {"prior": e.prior, "mean": e.mean, "std": e.std}
                for e in self.estimates}

    @classmethod
    def from_dict(cls, round_index: int,
                  data: Mapping[str, Mapping[str, float]]) -> WorldEstimates:
        """The inverse of :meth:`as_dict` (estimates in :data:`ESTIMATED` order)."""
        order = {name: i for i, name in enumerate(ESTIMATED)}
        items = sorted(data.items(), key=lambda kv: order.get(kv[0], len(order)))
        return cls(int(round_index), tuple(
            Estimate(name, float(v["prior"]), float(v["mean"]), float(v["std"]))
            for name, v in items))

    def get(self, name: str) -> Estimate | None:
        return next((e for e in self.estimates if e.name == name), None)
