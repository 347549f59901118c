"""The ``[routing]`` section (hazmodel/routing.py): one settings model per solver, nested;
the flat keys of before issue 23 migrated where stored, refused in files and overrides."""

from pathlib import Path

import pytest
from pydantic import ValidationError

from hazmodel.errors import ScenarioError
from hazmodel.routing import (
    FLAT_KEYS,
    SENSING_SOLVERS,
    CleaningSettings,
    ILSSettings,
    PyVRPSettings,
    RoutingConfig,
    SISRSettings,
    migrate_flat_keys,
)
from hazmodel.scenario import Scenario, load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[2]

#: ``[routing]`` as every stored scenario before issue 23 holds it (a run of the
#: baseline sweep, ``OUT/runs/scenario1__bucb__rho-default__seed0.json``): the defaults
FLAT_DEFAULTS = {
    "cost_per_km": 1.0, "sensing_solver": "ils", "sensing_iterations": 800,
    "sensing_starts": 1, "sensing_restart_after": 25, "sensing_neighbours": 15,
    "sensing_max_perturbations": 40, "sensing_history_length": 20,
    "sensing_penalty_updates": 50, "sensing_empty_patience": 20,
    "sensing_penalty_scale": 60.0, "sensing_exact_max_sites": 13, "sensing_drop_add": True,
    "cleaning_iterations": 50, "cleaning_neighbours": 10, "history_length": 100,
    "cleaning_split_from_ugvs": 4, "cleaning_mip_max_columns": 1000,
}


def test_each_solver_has_its_own_keys_with_the_defaults_of_the_flat_keys():
    """``[routing.sensing]`` holds only its solver's keys; every default of the solvers of
    before issue 23 is the flat key's it replaces (``FLAT_DEFAULTS``), and every flat key
    has a home in one of their models; the default is ruin and recreate (issue 28)."""
    assert set(SISRSettings.model_fields) == {
        "solver", "iterations", "iterations_per_site", "max_iterations", "starts",
        "candidates", "mean_removed", "max_string", "empty_patience", "exact_max_sites",
        "bound_above_sites", "bound_unvisited", "bound_starts", "bound_share",
        "small_max_sites", "small_starts", "polish_max_sites"}
    assert set(ILSSettings.model_fields) == {
        "solver", "iterations", "starts", "restart_after", "empty_patience",
        "exact_max_sites"}
    assert set(PyVRPSettings.model_fields) == {
        "solver", "iterations", "starts", "neighbours", "max_perturbations",
        "history_length", "penalty_updates", "empty_patience", "penalty_scale",
        "exact_max_sites", "drop_add"}
    assert set(CleaningSettings.model_fields) == {
        "iterations", "neighbours", "history_length", "split_from_ugvs", "mip_max_columns"}
    assert set(FLAT_KEYS) == set(FLAT_DEFAULTS) - {"cost_per_km"}
    models = {"cleaning": [CleaningSettings()], "sensing": [ILSSettings(), PyVRPSettings()]}
    for flat, (table, key) in FLAT_KEYS.items():
        holders = [m for m in models[table] if key in type(m).model_fields]
        assert holders, flat
        if key != "solver":
            assert all(getattr(m, key) == FLAT_DEFAULTS[flat] for m in holders), flat
    routing = RoutingConfig()
    assert routing.sensing == SISRSettings() and routing.cleaning == CleaningSettings()
    assert set(SENSING_SOLVERS) == {"sisr", "ils", "pyvrp"}


def test_the_default_search_scales_its_iterations_with_the_sites():
    """``iterations_per_site`` per site offered, at most ``max_iterations``; a fixed
    ``iterations`` overrides both; a solver switch from the default does not carry its
    ``iterations = 0`` (by the sites) to a solver that counts them."""
    s = SISRSettings()
    assert [s.iterations_for(n) for n in (0, 20, 50, 200, 1000)] == [
        60, 1200, 3000, 10000, 10000]
    assert SISRSettings(iterations_per_site=7, max_iterations=100).iterations_for(30) == 100
    assert SISRSettings(iterations=123).iterations_for(1000) == 123
    switched = parse_scenario('name = "x"').with_overrides(
        routing={"sensing": {"solver": "ils"}})
    assert switched.routing.sensing == ILSSettings()
    kept = parse_scenario('name = "x"\n[routing.sensing]\nstarts = 2\n').with_overrides(
        routing={"sensing": {"solver": "pyvrp"}})
    assert kept.routing.sensing == PyVRPSettings(starts=2)


