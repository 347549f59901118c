"""Readings that are NaN, infinite, negative or absurd (issue 10, item 3): refused and
counted by the mission machine, never fed into a belief.

The proof is an equivalence: a mission in which one reading arrives with a bogus
value ends with exactly the beliefs of the same mission in which that reading was
lost on the way, and counts one ``readings_out_of_range``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hazmodel.scenario import READING_NOISE_MARGIN, reading_bounds
from planner.errors import MissionError
from planner.mission.data import MissionConfig
from planner.mission.events import ReadingIn
from planner.mission.publish import PublishEvent
from tests.planner.mission.test_machine import SC1, TINY, Scripted

LOW, HIGH = reading_bounds(TINY)


def _run(edit_value, kind="hazard", config=None):
    """TINY, seed 0; the first ``kind`` reading of round 1 gets ``edit_value(value)``
    (None: the reading is lost instead)."""
    done = {"n": 0}

    def edit(fleet, events):
        out = []
        for ev in events:
            if isinstance(ev, ReadingIn) and ev.kind == kind and fleet.machine.round == 1 \
                    and not done["n"]:
                done["n"] = 1
                new = edit_value(ev.value)
                if new is None:
                    continue
                ev = ReadingIn(ev.vehicle, ev.kind, ev.mission_id, ev.site, new)
            out.append(ev)
        return out

    fleet = Scripted(TINY, 0, config=config, edit=edit)
    ended = fleet.run()
    assert done["n"] == 1
    return fleet, ended


def _beliefs(fleet):
    return [(r.round, r.mu_before_reports.tolist(), r.mu_after.tolist(), r.mean_variance,
             [(x.site, x.value) for x in r.readings]) for r in fleet.machine.records]


def test_reading_bounds_follow_the_scenario():
    """K + 10 sigma above (the larger of the sensors' and the planner's noise), 0 below
    (readings are clipped), -10 sigma below when the scenario does not clip."""
    assert reading_bounds(SC1) == (0.0, 200.0 + READING_NOISE_MARGIN * 5.0)
    sc = SC1.with_overrides(hazard={"carrying_capacity": 50.0, "noise_std": 8.0,
                                    "clip_readings": False})
    assert reading_bounds(sc) == (-80.0, 130.0)


@pytest.mark.parametrize("bogus", [math.nan, math.inf, -math.inf, -1.0, -1e-9, HIGH + 1e-6,
                                   1e6, 3.4e38])
def test_a_bogus_hazard_reading_is_refused_counted_and_leaves_the_belief_as_if_lost(bogus):
    """The first reading of round 1 arrives as ``bogus``: the machine refuses it (a
    warning event names the vehicle and site), counts it in readings_out_of_range and
    readings_dropped, and every round's belief equals the run where it was lost."""
    lost, lost_end = _run(lambda v: None)
    bad, bad_end = _run(lambda v: bogus)
    assert _beliefs(bad) == _beliefs(lost)
    assert bad_end == lost_end
    c = bad.machine.counters
    assert c.readings_out_of_range == 1
    assert c.readings_dropped == lost.machine.counters.readings_dropped + 1
    assert c.readings_lost == lost.machine.counters.readings_lost
    assert "readings_out_of_range" in c.as_dict()
    refused = [a for a in bad.actions if isinstance(a, PublishEvent)
               and a.kind == "reading_refused"]
    assert len(refused) == 1 and refused[0].level == "warning"
    assert all(np.all(np.isfinite(r.mu_after)) for r in bad.machine.records)


@pytest.mark.parametrize("value", [LOW, HIGH, 0.0, 12.5])
def test_readings_at_the_bounds_are_accepted(value):
    """0 and K + 10 sigma themselves are plausible: accepted, nothing counted."""
    fleet, _ = _run(lambda v: value)
    assert fleet.machine.counters.readings_out_of_range == 0
    first = fleet.machine.records[0].readings
    assert value in [r.value for r in first]


@pytest.mark.parametrize("bogus", [0.5, 2.0, -1.0, math.nan, math.inf])
def test_a_cleaning_report_other_than_0_or_1_is_refused_as_if_lost(bogus):
    """A rover's report is 1 (hazard remains) or 0 (safe); anything else is refused and
    counted, and the beliefs equal the run where that report was lost."""
    lost, _ = _run(lambda v: None, kind="cleaning")
    bad, _ = _run(lambda v: bogus, kind="cleaning")
    assert _beliefs(bad) == _beliefs(lost)
    assert bad.machine.counters.readings_out_of_range == 1
    assert bad.machine.counters.reports_lost == lost.machine.counters.reports_lost


def test_max_reading_is_configurable():
    """MissionConfig(max_reading=50): a reading of 60 (and every true one above 50) is
    refused, none above 50 reaches a belief; 0, negative or NaN is not a bound."""
    cfg = MissionConfig(seed=0, world=True, stop_rule="external", max_reading=50.0)
    fleet, _ = _run(lambda v: 60.0, config=cfg)
    assert fleet.machine.reading_range == (0.0, 50.0)
    assert fleet.machine.counters.readings_out_of_range >= 1
    accepted = [x.value for r in fleet.machine.records for x in r.readings]
    assert accepted and max(accepted) <= 50.0
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(MissionError, match="max_reading"):
            MissionConfig(max_reading=bad)
