"""Scenario files: the paper's defaults, and one clear line for every kind of bad input."""

from pathlib import Path

import pytest

from hazmodel.errors import ScenarioError
from hazmodel.scenario import load_scenario, parse_scenario

MISSIONS = Path(__file__).resolve().parents[2] / "missions"


def test_shipped_scenarios_match_table_4_and_the_paper_defaults():
    """scenario1-3: 20/50/50 sites, 2/2/2 UAVs, 2/2/3 UGVs; Tables 2-3 values by default."""
    shapes = {}
    for name in ("scenario1", "scenario2", "scenario3"):
        s = load_scenario(MISSIONS / f"{name}.toml")
        assert s.name == name
        shapes[name] = (s.sites.count, s.fleet.uavs, s.fleet.ugvs)
    assert shapes == {"scenario1": (20, 2, 2), "scenario2": (50, 2, 2), "scenario3": (50, 2, 3)}
    s = load_scenario(MISSIONS / "scenario1.toml")
    assert (s.hazard.carrying_capacity, s.hazard.spread_coefficient, s.hazard.noise_std) == (
        200.0, 0.01, 5.0)
    assert (s.belief.prior_mean, s.belief.prior_variance, s.belief.decay) == (0.0, 100.0, 0.5)
    assert (s.belief.variance_growth, s.belief.gradient_smoothing) == (0.5, 0.3)
    assert (s.scoring.beta, s.belief.residual_boost, s.hazard.growth_rate_max) == (20.0, 100.0, 0.1)
    assert (s.fleet.uav_max_distance_km, s.cleaning.unit_removal, s.fleet.ugv_capacity) == (
        1.5, 25.0, 100.0)
    assert (s.routing.cost_per_km, s.scoring.distance_penalty_per_km, s.run.max_rounds) == (
        1.0, 0.1, 50)
    assert s.sites.half_width_km == 0.5 and s.hazard.spread_distance_unit == "m"


@pytest.mark.parametrize(
    "text, expected",
    [
        ('name = "x"\n[fleet]\nugvs = 2\nwheels = 4\n', "x.toml: fleet.wheels: unknown key"),
        ('name = "x"\n[fleet]\nugv_capacity = -5\n',
         "x.toml: fleet.ugv_capacity: Input should be greater than 0 (got -5)"),
        ('name = "x"\n[fleet]\nuav_max_distance_km = 0\n',
         "x.toml: fleet.uav_max_distance_km: Input should be greater than 0 (got 0)"),
        ('[fleet]\nugvs = 2\n', "x.toml: name: required key is missing"),
        ('name = "x"\n[hazard]\nspread_distance_unit = "ft"\n',
         "x.toml: hazard.spread_distance_unit: Input should be 'm' or 'km' (got 'ft')"),
        ('name = "x"\nfleet = [\n', "x.toml: not valid TOML"),
        ('name = "x"\nplanet = "mars"\n', "x.toml: planet: unknown key"),
    ],
)
def test_bad_scenarios_give_one_line_naming_field_and_problem(tmp_path, text, expected):
    """Unknown key, negative capacity, zero range, missing name, bad enum, bad TOML."""
    path = tmp_path / "x.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert "\n" not in message
    wanted = str(tmp_path / expected)
    if "TOML" in expected:
        assert message.startswith(wanted)
    else:
        assert message == wanted


def test_missing_file_and_directory_are_clear(tmp_path):
    """A path that is not there, or a directory, is named in the error."""
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "nope.toml")
    with pytest.raises(ScenarioError, match="is a directory"):
        load_scenario(tmp_path)


def test_overrides_are_validated_again():
    """with_overrides changes a field and rejects an invalid one like a file would."""
    s = parse_scenario('name = "x"')
    assert s.with_overrides(hazard={"growth_rate_max": 0.05}).hazard.growth_rate_max == 0.05
    with pytest.raises(ScenarioError, match="fleet.ugv_capacity"):
        s.with_overrides(fleet={"ugv_capacity": 0})


def test_command_line_overrides_are_read_as_toml_and_checked_when_applied():
    """``SECTION.KEY=VALUE`` or ``SECTION.TABLE.KEY=VALUE`` (``--set``): the value is read
    as TOML (integers, floats, booleans, quoted strings), a bare word as a string; a
    malformed item is refused at once, an unknown section or key, or a value out of range,
    when applied, naming it."""
    from hazmodel.scenario import parse_overrides

    items = ["routing.sensing.iterations=400", "routing.cost_per_km = 60.5",
             "scoring.point_estimate_top=zero_reading", 'name.x="q"', "run.max_rounds=7"]
    got = parse_overrides(items)
    assert got == {"routing": {"sensing": {"iterations": 400}, "cost_per_km": 60.5},
                   "scoring": {"point_estimate_top": "zero_reading"}, "name": {"x": "q"},
                   "run": {"max_rounds": 7}}
    assert type(got["routing"]["sensing"]["iterations"]) is int
    s = parse_scenario('name = "x"').with_overrides(
        **parse_overrides(items[:3] + items[4:]))
    assert (s.routing.sensing.iterations, s.routing.cost_per_km,
            s.scoring.point_estimate_top, s.run.max_rounds) == (400, 60.5, "zero_reading", 7)
    for bad in ("routing.sensing.iterations", "routing=3", ".x=1", "routing.=1",
                "a.b.c.d=1", "routing..x=1"):
        with pytest.raises(ScenarioError, match="want SECTION.KEY=VALUE"):
            parse_overrides([bad])
    base = parse_scenario('name = "x"')
    for item, needle in (("routing.nope=1", "routing.nope: unknown key"),
                         ("nosuch.key=1", "no section 'nosuch'"),
                         ("a.b.c=1", "no section 'a'"),
                         ("routing.sensing.iterations=-1", "routing.sensing.iterations"),
                         ("routing.sensing.restart_after=-1", "restart_after"),
                         ("routing.sensing_iterations=400",
                          "routing.sensing_iterations: now routing.sensing.iterations")):
        with pytest.raises(ScenarioError, match=needle):
            base.with_overrides(**parse_overrides([item]))
