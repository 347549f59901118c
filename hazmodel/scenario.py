"""Scenario files: every parameter of docs/method.md, with the paper's values as defaults.

A scenario is a TOML file validated by pydantic. Unknown keys, out-of-range
values and missing files raise :class:`~hazmodel.errors.ScenarioError` with one
line naming the file, the field and the problem. The paper's Tables 2-4 give
the defaults; the places docs/method.md settles are named options whose default is
the choice of docs/method.md.

Example (``missions/scenario1.toml``)::

    name = "scenario1"
    [sites]
    count = 20
    [fleet]
    uavs = 2
    ugvs = 2

The ``[routing]`` section nests one table per solver (``[routing.sensing]`` with only the
chosen solver's keys, ``[routing.cleaning]``): :mod:`hazmodel.routing`. A file that still
spells a flat routing key of before issue 23 (``sensing_iterations``) is refused in one
line naming its new place; a stored scenario with them (a journal, an experiment's runs)
is migrated.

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
(``y = max(H + eps, 0)`` with ``H`` in ``[0, K]``, docs/method.md "Sensing"); the
planner refuses and counts readings outside it.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    create_model,
    field_validator,
    model_serializer,
)

from hazmodel.area import AreaSpec
from hazmodel.battery import check_packs
from hazmodel.errors import ScenarioError
from hazmodel.ground_files import check_ground, load_ground_files
from hazmodel.routing import FLAT_KEYS, SENSING_SOLVERS, RoutingConfig, merge_sensing, new_spelling
from hazmodel.sites_file import SitePoint

__all__ = [
    "MAX_SCENARIO_BYTES", "READING_NOISE_MARGIN", "AreaConfig", "BeliefConfig", "CleaningConfig",
    "FleetConfig", "HazardConfig", "HomeConfig", "NonNegativeFloat", "PositiveFloat",
    "RunConfig", "Scenario", "ScoringConfig", "SitesConfig", "TruthConfig",
    "load_scenario", "parse_scenario", "reading_bounds", "scenario_from_stored",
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
    """Where the sites are. Random layouts are drawn per seed (paper: uniform in the square),
    unless ``file`` names the team's own (:mod:`hazmodel.sites_file`): ``points`` are then
    its points as loaded (written by the loader, never by hand), ``count`` their number."""

    count: Annotated[int, Field(ge=1, le=1000)] = 20
    half_width_km: PositiveFloat = 0.5  # map [-0.5, 0.5]^2 km, depot at the origin
    file: str | None = None  # relative to the scenario file
    points: tuple[SitePoint, ...] = ()


class AreaConfig(_Section):
    """The operating area, the no-go zones and the rally points (:mod:`hazmodel.area`):
    ``plan`` names a QGroundControl ``.plan`` (relative to the scenario file), ``fence`` is
    what it holds as loaded (written by the loader); routes keep ``margin_m`` from every
    zone and from the area's edge (:mod:`hazmodel.ground`)."""

    plan: str | None = None
    margin_m: Annotated[float, Field(gt=0, le=1000)] = 10.0
    fence: AreaSpec | None = None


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
    # packs (hazmodel/battery.py): a full pack's minutes at cruise (absent: D_m alone),
    # the reserve the planner keeps, the minutes a swap takes at home (absent: no swap)
    uav_endurance_min: PositiveFloat | None = None
    ugv_endurance_min: PositiveFloat | None = None
    battery_reserve_pct: Annotated[float, Field(ge=0, lt=100)] = 20.0
    battery_swap_min: NonNegativeFloat | None = None


