"""The one reducer (planner.bus.state.MissionState), pure, and the one projection: the
web map, the terminal's character map and the report's figures place the sites the same
way from the same data."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest
from rich.console import Console

from fleet_link.geo import GeoPoint, enu_km_to_geodetic
from hazmodel.projection import AreaProjection
from planner.bus.keys import KeySpace
from planner.bus.messages import (
    AreaMessage,
    BeliefMessage,
    EventMessage,
    RoundMessage,
    RouteMessage,
    SiteBelief,
    SitePosition,
    SnapshotMessage,
    VehicleMessage,
    parse_payload,
)
from planner.bus.monitor_side import LivelinessUpdate, MessageUpdate, RejectedUpdate, SnapshotDone
from planner.bus.state import MissionState
from planner.monitor.terminal import MonitorState, area_map, site_cells
from planner.web.view import CANVAS, tile_layout, view_model

MISSION = "scenario1"
HOME = GeoPoint(47.3977, 8.5456, 488.0)
HW = 0.5


class Seq:
    def __init__(self) -> None:
        self.n = 0

    def __call__(self) -> dict:
        self.n += 1
        return dict(seq=self.n, run="run-a", time=float(self.n))


def _positions(n: int = 20, seed: int = 4) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-HW, HW, size=(n, 2))


def _area(h: dict, positions: np.ndarray) -> AreaMessage:
    return AreaMessage(**h, half_width_km=HW,
                       home={"lat": HOME.lat, "lon": HOME.lon, "alt": HOME.alt},
                       sites=tuple(SitePosition(id=i, x_km=float(x), y_km=float(y))
                                   for i, (x, y) in enumerate(positions)))


def _belief(h: dict, r: int, n: int = 20) -> BeliefMessage:
    sites = tuple(SiteBelief(id=i, mu=10.0 * (i + 1) / (r + 1), sigma=5.0 / (r + 1),
                             resolved=i < r) for i in range(n))
    return BeliefMessage(**h, round=r, sites=sites,
                         remaining=math.fsum(s.mu for s in sites if not s.resolved))


def _vehicle(h: dict, name: str, east_km: float, north_km: float) -> VehicleMessage:
    p = enu_km_to_geodetic(east_km, north_km, HOME)
    return VehicleMessage(**h, vehicle=name, sysid=1, kind="uav", status="active",
                          lat=p.lat, lon=p.lon)


def _mission(rounds: int = 3) -> tuple[list, np.ndarray]:
    seq = Seq()
    positions = _positions()
    messages: list = [_area(seq(), positions)]
    for r in range(1, rounds + 1):
        messages.append(RoundMessage(**seq(), round=r, phase="sensing", started_at=0.0,
                                     phase_started_at=0.0, total_rounds=10))
        messages.append(RouteMessage(**seq(), vehicle="uav1", round=r, phase="sensing",
                                     sites=(r, r + 1, r + 2), distance_km=1.0))
        messages.append(_vehicle(seq(), "uav1", 0.01 * r, 0.01 * r))
        messages.append(EventMessage(**seq(), round=r, kind="round_started"))
        messages.append(_belief(seq(), r))
    return messages, positions


# ----------------------------------------------------------------------------- the reducer


def test_apply_is_pure_and_keeps_the_latest_of_each_slot():
    """The same messages give the same state; each slot keeps its highest seq; the chart
    keeps the remaining belief of every round; the scales keep the largest seen."""
    messages, _ = _mission()
    a, b = MissionState(MISSION), MissionState(MISSION)
    for m in messages:
        assert a.apply(m) is True
        b.apply(m)
    assert a.round == b.round and a.belief == b.belief and a.routes == b.routes
    assert a.round.round == 3 and a.belief.round == 3 and a.routes["uav1"].round == 3
    assert sorted(a.remaining_by_round) == [1, 2, 3]
    assert a.remaining_by_round[3] == a.belief.remaining
    assert a.mu_scale == pytest.approx(100.0) and a.sigma_scale == pytest.approx(2.5)
    assert a.seq == messages[-1].seq
    # an older copy changes nothing
    assert a.apply(messages[1]) is False and a.round.round == 3 and a.stale == 1


def test_the_planners_snapshot_rebuilds_the_same_state_for_a_late_joiner():
    """What the planner holds (it applies every message it publishes) and answers as its
    snapshot gives a joiner the same round, belief, routes, vehicles, events, area and
    chart history."""
    messages, _ = _mission()
    planner = MissionState(MISSION, events_kept=50)
    for m in messages:
        planner.apply(m)
    snap = planner.snapshot(run="run-a", now=99.0, links={"uav1": True})
    again = parse_payload("snapshot", snap.to_json())  # as it travels
    late = MissionState(MISSION)
    assert late.apply(MessageUpdate(KeySpace(MISSION).snapshot, "snapshot", None, again))
    for name in ("round", "belief", "area", "routes", "vehicles", "events",
                 "remaining_by_round"):
        assert getattr(late, name) == getattr(planner, name), name
    assert late.snapshot_received and late.planner_alive and late.links == {"uav1": True}


def test_the_area_has_its_key_and_travels_as_a_validated_message():
    """hazfleet/M/area classifies and decodes to an AreaMessage; repeated ids are refused;
    the planners' discovery pattern comes from the key space too."""
    from planner.bus.monitor_side import decode_sample

    ks = KeySpace(MISSION)
    assert ks.area == "hazfleet/scenario1/area" and ks.classify(ks.area) == ("area", None)
    area = _area(Seq()(), _positions(3))
    update = decode_sample(ks, ks.area, area.to_json())
    assert isinstance(update, MessageUpdate) and update.message == area
    body = json.loads(area.to_json())
    body["sites"][1]["id"] = 0
    assert isinstance(decode_sample(ks, ks.area, json.dumps(body).encode()), RejectedUpdate)
    assert KeySpace.PLANNERS == "hazfleet/*/alive/planner"
    assert KeySpace.mission_of_planner(ks.alive_planner) == MISSION
    assert KeySpace.mission_of_planner(ks.alive_link("uav1")) is None


