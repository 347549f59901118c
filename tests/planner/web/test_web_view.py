"""What the live map draws (planner.web.view, pure): the fleet grouped by kind and naturally
sorted with a summary per kind, vehicles at home counted there, labels and rings that
keep clear of each other at fleet scale, the words after a normal end, the chart's round
in progress, and route colours that are the report's."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from matplotlib.colors import to_hex

from hazmodel.scenario import load_scenario
from planner.bus.messages import RoundMessage
from planner.bus.monitor_side import LivelinessUpdate
from planner.bus.state import MissionState
from planner.report.route_style import ROUTE_STYLES, route_colour
from planner.report.run_view import RoundView, RunView
from planner.report.single_run_figures import fig_route_snapshots
from planner.web.view import SIGMA_RING_MAX, SITE_R, natural_key, view_model
from tests.planner.web.support import fleet_messages

ROOT = Path(__file__).resolve().parents[3]
SC1 = load_scenario(ROOT / "missions" / "scenario1.toml")
SC500 = load_scenario(ROOT / "missions" / "scenario500.toml")


def _state(messages, mission: str) -> MissionState:
    state = MissionState(mission)
    for m in messages:
        state.apply(m)
    return state


def test_natural_order_puts_uav2_before_uav10():
    names = ["uav10", "uav2", "ugv1", "uav1", "uav11", "ugv10", "ugv9", "x"]
    assert sorted(names, key=natural_key) == ["uav1", "uav2", "uav10", "uav11", "ugv1",
                                              "ugv9", "ugv10", "x"]


def test_the_fleet_is_grouped_by_kind_naturally_sorted_and_summed_up_per_kind():
    """The 500-site fleet (20 + 20): UAVs first then UGVs, each naturally sorted; one
    summary per kind (count, statuses, at home, links, battery range); the vehicles at
    home counted once, by kind."""
    view = view_model(_state(fleet_messages(SC500, out=5), SC500.name))
    names = [v["name"] for v in view["vehicles"]]
    assert names == [f"uav{k}" for k in range(1, 21)] + [f"ugv{k}" for k in range(1, 21)]
    uav, ugv = view["fleet"]
    assert uav == {"kind": "uav", "count": 20, "by_status": {"active": 5, "idle": 15},
                   "at_home": 15, "links_up": 20, "battery_min": 81.0, "battery_max": 100.0,
                   "battery_mean": pytest.approx(90.5)}
    assert ugv["kind"] == "ugv" and ugv["count"] == 20 and ugv["at_home"] == 20
    assert ugv["by_status"] == {"idle": 20}
    out = [v for v in view["vehicles"] if not v["at_home"]]
    assert [v["name"] for v in out] == ["uav1", "uav2", "uav3", "uav4", "uav5"]
    cluster = view["home_cluster"]
    assert cluster["count"] == 35 and cluster["by_kind"] == {"uav": 15, "ugv": 20}
    assert cluster["names"][:2] == ["uav6", "uav7"] and "ugv20" in cluster["names"]


def test_site_numbers_and_rings_keep_clear_of_each_other_at_fleet_scale():
    """At scenario 1's 20 sites numbers show at once and the rings keep their size; at
    500 sites the numbers wait for a zoom that gives them room and the largest ring is
    no wider than half the sites' typical spacing."""
    small = view_model(_state(fleet_messages(SC1), SC1.name))
    large = view_model(_state(fleet_messages(SC500), SC500.name))
    assert small["label_zoom"] == 1.0
    assert max(s["ring"] for s in small["sites"]) == pytest.approx(SITE_R + SIGMA_RING_MAX)
    spacing = large["area"]["square"]["w"] / math.sqrt(len(large["sites"]))
    assert large["label_zoom"] == pytest.approx(64.0 / spacing, abs=1e-3)
    assert large["label_zoom"] > 1.2
    assert max(s["ring"] for s in large["sites"]) == pytest.approx(0.5 * spacing, abs=1e-3)


