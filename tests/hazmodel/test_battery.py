"""The packs' model (hazmodel/battery.py) and the scenario keys that set it."""

from __future__ import annotations

from pathlib import Path

import pytest

from hazmodel.battery import check_packs, failsafe_pct, pack_model, reported_pct
from hazmodel.errors import ScenarioError
from hazmodel.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
SC2 = load_scenario(ROOT / "missions" / "scenario2.toml")
PACKS = load_scenario(ROOT / "missions" / "scenario2_packs.toml")


def test_without_the_keys_there_is_no_pack_and_the_defaults_hold():
    assert pack_model(SC2, "uav") is None and pack_model(SC2, "ugv") is None
    fl = SC2.fleet
    assert (fl.uav_endurance_min, fl.ugv_endurance_min, fl.battery_reserve_pct,
            fl.battery_swap_min) == (None, None, 20.0, None)


def test_a_sortie_costs_its_path_its_dwells_and_the_climb():
    """4-minute packs at 10 m/s, 30 m survey altitude (10 s up, 20 s down), 5 s dwells."""
    m = pack_model(PACKS, "uav")
    assert m is not None and m.endurance_s == 240.0 and m.overhead_s == 30.0
    assert m.sortie_s(1.0, 4) == pytest.approx(100.0 + 20.0 + 30.0)
    assert m.sortie_pct(1.0, 4) == pytest.approx(62.5)
    assert m.sortie_s(0.0, 0) == 0.0  # no sortie, no cost
    # above the 20 % reserve: 192 s, less the climb: 162 s = 1.62 km, capped at D_m 1.5
    assert m.range_km(100.0) == pytest.approx(1.5)
    assert m.range_km(50.0) == pytest.approx((0.3 * 240.0 - 30.0) * 10.0 / 1000.0)
    assert m.range_km(20.0) == 0.0 and m.range_km(5.0) == 0.0
    assert m.fits(100.0, 1.4, 4) and not m.fits(100.0, 1.5, 4)  # 140 + 20 + 30 <= 192 < 200
    assert m.useful(64.0) and not m.useful(63.0)  # half a fresh pack's 1.5 km
    assert failsafe_pct(20.0) == 10.0


def test_rovers_packs_have_no_climb_and_no_range_limit():
    sc = SC2.with_overrides(fleet={"ugv_endurance_min": 30})
    m = pack_model(sc, "ugv")
    assert m is not None and m.overhead_s == 0.0 and m.max_km is None
    assert m.sortie_s(1.2, 2) == pytest.approx(600.0 + 60.0)


def test_reported_percent_is_rounded_down_forgiving_float_noise():
    assert reported_pct(63.99) == 63 and reported_pct(63.9999999999) == 64
    assert reported_pct(-0.5) == 0 and reported_pct(100.0) == 100


@pytest.mark.parametrize(("fleet", "says"), [
    ({"uav_endurance_min": 2}, "fleet.uav_endurance_min = 2: a fresh pack cannot reach a "
     "site 0.707 km from the depot and come back above the 20 % reserve (climb and a dwell "
     "included); use at least 3.7"),
    ({"uav_endurance_min": 0}, "uav_endurance_min"),
    ({"battery_reserve_pct": 100}, "battery_reserve_pct"),
    ({"battery_swap_min": -1}, "battery_swap_min"),
])
def test_packs_that_cannot_work_are_refused_in_one_line(fleet, says):
    with pytest.raises(ScenarioError) as error:
        SC2.with_overrides(fleet=fleet)
    assert says in str(error.value) and "\n" not in str(error.value)


def test_the_shipped_packs_scenario_reaches_every_corner():
    assert check_packs(PACKS) is None
    assert PACKS.fleet.uav_endurance_min == 4 and PACKS.fleet.battery_swap_min == 2
