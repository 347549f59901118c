"""Scenario files: every parameter of METHOD.md, with the paper's values as defaults.

A scenario is a TOML file validated by pydantic. Unknown keys, out-of-range
values and missing files raise :class:`~hazmodel.errors.ScenarioError` with one
line naming the file, the field and the problem. The paper's Tables 2-4 give
the defaults; the places METHOD.md settles are named options whose default is
METHOD.md's choice.

Example (``missions/scenario1.toml``)::

    name = "scenario1"
    [sites]
    count = 20
    [fleet]
    uavs = 2
    ugvs = 2

Limits (each a one-line :class:`ScenarioError`, never a hang or a traceback):

* a scenario file is at most :data:`MAX_SCENARIO_BYTES` (1 MiB; the shipped ones
  are a few hundred bytes): a bigger file, or a device that never ends, is refused
  after reading at most that many bytes plus one, before any parsing;
* at most 1,000 sites (``sites.count``);
* every point of the map must be within the UAVs' reach: a site at a corner of
  the square, ``half_width_km * sqrt(2)`` from the depot, must be reachable and
  returnable within ``uav_max_distance_km`` (a site beyond it could never be sensed,
  so the mission could never end). Sites exactly at the range limit are allowed.

:func:`reading_bounds` is the range a hazard reading of a scenario can take
(``y = max(H + eps, 0)`` with ``H`` in ``[0, K]``, METHOD.md "Sensing"); the
planner refuses and counts readings outside it.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from hazmodel.errors import ScenarioError

__all__ = [
    "MAX_SCENARIO_BYTES", "READING_NOISE_MARGIN", "BeliefConfig", "CleaningConfig",
    "FleetConfig", "HazardConfig", "HomeConfig", "NonNegativeFloat", "PositiveFloat",
    "RoutingConfig", "RunConfig", "Scenario", "ScoringConfig", "SitesConfig",
    "load_scenario", "parse_scenario", "reading_bounds",
]

#: the largest scenario file read (bytes); the shipped scenarios are a few hundred bytes
MAX_SCENARIO_BYTES = 1 << 20

#: how far beyond the hazard's range ``[0, K]`` a reading may lie, in noise standard
#: deviations (a 10-sigma noise draw has probability about 1e-23)
READING_NOISE_MARGIN = 10.0

PositiveFloat = Annotated[float, Field(gt=0)]
NonNegativeFloat = Annotated[float, Field(ge=0)]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SitesConfig(_Section):
    """Where the sites are. Random layouts are drawn per seed (paper: uniform in the square)."""

    count: Annotated[int, Field(ge=1, le=1000)] = 20
    half_width_km: PositiveFloat = 0.5  # map [-0.5, 0.5]^2 km, depot at the origin


class HomeConfig(_Section):
    """The depot's geodetic position: sites' local east/north km are around it."""

    lat: Annotated[float, Field(ge=-90, le=90)] = 47.397742
    lon: Annotated[float, Field(ge=-180, le=180)] = 8.545594
    alt: Annotated[float, Field(ge=-500, le=9000)] = 488.0  # metres above WGS84 ellipsoid


class FleetConfig(_Section):
    """Vehicles and their limits (Table 3), and how they move (not in the paper)."""

    uavs: Annotated[int, Field(ge=1, le=64)] = 2
    ugvs: Annotated[int, Field(ge=1, le=64)] = 2
    uav_max_distance_km: PositiveFloat = 1.5  # D_m
    ugv_capacity: PositiveFloat = 100.0  # Q_m
    uav_speed_mps: PositiveFloat = 10.0
    ugv_speed_mps: PositiveFloat = 2.0
    survey_altitude_m: Annotated[float, Field(gt=0, le=500)] = 30.0
    sensing_dwell_s: NonNegativeFloat = 5.0
    cleaning_dwell_s: NonNegativeFloat = 30.0
    uav_flavor: Literal["px4", "ardupilot"] = "px4"
    ugv_flavor: Literal["px4", "ardupilot"] = "ardupilot"


class HazardConfig(_Section):
    """Ground truth hazard dynamics (owned by the simulator)."""

    carrying_capacity: PositiveFloat = 200.0  # K
    spread_coefficient: NonNegativeFloat = 0.01  # phi
    spread_distance_unit: Literal["m", "km"] = "m"  # METHOD.md: metres
    initial_max: PositiveFloat = 100.0  # H_i(0) ~ U(0, initial_max)
    growth_rate_max: NonNegativeFloat = 0.1  # rho_max; rho_i ~ U(0, rho_max)
    safe_level: PositiveFloat = 1.0  # h_safe
    noise_std: NonNegativeFloat = 5.0  # sigma_eps of the sensors
    clip_readings: bool = True  # y = max(H + eps, 0)
    removal: Literal["available", "planned"] = "available"  # UGV removes min(H, Q_unit, tank)


class BeliefConfig(_Section):
    """The time-weighted Bayesian belief (Algorithm 1 and propagation, Table 2)."""

    prior_mean: NonNegativeFloat = 0.0  # mu_0
    prior_variance: PositiveFloat = 100.0  # sigma_0^2
    noise_std: PositiveFloat = 5.0  # sigma_eps as the planner assumes it
    decay: NonNegativeFloat = 0.5  # lambda
    variance_growth: NonNegativeFloat = 0.5  # gamma
    gradient_smoothing: Annotated[float, Field(ge=0, le=1)] = 0.3  # alpha
    max_variance: PositiveFloat = 100.0  # sigma_max^2 (not in the paper)
    residual_boost: NonNegativeFloat = 100.0  # zeta
    mean_anchor: Literal["observation_or_cleaning", "observation"] = "observation_or_cleaning"


class ScoringConfig(_Section):
    """Sensing priorities."""

    beta: NonNegativeFloat = 20.0  # exploration weight of BUCB
    distance_penalty_per_km: NonNegativeFloat = 0.1  # kappa
    baseline_score_scale: PositiveFloat = 1.0  # METHOD.md: paper's 0-1 scores; 200 = BUCB range
    # Point-Estimate's "unvisited sites are prioritized": sites never observed
    # (literal), or also sites whose latest reading is 0 (a clipped reading)
    point_estimate_top: Literal["never_observed", "zero_reading"] = "never_observed"


class CleaningConfig(_Section):
    """Cleaning values and loads."""

    unit_removal: PositiveFloat = 25.0  # Q_unit
    copy_prize: Literal["site", "remaining"] = "site"  # prize of copy k: mu*R_k or mu_k*R_k


class RoutingConfig(_Section):
    """Both VRPPs and the solver settings (iteration-based stops, so runs repeat exactly)."""

    cost_per_km: PositiveFloat = 1.0  # c
    # the sensing search: "ils", the team-orienteering search of planner/orienteering.py
    # (measured by benchmarks/routing.py against 30-s PyVRP runs, README "Routing speed":
    # 800 iterations have a third less gap than PyVRP's 400 at a third of its CPU), or
    # "pyvrp", PyVRP's search (the keys down to sensing_drop_add are its own)
    sensing_solver: Literal["ils", "pyvrp"] = "ils"
    sensing_iterations: Annotated[int, Field(ge=1)] = 800
    # more starts run on more threads when the machine has them (the same routes on any)
    sensing_starts: Annotated[int, Field(ge=1, le=64)] = 1
    # "ils": iterations without a new best before a fresh start from random sites
    # (0 = never)
    sensing_restart_after: Annotated[int, Field(ge=0)] = 25
    sensing_neighbours: Annotated[int, Field(ge=1)] = 15
    sensing_max_perturbations: Annotated[int, Field(ge=1)] = 40
    sensing_history_length: Annotated[int, Field(ge=1)] = 20
    sensing_penalty_updates: Annotated[int, Field(ge=1)] = 50  # PyVRP's default is 500
    # a search whose best plan still senses nothing after this many iterations stops:
    # nothing pays (a stalled baseline's tiny scores); 0 = never stop early
    sensing_empty_patience: Annotated[int, Field(ge=0)] = 20
    # the sensing search's first distance penalty as a multiple of the largest prize per
    # unit of the range (0 = PyVRP's fixed midpoint, 50,000, whatever the prizes; README,
    # "Routing speed")
    sensing_penalty_scale: Annotated[float, Field(ge=0)] = 60.0
    # one or two UAVs and at most this many sites worth sensing: the optimum by enumeration
    # (a few ms up to 13 sites, where the search can stay in a poor arrangement); 0 = never
    sensing_exact_max_sites: Annotated[int, Field(ge=0, le=16)] = 13
    # after the search, drop-add moves (one site out of a route, one in at its cheapest
    # place) until none pays: what PyVRP's in-place replacements miss at a route's range
    sensing_drop_add: bool = True
    cleaning_iterations: Annotated[int, Field(ge=1)] = 50
    cleaning_neighbours: Annotated[int, Field(ge=1)] = 10
    history_length: Annotated[int, Field(ge=1)] = 100  # the cleaning search's
    # fleets of this many UGVs or more: loads assigned first, then one PyVRP route per UGV
    # (one instance for the whole fleet needs a distance matrix per UGV over every copy)
    cleaning_split_from_ugvs: Annotated[int, Field(ge=1)] = 4
    # load assignments with more (copy, UGV) pairs than this: tank by tank, not the MIP
    cleaning_mip_max_columns: Annotated[int, Field(ge=1)] = 1000


class RunConfig(_Section):
    max_rounds: Annotated[int, Field(ge=1, le=10_000)] = 50  # T


class Scenario(_Section):
    """A whole scenario file."""

    name: Annotated[str, Field(min_length=1, pattern=r"^[A-Za-z0-9_.\-]+$")]
    description: str = ""
    sites: SitesConfig = SitesConfig()
    home: HomeConfig = HomeConfig()
    fleet: FleetConfig = FleetConfig()
    hazard: HazardConfig = HazardConfig()
    belief: BeliefConfig = BeliefConfig()
    scoring: ScoringConfig = ScoringConfig()
    cleaning: CleaningConfig = CleaningConfig()
    routing: RoutingConfig = RoutingConfig()
    run: RunConfig = RunConfig()

    def with_overrides(self, **sections: dict[str, Any]) -> Scenario:
        """A copy with some fields of some sections replaced, validated again.

        ``scenario.with_overrides(hazard={"growth_rate_max": 0.05})``.
        """
        data = self.model_dump()
        for section, values in sections.items():
            if section not in data or not isinstance(data[section], dict):
                raise ScenarioError(f"{self.name}: no section {section!r} to override")
            data[section].update(values)
        return _validate(data, source=self.name)


def parse_overrides(items: list[str] | tuple[str, ...]) -> dict[str, dict[str, Any]]:
    """``["routing.sensing_iterations=400", ...]`` as :meth:`Scenario.with_overrides`
    takes them: ``{"routing": {"sensing_iterations": 400}}``. A value is read as TOML
    (``400``, ``60.0``, ``true``, ``"text"``), a bare word as a string
    (``scoring.point_estimate_top=zero_reading``); the sections and keys are checked when
    the overrides are applied."""
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        name, sep, text = item.partition("=")
        section, dot, key = name.strip().partition(".")
        if not sep or not dot or not section or not key or "." in key:
            raise ScenarioError(f"override {item!r}: want SECTION.KEY=VALUE "
                                "(e.g. routing.sensing_iterations=400)")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        out.setdefault(section, {})[key] = value
    return out


def _format_error(error: ValidationError, source: str) -> str:
    first = error.errors()[0]
    field = ".".join(str(part) for part in first["loc"]) or "(top level)"
    kind = first["type"]
    if kind == "extra_forbidden":
        problem = "unknown key"
    elif kind == "missing":
        problem = "required key is missing"
    else:
        problem = f"{first['msg']} (got {first.get('input')!r})"
    more = len(error.errors()) - 1
    suffix = f" (and {more} more problem{'s' if more > 1 else ''})" if more else ""
    return f"{source}: {field}: {problem}{suffix}"


def _check_reach(scenario: Scenario, source: str) -> None:
    corner_km = scenario.sites.half_width_km * math.sqrt(2.0)
    reach_km = scenario.fleet.uav_max_distance_km / 2.0
    if corner_km > reach_km * (1.0 + 1e-12):
        raise ScenarioError(
            f"{source}: sites.half_width_km: the map's corners lie {corner_km:.4g} km from the "
            f"depot, beyond the UAVs' reach of {reach_km:.4g} km out and back "
            f"(fleet.uav_max_distance_km = {scenario.fleet.uav_max_distance_km:g}); sites there "
            f"could never be sensed: use half_width_km <= {reach_km / math.sqrt(2.0):.4g} or a "
            "longer range")


def _validate(data: dict[str, Any], source: str) -> Scenario:
    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as error:
        raise ScenarioError(_format_error(error, source)) from None
    _check_reach(scenario, source)
    return scenario


def reading_bounds(scenario: Scenario) -> tuple[float, float]:
    """``(low, high)``: the values a hazard reading of ``scenario`` can plausibly take.

    A reading is ``y = max(H + eps, 0)`` with the true hazard ``H`` in ``[0, K]``
    (``hazard.carrying_capacity``) and ``eps ~ N(0, sigma^2)`` (METHOD.md, "Sensing"),
    so ``high = K + READING_NOISE_MARGIN * sigma`` with ``sigma`` the larger of the
    sensors' and the planner's noise (``hazard.noise_std``, ``belief.noise_std``), and
    ``low = 0`` (``-READING_NOISE_MARGIN * sigma`` when ``hazard.clip_readings`` is off).
    """
    sigma = max(scenario.hazard.noise_std, scenario.belief.noise_std)
    margin = READING_NOISE_MARGIN * sigma
    low = 0.0 if scenario.hazard.clip_readings else -margin
    return low, scenario.hazard.carrying_capacity + margin


def parse_scenario(text: str, source: str = "<scenario>") -> Scenario:
    """Parse and validate scenario TOML text (at most :data:`MAX_SCENARIO_BYTES` of UTF-8)."""
    if len(text) > MAX_SCENARIO_BYTES or len(text.encode("utf-8")) > MAX_SCENARIO_BYTES:
        raise ScenarioError(f"{source}: scenario text is larger than {MAX_SCENARIO_BYTES} "
                            "bytes; a scenario file is a few hundred bytes")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError(f"{source}: not valid TOML: {error}") from None
    return _validate(data, source)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file; every failure is one ScenarioError line.

    At most :data:`MAX_SCENARIO_BYTES` + 1 bytes are read: a bigger file (or a pipe or
    device that never ends) is refused before anything is parsed.
    """
    path = Path(path)
    try:
        with path.open("rb") as stream:
            raw = stream.read(MAX_SCENARIO_BYTES + 1)
        if len(raw) > MAX_SCENARIO_BYTES:
            raise ScenarioError(f"{path}: scenario file is larger than {MAX_SCENARIO_BYTES} "
                                "bytes (1 MiB); a scenario file is a few hundred bytes")
        text = raw.decode("utf-8").replace("\r\n", "\n").replace("\r", "\n")  # as read_text
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such scenario file") from None
    except IsADirectoryError:
        raise ScenarioError(f"{path}: is a directory, not a scenario file") from None
    except (OSError, UnicodeDecodeError) as error:
        raise ScenarioError(f"{path}: cannot read scenario file: {error}") from None
    return parse_scenario(text, source=str(path))