def test_scale_steps_give_a_round_scale_bar_at_every_zoom():
    """At every zoom the page allows (1 to 32 times), some step fits in a quarter of what
    is shown and the longest that does is at least half of that quarter; every step is
    a round length and its pixels follow the projection."""
    view = view_model(_state(fleet_messages(SC500), SC500.name))
    steps = view["area"]["scale_steps"]
    px_per_km = view["area"]["scale"]["px"] / view["area"]["scale"]["km"]
    for s in steps:
        assert s["px"] == pytest.approx(s["km"] * px_per_km)
        mantissa = s["km"] / 10 ** math.floor(math.log10(s["km"]) + 1e-9)
        assert round(mantissa, 6) in (1.0, 2.0, 2.5, 5.0), s
    for zoom in (1, 2, 4, 8, 16, 32):
        quarter = 1000 / zoom / 4
        fits = [s["px"] for s in steps if s["px"] <= quarter]
        assert fits and max(fits) >= quarter / 2, zoom


def _ended(state: MissionState, phase: str) -> dict:
    r = state.round
    state.apply(RoundMessage(schema=1, seq=state.seq + 1, run=state.run, time=0.0,
                             round=r.round, phase=phase, started_at=0.0, phase_started_at=0.0,
                             total_rounds=r.total_rounds))
    state.apply(LivelinessUpdate(f"hazfleet/{state.mission}/alive/planner", "planner",
                                 "planner", False))
    return view_model(state)


def test_after_a_normal_end_vehicles_read_finished_and_the_planner_ended():
    """Once the round reads finished, a planner gone is "ended" and a link closed is
    "finished"; a planner gone mid-mission is "gone" and its links "lost"."""
    alive = view_model(_state(fleet_messages(SC1), SC1.name))
    assert alive["planner_label"] == "unknown" and alive["ended"] is False
    assert {v["link_label"] for v in alive["vehicles"]} == {"up"}
    ended = _ended(_state(fleet_messages(SC1), SC1.name), "finished")
    assert ended["planner_label"] == "ended" and ended["ended"] is True
    assert {v["link_label"] for v in ended["vehicles"]} == {"finished"}
    gone = _ended(_state(fleet_messages(SC1), SC1.name), "sensing")
    assert gone["planner_label"] == "gone" and gone["ended"] is False
    assert {v["link_label"] for v in gone["vehicles"]} == {"lost"}


def test_the_chart_tells_the_round_in_progress_from_closed_rounds():
    state = _state(fleet_messages(SC1, rounds=3), SC1.name)
    view = view_model(state)
    assert [h[0] for h in view["history"]] == [1, 2, 3] and view["history_open"] == 3
    assert _ended(state, "closed")["history_open"] is None


def test_the_map_and_the_report_draw_routes_alike():
    """The same vehicle's route has the same colour on the live map and in the report's
    route figure, sensing dashed and cleaning solid in both."""
    state = _state(fleet_messages(SC1, rounds=2), SC1.name)
    routes = {r["vehicle"]: r for r in view_model(state)["routes"]}
    positions = np.array([(s.x_km, s.y_km) for s in state.area.sites])
    sensing = {v: list(r["sites"]) for v, r in routes.items() if r["phase"] == "sensing"}
    cleaning = {v: list(r["sites"]) for v, r in routes.items() if r["phase"] == "cleaning"}
    assert sensing and cleaning
    run = RunView(label="test", half_width_km=SC1.sites.half_width_km, positions_km=positions,
                  rounds=[RoundView(1, sensing, cleaning, None)], traces=[])
    figure = fig_route_snapshots(run, [1])
    lines = {line.get_label(): line for line in figure.axes[0].get_lines()}
    for vehicle, route in routes.items():
        line = lines[f"{vehicle} {route['phase']}"]
        assert to_hex(line.get_color()) == route["colour"] == route_colour(route["phase"],
                                                                           vehicle)
        dashed = line.get_linestyle() not in ("-", "solid")
        assert dashed == (route["dasharray"] is not None) == (route["phase"] == "sensing")
    assert route_colour("sensing", "uav1") in ROUTE_STYLES["sensing"].shades
    assert route_colour("sensing", "uav1") != route_colour("sensing", "uav2")
    assert set(ROUTE_STYLES["sensing"].shades).isdisjoint(ROUTE_STYLES["cleaning"].shades)