class HazardConfig(_Section):
    """Ground truth hazard dynamics (owned by the simulator)."""

    carrying_capacity: PositiveFloat = 200.0  # K
    spread_coefficient: NonNegativeFloat = 0.01  # phi
    spread_distance_unit: Literal["m", "km"] = "m"  # docs/method.md: metres
    initial_max: PositiveFloat = 100.0  # H_i(0) ~ U(0, initial_max)
    growth_rate_max: NonNegativeFloat = 0.1  # rho_max; rho_i ~ U(0, rho_max)
    safe_level: PositiveFloat = 1.0  # h_safe
    noise_std: NonNegativeFloat = 5.0  # sigma_eps of the sensors
    clip_readings: bool = True  # y = max(H + eps, 0)
    removal: Literal["available", "planned"] = "available"  # UGV removes min(H, Q_unit, tank)


def _optional(info: Any) -> tuple[Any, None]:
    """A field of :class:`HazardConfig` as an optional one (absent: ``None``), its range kept."""
    kind = Annotated[(info.annotation, *info.metadata)] if info.metadata else info.annotation
    return (kind | None, None)


#: ``[truth]``: the simulated world's own values of some keys of ``[hazard]`` (any key of it,
#: each with its range). The world runs on ``[hazard]`` overridden by them
#: (:attr:`Scenario.world_hazard`); the planner plans with ``[hazard]`` and never sees them
#: (:meth:`Scenario.assumed`). Absent (the default): the world is what the planner assumes.
TruthConfig = create_model(  # type: ignore[call-overload]
    "TruthConfig", __base__=_Section, __doc__="The world's own values of keys of [hazard].",
    **{name: _optional(info) for name, info in HazardConfig.model_fields.items()})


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
    baseline_score_scale: PositiveFloat = 1.0  # docs/method.md: paper's 0-1 scores; 200 = BUCB range
    # Point-Estimate's "unvisited sites are prioritized": sites never observed
    # (literal), or also sites whose latest reading is 0 (a clipped reading)
    point_estimate_top: Literal["never_observed", "zero_reading"] = "never_observed"


class CleaningConfig(_Section):
    """Cleaning values and loads."""

    unit_removal: PositiveFloat = 25.0  # Q_unit
    copy_prize: Literal["site", "remaining"] = "site"  # prize of copy k: mu*R_k or mu_k*R_k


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
    area: AreaConfig = AreaConfig()
    truth: TruthConfig | None = None  # type: ignore[valid-type]

    @field_validator("truth")
    @classmethod
    def _no_empty_truth(cls, truth: Any) -> Any:
        """A ``[truth]`` that names no key is no truth (so it stores and compares as none)."""
        if truth is not None and not any(v is not None for v in truth.model_dump().values()):
            return None
        return truth

    @model_serializer(mode="wrap")
    def _dump(self, handler: Any) -> dict[str, Any]:
        """``[truth]`` as its named keys only, and no ``truth`` at all when it names none
        (a scenario without one dumps as before it existed: journals, stored runs)."""
        data = handler(self)
        truth = data.pop("truth", None)
        named = {k: v for k, v in (truth or {}).items() if v is not None}
        if named:
            data["truth"] = named
        return data

    def truth_keys(self) -> dict[str, Any]:
        """The keys of ``[hazard]`` that ``[truth]`` sets, with the world's values (``{}``:
        none; the world is what the planner assumes)."""
        if self.truth is None:
            return {}
        return {k: v for k, v in self.truth.model_dump().items() if v is not None}

    @property
    def world_hazard(self) -> HazardConfig:
        """The simulated world's hazard: ``[hazard]`` overridden by ``[truth]``."""
        named = self.truth_keys()
        return self.hazard.model_copy(update=named) if named else self.hazard

    def assumed(self) -> Scenario:
        """The scenario as the planner sees it: without ``[truth]`` (the planner plans with
        ``[hazard]``, never with the world's own values)."""
        return self.model_copy(update={"truth": None}) if self.truth is not None else self

    @property
    def has_ground(self) -> bool:
        """Whether the scenario has an operating area (routes then go around its zones)."""
        return self.area.fence is not None

    def site_names(self) -> tuple[str, ...]:
        """Each site's label as the team's file gives it (``""`` where it gives none;
        every one ``""`` for a drawn layout)."""
        if self.sites.points:
            return tuple(p.name for p in self.sites.points)
        return ("",) * self.sites.count

    def with_overrides(self, **sections: dict[str, Any]) -> Scenario:
        """A copy with some keys of some sections replaced, validated again.

        ``scenario.with_overrides(hazard={"growth_rate_max": 0.05})``; a table within a
        section is merged key by key: ``routing={"sensing": {"iterations": 400}}``. A
        ``solver`` given for ``routing.sensing`` switches solver (the keys the new one
        lacks are dropped, the keys given with it must be its own:
        :func:`hazmodel.routing.merge_sensing`). A flat routing key of the layout before
        issue 23 is refused with its new spelling.
        """
        data = self.model_dump()
        if "truth" in sections:
            data.setdefault("truth", {})
        for section, values in sections.items():
            if section not in data or not isinstance(data[section], dict):
                raise ScenarioError(f"{self.name}: no section {section!r} to override")
            if not isinstance(values, dict):
                raise ScenarioError(f"{self.name}: {section}: give keys to override, not "
                                    f"{values!r}")
            if section == "routing":
                _refuse_flat_keys(values, self.name, dotted=True)
            data[section] = _merged(data[section], values, section)
        return _validate(data, source=self.name)


