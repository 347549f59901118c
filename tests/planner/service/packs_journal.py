"""Reading a mission's packs back from its journal (for the packs' service tests)."""

from __future__ import annotations

import json
from pathlib import Path

from hazmodel.battery import pack_model
from hazmodel.scenario import Scenario
from planner.core import RoundPlanner
from planner.mission.journal import JournalReader
from planner.strategies.registry import make_strategy


def in_order(path: Path) -> list[tuple[str, str, dict, int]]:
    """Every event and action of the journal as (``event``/``action``, kind, body, session),
    each event followed by its actions."""
    with JournalReader(path) as reader:
        events = list(reader.events())
        actions: dict[int, list] = {}
        for a in reader.actions():
            actions.setdefault(a.event_seq, []).append(a)
    out = []
    for e in events:
        out.append(("event", e.kind, json.loads(e.body), e.session))
        out.extend(("action", a.kind, json.loads(a.body), e.session)
                   for a in actions.get(e.seq, []))
    return out


def check_uploads_within_packs(path: Path, scenario: Scenario, positions_km) -> int:
    """Every upload fits the pack its vehicle last reported before it (the model's cost of
    the route as planned, above the reserve); returns the uploads checked."""
    planner = RoundPlanner(positions_km, scenario, make_strategy("bucb"), 0)
    last: dict[str, int] = {}
    checked = 0
    for what, kind, body, _session in in_order(path):
        if what == "event" and kind == "battery":
            last[body["vehicle"]] = body["pct"]
        elif what == "action" and kind == "upload":
            model = pack_model(scenario, "uav" if body["phase"] == "sensing" else "ugv")
            if model is None:
                continue
            sites = body["sites"]
            km = planner.route_km(sites)
            assert model.fits(last.get(body["vehicle"], 100), km, len(sites)), \
                (body, last.get(body["vehicle"]))
            checked += 1
    return checked
