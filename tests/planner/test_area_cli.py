"""``hazfleet area export SCENARIO --plan OUT.plan``: the scenario's area, no-go zones and
rally points written as a QGroundControl ``.plan`` that reads back to the same ground
(as ``[area] plan``), and a one-line error, exit 2, for what it cannot export. (MAVSDK's
own QGroundControl import reads the exported plan as the original:
``tests/planner/service/test_geofence_peers.py``.)"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from hazmodel.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "missions" / "examples"


def hazfleet(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "planner.cli", *args], capture_output=True,
                          text=True, cwd=ROOT, timeout=120)


def test_the_exported_plan_reads_back_to_the_same_ground(tmp_path):
    out = tmp_path / "exported.plan"
    proc = hazfleet("area", "export", str(EXAMPLE / "plant.toml"), "--plan", str(out))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == (f"wrote {out}: 1 inclusion shape(s), 2 no-go zone(s), "
                                   "2 rally point(s)")
    plan = json.loads(out.read_text())
    assert plan["fileType"] == "Plan" and plan["geoFence"]["version"] == 2
    original = load_scenario(EXAMPLE / "plant.toml")
    home = original.home
    assert plan["mission"]["plannedHomePosition"] == [home.lat, home.lon, home.alt]
    for name in ("plant_sites.geojson",):
        (tmp_path / name).write_bytes((EXAMPLE / name).read_bytes())
    (tmp_path / "again.toml").write_text((EXAMPLE / "plant.toml").read_text().replace(
        "plant_area.plan", "exported.plan"))
    again = load_scenario(tmp_path / "again.toml")
    assert again.area.fence == original.area.fence


@pytest.mark.parametrize("args, problem", [
    (["missions/scenario1.toml"], "missions/scenario1.toml: no [area]"),
    (["missions/examples/plant.toml", "--plan", "x.json"], "a QGroundControl plan file ends "
     "in .plan"),
    (["missions/examples/plant.toml", "--plan", "/nonexistent/dir/x.plan"], "cannot write"),
    (["missions/none.toml"], "missions/none.toml"),
])
def test_what_cannot_be_exported_is_one_line_and_exit_2(tmp_path, args, problem):
    if "--plan" not in args:
        args = [*args, "--plan", str(tmp_path / "out.plan")]
    proc = hazfleet("area", "export", *args)
    assert proc.returncode == 2 and proc.stdout == ""
    assert problem in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert "Traceback" not in proc.stderr