def _merged(current: dict[str, Any], given: dict[str, Any], path: str) -> dict[str, Any]:
    """``current`` with ``given``'s keys, tables merged key by key (``path``: where)."""
    if path == "routing.sensing":
        return merge_sensing(current, given)
    out = dict(current)
    for key, value in given.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merged(out[key], value, f"{path}.{key}")
        else:
            out[key] = value
    return out


def _refuse_flat_keys(routing: Any, source: str, dotted: bool) -> None:
    """A one-line error for the first flat routing key of before issue 23 (each named
    with its new spelling; stored scenarios are migrated, files and overrides are not)."""
    if not isinstance(routing, dict):
        return
    flat = [key for key in routing if key in FLAT_KEYS]
    if flat:
        more = len(flat) - 1
        suffix = f" (and {more} more flat key{'s' if more > 1 else ''})" if more else ""
        raise ScenarioError(f"{source}: routing.{flat[0]}: now "
                            f"{new_spelling(flat[0], dotted)}{suffix}")


_OVERRIDE_FORM = ("want SECTION.KEY=VALUE or SECTION.TABLE.KEY=VALUE "
                  "(e.g. routing.sensing.iterations=400)")


def parse_overrides(items: list[str] | tuple[str, ...]) -> dict[str, dict[str, Any]]:
    """``["routing.sensing.iterations=400", "run.max_rounds=7"]`` as
    :meth:`Scenario.with_overrides` takes them:
    ``{"routing": {"sensing": {"iterations": 400}}, "run": {"max_rounds": 7}}``. A value
    is read as TOML (``400``, ``60.0``, ``true``, ``"text"``), a bare word as a string
    (``scoring.point_estimate_top=zero_reading``, ``routing.sensing.solver=pyvrp``); the
    sections and keys are checked when the overrides are applied."""
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        name, sep, text = item.partition("=")
        path = name.strip().split(".")
        if not sep or not 2 <= len(path) <= 3 or not all(p.strip() for p in path):
            raise ScenarioError(f"override {item!r}: {_OVERRIDE_FORM}")
        path = [p.strip() for p in path]
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        table: dict[str, Any] = out.setdefault(path[0], {})
        for part in path[1:-1]:
            inner = table.setdefault(part, {})
            if not isinstance(inner, dict):
                raise ScenarioError(f"override {item!r}: {'.'.join(path[:-1])} is also "
                                    "given a value")
            table = inner
        if isinstance(table.get(path[-1]), dict):
            raise ScenarioError(f"override {item!r}: {name.strip()} also has keys given")
        table[path[-1]] = value
    return out


