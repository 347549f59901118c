"""The scenario's ``[routing]`` section: the cost of travel and one settings model per solver.

Layout::

    [routing]
    cost_per_km = 1.0            # c, both VRPPs

    [routing.sensing]            # the sensing search: SISRSettings, ILSSettings or PyVRPSettings
    solver = "pyvrp"             # "sisr" (the default), "ils" or "pyvrp"; only its keys
    iterations = 1500

    [routing.cleaning]           # the cleaning VRPP: CleaningSettings
    iterations = 50

``[routing.sensing]`` is a union told apart by ``solver`` (``"sisr"`` when it is left
out): each model holds only the keys its solver reads (``planner/routing/sensing_sisr.py``,
``planner/routing/sensing_ils.py``, ``planner/routing/sensing_pyvrp.py``;
``exact_max_sites`` is read before any, by ``planner/routing/sensing_exact.py``). The
team-orienteering search ``"ils"`` was the default until issue 28: scenarios stored with
it (journals, experiment runs) name it and plan as they did. Every model is frozen and refuses unknown keys;
stops are counted in iterations, so a run repeats exactly on any machine. Where a key
says "0 = never", 0 turns the step off.

Compatibility: until issue 23 these were 18 flat keys of ``[routing]``
(``sensing_iterations``, ``history_length``, ``cleaning_split_from_ugvs``, ...:
:data:`FLAT_KEYS`). Journals and experiment runs store ``Scenario.model_dump()``, so a
stored scenario may hold them: :class:`RoutingConfig` migrates them when it is
validated (:func:`migrate_flat_keys`; the keys the chosen solver never read are dropped;
no ``sensing_solver``: ``"ils"``, the default of that layout).
A scenario file or an override that spells a flat key is refused by
:mod:`hazmodel.scenario` with the new spelling (:func:`new_spelling`).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag, model_validator

__all__ = [
    "FLAT_KEYS", "SENSING_SOLVERS", "CleaningSettings", "ILSSettings", "PyVRPSettings",
    "RoutingConfig", "SISRSettings", "SensingSettings", "merge_sensing", "migrate_flat_keys",
    "new_spelling",
]

Iterations = Annotated[int, Field(ge=1)]
Starts = Annotated[int, Field(ge=1, le=64)]  # more starts run on more threads, same routes
# a search whose best plan still senses nothing after this many iterations stops: nothing
# pays (a stalled baseline's tiny scores); 0 = never stop early
EmptyPatience = Annotated[int, Field(ge=0)]
# one or two UAVs and at most this many sites worth sensing: the optimum by enumeration
# (a few ms up to 13 sites, where a search can stay in a poor arrangement); 0 = never
ExactMaxSites = Annotated[int, Field(ge=0, le=16)]


class _Settings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SISRSettings(_Settings):
    """Ruin and recreate by string removals (``planner/routing/sisr.py``), the sensing
    default at every size: ``iterations_per_site`` iterations per site offered, at most
    ``max_iterations``, unless ``iterations`` fixes them (an iteration costs about the
    same at 50 sites as at 1,000; the figures that chose them: docs/routing.md and
    docs/scale.md)."""

    solver: Literal["sisr"] = "sisr"
    iterations: Annotated[int, Field(ge=0)] = 0  # a fixed count (0 = by the sites)
    iterations_per_site: Iterations = 60
    max_iterations: Iterations = 10000
    starts: Starts = 1
    # the nearest sites each site's insertions and ruins look at (granular neighbourhood)
    candidates: Annotated[int, Field(ge=1)] = 20
    # the sites one ruin takes out on average, and at most in one string of a route
    mean_removed: Annotated[int, Field(ge=1)] = 15
    max_string: Annotated[int, Field(ge=1)] = 15
    empty_patience: EmptyPatience = 20
    exact_max_sites: ExactMaxSites = 13
    # where the range binds: more than ``bound_above_sites`` sites offered and the first
    # plan leaves at least ``bound_unvisited`` of them out (which to leave out is the hard
    # part: 6-13% at 200 sites, at most 0.4% at 500 and 1,000), ``bound_starts`` searches
    # in all, the ones after the first ``starts`` with ``bound_share`` of the iterations,
    # the best kept (docs/scale.md); 1 = never
    bound_above_sites: Annotated[int, Field(ge=0)] = 100
    bound_unvisited: Annotated[float, Field(gt=0, le=1)] = 0.01
    bound_starts: Starts = 2
    bound_share: Annotated[float, Field(gt=0, le=1)] = 0.7
    # at most ``small_max_sites`` sites offered: each start is ``small_starts`` searches
    # of all the iterations from derived seeds (on threads), the best kept: a small
    # instance's search ends now and then in another region of the area than the best
    # plan, and costs little (docs/routing.md); 1 = never
    small_max_sites: Annotated[int, Field(ge=0)] = 100
    small_starts: Starts = 2
    # at most this many sites offered: each search's plan polished by the
    # team-orienteering local search and drop-and-refill (planner/routing/polish.py; its
    # cost grows with the square of the sites); 0 = never
    polish_max_sites: Annotated[int, Field(ge=0)] = 100

    def iterations_for(self, sites: int) -> int:
        """The iterations of one search over ``sites`` sites offered."""
        if self.iterations:
            return self.iterations
        return min(self.max_iterations, self.iterations_per_site * max(sites, 1))

    def searches_per_start(self, sites: int) -> int:
        """The searches each start runs with ``sites`` sites offered."""
        return self.small_starts if sites <= self.small_max_sites else 1

    def starts_for(self, sites: int, unvisited: int) -> int:
        """The searches of a solve over ``sites`` sites offered whose first ``starts``
        searches' best plan leaves ``unvisited`` of them out: ``starts``, or
        ``bound_starts`` where the range binds on more than ``bound_above_sites``."""
        if sites > self.bound_above_sites and unvisited >= self.bound_unvisited * sites:
            return max(self.starts, self.bound_starts)
        return self.starts

    def bound_iterations_for(self, sites: int) -> int:
        """The iterations of each search added where the range binds."""
        return max(1, round(self.bound_share * self.iterations_for(sites)))


class ILSSettings(_Settings):
    """The team-orienteering search (``planner/routing/ils.py``), the sensing default until
    issue 28 (it does not scale: its local search grows with the square of the sites)."""

    solver: Literal["ils"] = "ils"
    iterations: Iterations = 800
    starts: Starts = 1
    # iterations without a new best before a fresh start from random sites (0 = never)
    restart_after: Annotated[int, Field(ge=0)] = 25
    empty_patience: EmptyPatience = 20
    exact_max_sites: ExactMaxSites = 13


class PyVRPSettings(_Settings):
    """PyVRP's iterated local search on the sensing VRPP (``planner/routing/sensing_pyvrp.py``;
    the 200- and 500-site scenarios keep it, with the settings measured there)."""

    solver: Literal["pyvrp"] = "pyvrp"
    iterations: Iterations = 800
    starts: Starts = 1
    neighbours: Annotated[int, Field(ge=1)] = 15
    max_perturbations: Annotated[int, Field(ge=1)] = 40
    history_length: Annotated[int, Field(ge=1)] = 20  # the late-acceptance history
    penalty_updates: Annotated[int, Field(ge=1)] = 50  # PyVRP's default is 500
    empty_patience: EmptyPatience = 20
    # the first distance penalty as a multiple of the largest prize per unit of the range
    # (0 = PyVRP's fixed midpoint, 50,000, whatever the prizes)
    penalty_scale: Annotated[float, Field(ge=0)] = 60.0
    exact_max_sites: ExactMaxSites = 13
    # after the search, drop-add moves (one site out of a route, one in at its cheapest
    # place) until none pays: what PyVRP's in-place replacements miss at a route's range
    drop_add: bool = True


#: the sensing solvers by the name ``[routing.sensing] solver`` gives them
SENSING_SOLVERS: dict[str, type[_Settings]] = {
    "sisr": SISRSettings, "ils": ILSSettings, "pyvrp": PyVRPSettings}
_DEFAULT_SOLVER = "sisr"
_FLAT_DEFAULT_SOLVER = "ils"  # the default when the flat keys were written


def _solver_of(value: Any) -> Any:
    """The tag of a ``[routing.sensing]`` table: its ``solver``, ``"sisr"`` when left out."""
    if isinstance(value, dict):
        return value.get("solver", _DEFAULT_SOLVER)
    return getattr(value, "solver", None)


SensingSettings = Annotated[
    Annotated[SISRSettings, Tag("sisr")] | Annotated[ILSSettings, Tag("ils")]
    | Annotated[PyVRPSettings, Tag("pyvrp")],
    Discriminator(_solver_of),
]


class CleaningSettings(_Settings):
    """The cleaning VRPP (``planner/routing/cleaning.py``): PyVRP's search from the load
    assignment's warm start (``planner/routing/loads.py``)."""

    iterations: Iterations = 50
    neighbours: Annotated[int, Field(ge=1)] = 10
    history_length: Annotated[int, Field(ge=1)] = 100
    # fleets of this many UGVs or more: loads assigned first, then one PyVRP route per UGV
    # (one instance for the whole fleet needs a distance matrix per UGV over every copy)
    split_from_ugvs: Annotated[int, Field(ge=1)] = 4
    # load assignments with more (copy, UGV) pairs than this: tank by tank, not the MIP
    mip_max_columns: Annotated[int, Field(ge=1)] = 1000