def test_a_snapshot_of_an_older_planner_without_area_or_history_still_parses():
    """The area and the chart history are optional in the snapshot (backward compatible)."""
    body = dict(schema=1, seq=1, run="r", time=1.0, mission=MISSION)
    snap = parse_payload("snapshot", json.dumps(body))
    assert isinstance(snap, SnapshotMessage) and snap.area is None
    state = MissionState(MISSION)
    state.apply(snap)
    assert state.projection() is None and state.site_positions_km() == {}


def test_a_new_run_drops_the_old_area_and_history():
    messages, _ = _mission(2)
    state = MissionState(MISSION)
    for m in messages:
        state.apply(m)
    other = RoundMessage(seq=1, run="run-b", time=1.0, round=1, phase="sensing",
                         started_at=0.0, phase_started_at=0.0)
    assert state.apply(other)
    assert state.run == "run-b" and state.area is None and state.remaining_by_round == {}
    assert state.belief is None and state.routes == {} and state.round == other


def test_liveliness_rejections_and_the_snapshots_end():
    state = MissionState(MISSION)
    assert state.apply(LivelinessUpdate("k", "link", "uav1", True))
    assert state.apply(LivelinessUpdate("k", "monitor", "m1", True))
    assert state.apply(LivelinessUpdate("k", "planner", "planner", False))
    assert state.links == {"uav1": False} and state.monitors == {"m1"}
    assert state.apply(RejectedUpdate("k", "bad")) and state.rejected == 1
    assert state.apply(SnapshotDone(False)) is False and state.snapshot_done
    with pytest.raises(TypeError):
        state.apply("not a message")


def test_vehicle_position_and_heading_from_its_reports():
    """lat/lon back to km around home; the course over ground once it moved."""
    seq = Seq()
    state = MissionState(MISSION)
    state.apply(_area(seq(), _positions()))
    state.apply(_vehicle(seq(), "uav1", 0.1, 0.2))
    assert state.vehicle_position_km("uav1") == pytest.approx((0.1, 0.2), abs=1e-6)
    assert state.vehicle_heading_deg("uav1") is None  # not moved yet
    state.apply(_vehicle(seq(), "uav1", 0.2, 0.3))  # north-east
    assert state.vehicle_heading_deg("uav1") == pytest.approx(45.0, abs=0.1)
    state.apply(_vehicle(seq(), "uav1", 0.2, 0.3005))  # 0.5 m: too little to tell
    assert state.vehicle_heading_deg("uav1") == pytest.approx(45.0, abs=0.1)
    state.apply(_vehicle(seq(), "uav1", 0.1, 0.3))  # west
    assert state.vehicle_heading_deg("uav1") == pytest.approx(270.0, abs=0.1)
    assert state.vehicle_position_km("ugv9") is None