def test_a_second_search_only_where_the_range_binds_above_a_hundred_sites():
    """At most 100 sites offered: ``starts`` whatever the first plan leaves out (the
    paper's scenarios plan as before); above, 2 searches when the first plan leaves at
    least 1% of the sites out, ``starts`` when it visits more; never fewer than
    ``starts``; ``bound_starts = 1`` turns it off; the added search gets 70% of the
    iterations."""
    s = SISRSettings()
    assert [s.starts_for(n, n // 5) for n in (13, 50, 100)] == [1, 1, 1]
    assert [s.starts_for(200, u) for u in (0, 1, 2, 13, 200)] == [1, 1, 2, 2, 2]
    assert [s.starts_for(1000, u) for u in (0, 4, 9, 10)] == [1, 1, 1, 2]
    assert SISRSettings(starts=3).starts_for(200, 50) == 3
    assert SISRSettings(starts=3).starts_for(50, 20) == 3
    assert SISRSettings(bound_starts=1).starts_for(200, 50) == 1
    assert SISRSettings(bound_starts=4, bound_above_sites=20).starts_for(50, 20) == 4
    assert [s.bound_iterations_for(n) for n in (150, 200, 1000)] == [6300, 7000, 7000]


def test_the_models_are_frozen_refuse_unknown_keys_and_keep_the_bounds():
    """Frozen, no extra key, and the flat keys' bounds (iterations >= 1, starts 1..64,
    exact_max_sites 0..16, the rest >= 0 or >= 1 as before)."""
    with pytest.raises(ValidationError):
        ILSSettings().iterations = 5
    for model in (SISRSettings, ILSSettings, PyVRPSettings, CleaningSettings, RoutingConfig):
        with pytest.raises(ValidationError, match="extra"):
            model(nope=1)
    bad = {SISRSettings: {"iterations": -1, "iterations_per_site": 0, "max_iterations": 0,
                          "starts": 65, "candidates": 0, "mean_removed": 0, "max_string": 0,
                          "empty_patience": -1, "exact_max_sites": 17},
           ILSSettings: {"iterations": 0, "starts": 65, "restart_after": -1,
                         "empty_patience": -1, "exact_max_sites": 17},
           PyVRPSettings: {"iterations": 0, "starts": 0, "neighbours": 0,
                           "max_perturbations": 0, "history_length": 0,
                           "penalty_updates": 0, "penalty_scale": -0.5,
                           "exact_max_sites": -1},
           CleaningSettings: {"iterations": 0, "neighbours": 0, "history_length": 0,
                              "split_from_ugvs": 0, "mip_max_columns": 0},
           RoutingConfig: {"cost_per_km": 0.0}}
    for model, keys in bad.items():
        for key, value in keys.items():
            with pytest.raises(ValidationError, match=key):
                model(**{key: value})
    edges = ILSSettings(starts=64, restart_after=0, empty_patience=0, exact_max_sites=0)
    assert (edges.starts, edges.exact_max_sites) == (64, 0)
    assert PyVRPSettings(exact_max_sites=16, penalty_scale=0.0).exact_max_sites == 16


def test_a_file_nests_the_solver_settings_and_the_solver_is_sisr_unless_named():
    """``[routing.sensing]`` without ``solver`` is ruin and recreate (issue 28); with
    ``solver = "ils"`` the team-orienteering search, ``"pyvrp"`` PyVRP's, each with its
    own keys; ``[routing.cleaning]`` the cleaning search's; every scenario file, the 200-,
    500- and 1,000-site ones too, senses with the default's settings (no pins)."""
    s = parse_scenario('name = "x"\n[routing]\ncost_per_km = 2.0\n[routing.sensing]\n'
                       'iterations = 400\n[routing.cleaning]\nsplit_from_ugvs = 6\n')
    assert s.routing.cost_per_km == 2.0
    assert s.routing.sensing == SISRSettings(iterations=400)
    assert s.routing.cleaning == CleaningSettings(split_from_ugvs=6)
    p = parse_scenario('name = "x"\n[routing.sensing]\nsolver = "pyvrp"\nneighbours = 20\n')
    assert p.routing.sensing == PyVRPSettings(neighbours=20)
    i = parse_scenario('name = "x"\n[routing.sensing]\nsolver = "ils"\nrestart_after = 9\n')
    assert i.routing.sensing == ILSSettings(restart_after=9)
    for name in ("scenario1", "scenario2", "scenario3", "scenario200", "scenario500",
                 "scenario1000"):
        sensing = load_scenario(ROOT / "missions" / f"{name}.toml").routing.sensing
        assert sensing == SISRSettings(), name
    assert Scenario.model_validate(s.model_dump(mode="json")) == s  # the dump round-trips
    assert s.model_dump()["routing"]["sensing"]["solver"] == "sisr"


def test_a_key_of_another_solver_or_an_unknown_solver_is_one_line_naming_it(tmp_path):
    """In a file: the key named without the union's tag, with the solver's own keys; an
    unknown solver named with the known ones; a table given as a value."""
    cases = {
        '[routing.sensing]\nneighbours = 20\n':
            'routing.sensing.neighbours: not a key of solver "sisr" (its keys: solver, '
            'iterations, iterations_per_site, max_iterations, starts, candidates, '
            'mean_removed, max_string, empty_patience, exact_max_sites, bound_above_sites, '
            'bound_unvisited, bound_starts, bound_share, small_max_sites, small_starts, '
            'polish_max_sites)',
        '[routing.sensing]\nsolver = "ils"\nneighbours = 20\n':
            'routing.sensing.neighbours: not a key of solver "ils" (its keys: solver, '
            'iterations, starts, restart_after, empty_patience, exact_max_sites)',
        '[routing.sensing]\nsolver = "pyvrp"\nrestart_after = 5\n':
            'routing.sensing.restart_after: not a key of solver "pyvrp"',
        '[routing.sensing]\nsolver = "greedy"\n':
            "routing.sensing.solver: unknown solver 'greedy' (the solvers: sisr, ils, pyvrp)",
        '[routing.sensing]\niterations = -1\n': "routing.sensing.iterations: Input should be",
        '[routing.sensing]\nsolver = "ils"\niterations = 0\n':
            "routing.sensing.iterations: Input should be",
        '[routing]\nsensing = 3\n': "routing.sensing: want a table",
    }
    for i, (text, wanted) in enumerate(cases.items()):
        path = tmp_path / f"s{i}.toml"
        path.write_text(f'name = "x"\n{text}')
        with pytest.raises(ScenarioError) as error:
            load_scenario(path)
        message = str(error.value)
        assert "\n" not in message and message.startswith(f"{path}: {wanted}"), message


def test_a_file_with_a_flat_key_is_refused_with_its_new_spelling(tmp_path):
    """A scenario file still written with the flat keys: one line naming the first flat
    key and where it lives now (its table, and the solver it needs if only one has it)."""
    cases = {
        "sensing_iterations = 400": "routing.sensing_iterations: now [routing.sensing] "
                                    "iterations",
        "history_length = 50": "routing.history_length: now [routing.cleaning] history_length",
        "cleaning_split_from_ugvs = 3": "routing.cleaning_split_from_ugvs: now "
                                        "[routing.cleaning] split_from_ugvs",
        "sensing_neighbours = 9": 'routing.sensing_neighbours: now [routing.sensing] '
                                  'neighbours (solver "pyvrp" only)',
        "sensing_restart_after = 9\nsensing_starts = 2": 'routing.sensing_restart_after: now '
            '[routing.sensing] restart_after (solver "ils" only) (and 1 more flat key)',
    }
    for i, (keys, wanted) in enumerate(cases.items()):
        path = tmp_path / f"x{i}.toml"
        path.write_text(f'name = "x"\n[routing]\n{keys}\n')
        with pytest.raises(ScenarioError) as error:
            load_scenario(path)
        assert str(error.value) == f"{path}: {wanted}"


def test_stored_flat_keys_are_migrated_to_the_nested_layout():
    """What journals and experiment runs stored before issue 23 validates as the same
    scenario nested: each key in its table, the sensing keys the chosen solver never read
    dropped; flat and nested keys together are refused."""
    scenario1 = load_scenario(ROOT / "missions" / "scenario1.toml")
    stored = {**scenario1.model_dump(mode="json"), "routing": dict(FLAT_DEFAULTS)}
    # the search it planned with then, not today's default: it replays as it ran
    then = scenario1.model_copy(update={"routing": RoutingConfig(sensing=ILSSettings())})
    assert Scenario.model_validate(stored) == then
    no_solver = {k: v for k, v in FLAT_DEFAULTS.items() if k != "sensing_solver"}
    assert RoutingConfig.model_validate(no_solver).sensing == ILSSettings()
    pyvrp = {**FLAT_DEFAULTS, "sensing_solver": "pyvrp", "sensing_iterations": 1500,
             "sensing_history_length": 100, "sensing_penalty_scale": 0.0,
             "sensing_drop_add": False, "cleaning_split_from_ugvs": 6}
    routing = RoutingConfig.model_validate(pyvrp)
    assert routing.sensing == PyVRPSettings(iterations=1500, history_length=100,
                                            penalty_scale=0.0, drop_add=False)
    assert routing.cleaning == CleaningSettings(split_from_ugvs=6)
    assert migrate_flat_keys({"cost_per_km": 2.0, "sensing_restart_after": 5,
                              "sensing_neighbours": 3}) == {
        "cost_per_km": 2.0, "sensing": {"restart_after": 5, "solver": "ils"}, "cleaning": {}}
    nested = RoutingConfig().model_dump()
    assert migrate_flat_keys(nested) is nested
    with pytest.raises(ValidationError, match="mixes the flat keys"):
        RoutingConfig.model_validate({**nested, "sensing_iterations": 5})


def test_overrides_merge_tables_and_a_solver_switch_keeps_only_the_new_solvers_keys():
    """``with_overrides(routing={"sensing": {...}})`` changes the keys given; a new
    ``solver`` drops the keys it lacks and keeps the shared ones; keys given with it must
    be its own; a flat key is refused with its ``--set`` spelling."""
    base = parse_scenario('name = "x"\n[routing.sensing]\nsolver = "ils"\niterations = 300\n'
                          'restart_after = 7\n')
    more = base.with_overrides(routing={"sensing": {"starts": 2}, "cleaning": {"iterations": 9}})
    assert more.routing.sensing == ILSSettings(iterations=300, restart_after=7, starts=2)
    assert more.routing.cleaning == CleaningSettings(iterations=9)
    switched = base.with_overrides(routing={"sensing": {"solver": "pyvrp", "neighbours": 20}})
    assert switched.routing.sensing == PyVRPSettings(iterations=300, neighbours=20)
    back = switched.with_overrides(routing={"sensing": {"solver": "ils"}})
    assert back.routing.sensing == ILSSettings(iterations=300)  # restart_after: default
    same = base.with_overrides(routing={"sensing": {"solver": "ils", "starts": 3}})
    assert same.routing.sensing == ILSSettings(iterations=300, restart_after=7, starts=3)
    with pytest.raises(ScenarioError, match='x: routing.sensing.restart_after: not a key of '
                                            'solver "pyvrp"'):
        base.with_overrides(routing={"sensing": {"solver": "pyvrp", "restart_after": 3}})
    with pytest.raises(ScenarioError, match=r"^x: routing.sensing_starts: now "
                                            r"routing.sensing.starts$"):
        base.with_overrides(routing={"sensing_starts": 3})
    with pytest.raises(ScenarioError, match="give keys to override"):
        base.with_overrides(routing=3)
