"""The report tests' shared fixture: an experiment on the team's ground."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]
PLANT = ROOT / "missions" / "examples" / "plant.toml"


@pytest.fixture(scope="module")
def plant_experiment(tmp_path_factory) -> Path:
    """``hazfleet experiment`` of the example on the team's ground: BUCB, seed 0."""
    from planner.cli import main

    out = tmp_path_factory.mktemp("plant") / "exp"
    assert main(["experiment", str(PLANT), "--strategies", "bucb", "--seeds", "1",
                 "--workers", "1", "--out", str(out)]) == 0
    return out