# ----------------------------------------------------------------------------- one projection


def test_the_map_and_the_terminal_place_every_site_with_the_one_projection():
    """From one state: the web view puts each site at AreaProjection.to_screen and the
    terminal's character map at AreaProjection.to_grid of the same projection (the
    report's figures use its to_unit), and the two agree: the terminal's cell is the
    cell the map's pixel falls in. The rendered character map shows a site glyph there."""
    messages, positions = _mission()
    state = MonitorState(MISSION)
    for m in messages:
        state.apply(m)
    projection = AreaProjection(HW)
    assert state.projection() == projection
    view = view_model(state)
    assert view["area"]["projection"] == projection.to_dict()
    screen = projection.to_screen(positions, CANVAS, CANVAS)
    unit = projection.to_unit(positions)
    cols, rows = 40, 20
    cells = site_cells(state, cols, rows)
    assert cells == {i: tuple(int(v) for v in c)
                     for i, c in enumerate(projection.to_grid(positions, cols, rows))}
    for site in view["sites"]:
        i = site["id"]
        assert (site["x"], site["y"]) == pytest.approx(tuple(screen[i]), abs=1e-3)
        # the map's pixel, in the unit square, and the terminal's cell agree
        assert (site["x"] / CANVAS, 1 - site["y"] / CANVAS) == pytest.approx(tuple(unit[i]),
                                                                             abs=1e-5)
        assert cells[i] == (math.floor(site["x"] / CANVAS * cols),
                            math.floor(site["y"] / CANVAS * rows))
    console = Console(file=io.StringIO(), width=cols + 10, record=True, color_system=None)
    console.print(area_map(state, cols, rows))
    lines = console.export_text().splitlines()
    top = next(k for k, line in enumerate(lines) if line.startswith("+-"))
    grid = lines[top + 1:top + 1 + rows]  # after the legend and the top border
    assert len(grid) == rows and lines[top + 1 + rows].startswith("+-")
    home = tuple(int(v) for v in projection.to_grid((0.0, 0.0), cols, rows))
    for i, (c, r) in cells.items():
        if (c, r) != home and grid[r][c + 1] not in "AG":
            assert grid[r][c + 1] in "ox", (i, c, r, grid[r])
    assert grid[home[1]][home[0] + 1] in "HAG"


def test_the_terminal_dashboard_shows_the_area_map_once_known():
    from planner.monitor.terminal import render

    messages, _ = _mission()
    state = MonitorState(MISSION)
    console = Console(file=io.StringIO(), width=100, record=True, color_system=None)
    console.print(render(state, width=100))
    assert "north up" not in console.export_text()
    for m in messages:
        state.apply(m)
    console.print(render(state, width=100))
    text = console.export_text()
    assert "north up" in text and "H" in text


def test_basemap_tiles_cover_the_drawn_area_through_the_same_projection():
    """--tiles: web-mercator tiles around home, placed by lat/lon -> km -> to_screen,
    cover the whole view box; the template gets z, x and y."""
    projection = AreaProjection(HW)
    tiles = tile_layout("http://tiles.local/{z}/{x}/{y}.png", HOME, projection)
    assert 2 <= len(tiles) <= 36
    z = tiles[0]["z"]
    assert all(t["url"].startswith(f"http://tiles.local/{z}/") for t in tiles)
    assert all(t["w"] > 0 and t["h"] > 0 for t in tiles)
    assert min(t["x"] for t in tiles) <= 0 and max(t["x"] + t["w"] for t in tiles) >= CANVAS
    assert min(t["y"] for t in tiles) <= 0 and max(t["y"] + t["h"] for t in tiles) >= CANVAS
    # neighbouring tiles share an edge (no gaps, no overlaps)
    row = sorted((t for t in tiles if t["url"].endswith(tiles[0]["url"].rsplit("/", 1)[1])),
                 key=lambda t: t["x"])
    assert len(row) >= 2
    for a, b in zip(row, row[1:]):
        assert b["x"] == pytest.approx(a["x"] + a["w"], abs=0.5)
        assert b["w"] == pytest.approx(a["w"], rel=1e-3)
