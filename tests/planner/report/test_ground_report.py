"""The report of a run on the team's ground names its sites: report.md's sites table has
every site of the sites file by name, where it lies, and its visits, which agree with the
routes of rounds.csv."""

from __future__ import annotations

import csv
import re

import pytest

pytest.importorskip("matplotlib")

from hazmodel.ground_files import site_points_km  # noqa: E402
from hazmodel.scenario import load_scenario  # noqa: E402
from planner.cli import main  # noqa: E402
from tests.planner.report.conftest import PLANT  # noqa: E402


def test_report_md_names_every_site_with_its_place_and_visits(plant_experiment, tmp_path):
    out = tmp_path / "report"
    assert main(["report", str(plant_experiment), "--out", str(out)]) == 0
    md = (out / "report.md").read_text()
    sc = load_scenario(PLANT)
    xy = site_points_km(sc)
    rows = {int(m[0]): m[1:] for m in re.findall(
        r"^\| (\d+) \| ([^|]+) \| (-?[\d.]+) \| (-?[\d.]+) \| (\d+) \| (\d+) \|$", md, re.M)}
    assert sorted(rows) == list(range(sc.sites.count))
    visits = {"sensing": [0] * sc.sites.count, "cleaning": [0] * sc.sites.count}
    with (plant_experiment / "rounds.csv").open() as fh:
        for row in csv.DictReader(fh):
            for phase in visits:
                for route in row[f"{phase}_routes"].split("|"):
                    for s in filter(None, route.partition(":")[2].split("-")):
                        visits[phase][int(s)] += 1
    for i, (name, east, north, sensed, cleaned) in rows.items():
        assert name == sc.site_names()[i]
        assert abs(float(east) - xy[i, 0]) < 6e-4 and abs(float(north) - xy[i, 1]) < 6e-4
        assert (int(sensed), int(cleaned)) == (visits["sensing"][i], visits["cleaning"][i])
    assert sum(visits["sensing"]) > 0
