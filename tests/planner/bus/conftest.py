"""Fixtures the bus tests share."""

from __future__ import annotations

import pytest

from planner.bus.planner_side import PlannerBus
from tests.planner.bus.support import FakeClock, planner_config


@pytest.fixture
def planner():
    """A PlannerBus on a free loopback port with a fake clock; always closed."""
    clock = FakeClock()
    bus = PlannerBus(planner_config(), now=clock)
    bus.open()
    try:
        yield bus, clock
    finally:
        bus.close()