#: the flat ``[routing]`` keys of scenarios stored before issue 23: old key -> (table, key)
FLAT_KEYS: dict[str, tuple[str, str]] = {
    **{f"sensing_{key}": ("sensing", key) for key in (
        "solver", "iterations", "starts", "restart_after", "neighbours", "max_perturbations",
        "history_length", "penalty_updates", "empty_patience", "penalty_scale",
        "exact_max_sites", "drop_add")},
    "cleaning_iterations": ("cleaning", "iterations"),
    "cleaning_neighbours": ("cleaning", "neighbours"),
    "history_length": ("cleaning", "history_length"),
    "cleaning_split_from_ugvs": ("cleaning", "split_from_ugvs"),
    "cleaning_mip_max_columns": ("cleaning", "mip_max_columns"),
}


def _only_of(key: str) -> str | None:
    """The one sensing solver that has ``key``, or None (every one has it, or none)."""
    owners = [name for name, model in SENSING_SOLVERS.items() if key in model.model_fields]
    return owners[0] if len(owners) == 1 else None


def new_spelling(flat_key: str, dotted: bool = False) -> str:
    """Where a flat key lives now: ``[routing.sensing] iterations`` (a file's spelling) or,
    ``dotted``, ``routing.sensing.iterations`` (``--set``'s), with the solver it needs."""
    table, key = FLAT_KEYS[flat_key]
    where = f"routing.{table}.{key}" if dotted else f"[routing.{table}] {key}"
    solver = _only_of(key) if table == "sensing" else None
    return where + (f' (solver "{solver}" only)' if solver else "")