def _format_error(error: ValidationError, source: str) -> str:
    first = error.errors()[0]
    loc = list(first["loc"])
    kind = first["type"]
    solver = None
    if loc[:2] == ["routing", "sensing"] and len(loc) > 2 and loc[2] in SENSING_SOLVERS:
        solver = loc.pop(2)  # the tag of the union, not a key of the file
    field = ".".join(str(part) for part in loc) or "(top level)"
    if kind == "extra_forbidden" and solver is not None:
        keys = ", ".join(SENSING_SOLVERS[solver].model_fields)
        problem = f'not a key of solver "{solver}" (its keys: {keys})'
    elif kind == "extra_forbidden":
        problem = "unknown key"
    elif kind == "missing":
        problem = "required key is missing"
    elif kind == "union_tag_not_found":
        problem = f"want a table of the solver's keys (got {first.get('input')!r})"
    elif kind == "union_tag_invalid":
        field += ".solver"
        problem = (f"unknown solver {first['ctx']['tag']!r} (the solvers: "
                   f"{', '.join(SENSING_SOLVERS)})")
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
    if scenario.sites.points:
        check_ground(scenario, source)
    else:
        if scenario.area.fence is not None:
            raise ScenarioError(f"{source}: area: needs the team's sites (sites.file): sites "
                                "drawn at random would fall into the no-go zones")
        _check_reach(scenario, source)
    packs = check_packs(scenario)
    if packs is not None:
        raise ScenarioError(f"{source}: {packs}")
    return scenario


def reading_bounds(scenario: Scenario) -> tuple[float, float]:
    """``(low, high)``: the values a hazard reading of ``scenario`` can plausibly take.

    A reading is ``y = max(H + eps, 0)`` with the true hazard ``H`` in ``[0, K]``
    (``hazard.carrying_capacity``) and ``eps ~ N(0, sigma^2)`` (docs/method.md, "Sensing"),
    so ``high = K + READING_NOISE_MARGIN * sigma`` with ``sigma`` the larger of the
    sensors' and the planner's noise (``hazard.noise_std``, ``belief.noise_std``), and
    ``low = 0`` (``-READING_NOISE_MARGIN * sigma`` when ``hazard.clip_readings`` is off).
    """
    sigma = max(scenario.hazard.noise_std, scenario.belief.noise_std)
    margin = READING_NOISE_MARGIN * sigma
    low = 0.0 if scenario.hazard.clip_readings else -margin
    return low, scenario.hazard.carrying_capacity + margin


def parse_scenario(text: str, source: str = "<scenario>", base: Path | None = None) -> Scenario:
    """Parse and validate scenario TOML text (at most :data:`MAX_SCENARIO_BYTES` of UTF-8);
    ``[sites] file`` and ``[area] plan`` are read relative to ``base`` (default: the
    current folder) by :func:`hazmodel.ground_files.load_ground_files`."""
    if len(text) > MAX_SCENARIO_BYTES or len(text.encode("utf-8")) > MAX_SCENARIO_BYTES:
        raise ScenarioError(f"{source}: scenario text is larger than {MAX_SCENARIO_BYTES} "
                            "bytes; a scenario file is a few hundred bytes")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError(f"{source}: not valid TOML: {error}") from None
    _refuse_flat_keys(data.get("routing"), source, dotted=False)
    load_ground_files(data, Path(".") if base is None else base, source)
    return _validate(data, source)


def scenario_from_stored(data: Any, source: str) -> Scenario:
    """A scenario as a journal or an experiment run stored it (``Scenario.model_dump()``),
    validated as a file is, with the flat routing keys of before issue 23 migrated
    (:func:`hazmodel.routing.migrate_flat_keys`). Every failure is one ScenarioError line."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: a stored scenario is a table (got {type(data).__name__})")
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
    return parse_scenario(text, source=str(path), base=path.parent)
