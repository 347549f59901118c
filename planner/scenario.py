"""Scenario files: moved to :mod:`hazmodel.scenario`; this name is kept as a re-export."""

from __future__ import annotations

from hazmodel.scenario import (
    BeliefConfig,
    CleaningConfig,
    FleetConfig,
    HazardConfig,
    HomeConfig,
    NonNegativeFloat,
    PositiveFloat,
    RoutingConfig,
    RunConfig,
    Scenario,
    ScenarioError,
    ScoringConfig,
    SitesConfig,
    load_scenario,
    parse_overrides,
    parse_scenario,
)

__all__ = [
    "BeliefConfig",
    "CleaningConfig",
    "FleetConfig",
    "HazardConfig",
    "HomeConfig",
    "NonNegativeFloat",
    "PositiveFloat",
    "RoutingConfig",
    "RunConfig",
    "Scenario",
    "ScenarioError",
    "ScoringConfig",
    "SitesConfig",
    "load_scenario",
    "parse_overrides",
    "parse_scenario",
]