def _keys_of(solver: Any) -> set[str] | None:
    model = SENSING_SOLVERS.get(solver) if isinstance(solver, str) else None
    return None if model is None else set(model.model_fields)


def migrate_flat_keys(data: Any) -> Any:
    """A stored ``[routing]`` table with the flat keys in the nested layout: each flat key
    moved to its table (:data:`FLAT_KEYS`), the sensing keys the chosen solver does not
    read dropped (it never read them). Anything else is returned as it is."""
    if not isinstance(data, dict) or not any(key in FLAT_KEYS for key in data):
        return data
    if "sensing" in data or "cleaning" in data:
        raise ValueError("mixes the flat keys of [routing] with [routing.sensing] or "
                         "[routing.cleaning]")
    out: dict[str, Any] = {k: v for k, v in data.items() if k not in FLAT_KEYS}
    tables: dict[str, dict[str, Any]] = {"sensing": {}, "cleaning": {}}
    for flat, (table, key) in FLAT_KEYS.items():
        if flat in data:
            tables[table][key] = data[flat]
    tables["sensing"].setdefault("solver", _FLAT_DEFAULT_SOLVER)
    keep = _keys_of(tables["sensing"]["solver"])
    if keep is not None:
        tables["sensing"] = {k: v for k, v in tables["sensing"].items() if k in keep}
    return {**out, **tables}


def merge_sensing(current: dict[str, Any], given: dict[str, Any]) -> dict[str, Any]:
    """``[routing.sensing]`` with the keys ``given`` replaced. A ``solver`` other than the
    current one switches solver: the current keys the new solver lacks are dropped, and
    so are those at the current solver's default (``"sisr"``'s ``iterations = 0``, by
    the sites, is no count for another solver); the others are kept; the keys given with
    it are validated as its own."""
    was = current.get("solver", _DEFAULT_SOLVER)
    solver = given.get("solver", was)
    if solver != was:
        keep = _keys_of(solver) or {"solver"}
        model = SENSING_SOLVERS.get(was) if isinstance(was, str) else None
        defaults = model().model_dump() if model is not None else {}
        current = {k: v for k, v in current.items()
                   if k in keep and (k == "solver" or k not in defaults or v != defaults[k])}
    return {**current, **given}


class RoutingConfig(_Settings):
    """Both VRPPs: the travel cost, the sensing solver's settings, the cleaning solver's."""

    cost_per_km: Annotated[float, Field(gt=0)] = 1.0  # c
    sensing: SensingSettings = SISRSettings()
    cleaning: CleaningSettings = CleaningSettings()

    @model_validator(mode="before")
    @classmethod
    def _stored_flat_keys(cls, data: Any) -> Any:
        return migrate_flat_keys(data)
