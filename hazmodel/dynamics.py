"""The hazard dynamics, once: logistic growth plus the spatial spread between sites.

One round moves every site's hazard by

    H_i' = clip(H_i + rho_i H_i (1 - H_i / K) + phi sum_{j != i} W_ij H_j, 0, K),
    W_ij = 1 / (||p_i - p_j|| + 1)  (distance in metres or km, the scenario's unit).

The simulator's ground truth (``sitl_sim.world.HazardWorld``) moves the true hazards
with it, and the model policy's particle belief
(``planner.strategies.particles.ParticleBelief``) moves its particles with it: the
growth term per particle, the spread from the particles' means. Every function is
vectorised over sites, and broadcasts over a trailing particle axis.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

__all__ = ["spread_kernel", "logistic_growth", "spatial_spread", "next_hazard"]


def spread_kernel(positions_km: np.ndarray, unit: Literal["m", "km"]) -> np.ndarray:
    """``W_ij = 1 / (||p_i - p_j|| + 1)`` for i != j, 0 on the diagonal (the spread's
    weights; the distance in ``unit``)."""
    scale = 1000.0 if unit == "m" else 1.0
    diff = positions_km[:, None, :] - positions_km[None, :, :]
    dist = np.sqrt((diff**2).sum(axis=-1)) * scale
    kernel = 1.0 / (dist + 1.0)
    np.fill_diagonal(kernel, 0.0)
    return kernel


def logistic_growth(hazard: np.ndarray, rho: np.ndarray, k: float) -> np.ndarray:
    """``rho_i H_i (1 - H_i / K)``: the growth term."""
    return rho * hazard * (1.0 - hazard / k)


def spatial_spread(hazard: np.ndarray, kernel: np.ndarray, phi: float) -> np.ndarray:
    """``phi sum_{j != i} W_ij H_j``: the spread term, what each site receives."""
    return phi * (kernel @ hazard)


def next_hazard(hazard: np.ndarray, rho: np.ndarray, inflow: np.ndarray,
                k: float) -> np.ndarray:
    """``clip(H + rho H (1 - H / K) + inflow, 0, K)``: one round of the dynamics, with
    ``inflow`` the spread term (:func:`spatial_spread`)."""
    return np.clip(hazard + logistic_growth(hazard, rho, k) + inflow, 0.0, k)
