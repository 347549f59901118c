"""The pytest plugin: the ``sitl_fleet`` fixture, a simulated fleet in a line of a test.

Installed with the package and registered through the ``pytest11`` entry point
(``sitl_sim``), so any project whose environment has hazfleet installed can write::

    def test_my_ground_station(sitl_fleet):
        fleet = sitl_fleet(uavs=2, ugvs=1, speedup=20.0)
        uav = fleet.vehicles[0]            # name "uav1", sysid 1, uav.url, uav.mavsdk_url
        ...                                # drive it with MAVSDK, pymavlink, your own code
        fleet.wait_for(lambda: uav.reached() == [1, 2, 3], timeout=30)

``sitl_fleet(**options)`` starts a :class:`~sitl_sim.harness.FleetHarness` (its
keyword arguments: ``uavs=1, ugvs=0, uav_flavor="px4", ugv_flavor="ardupilot",
speedup=10.0, home=(lat, lon, alt), faults=None, signing_key=None, gcs=(), seed=0``) on
127.0.0.1 ports the OS picks, and returns it started; every fleet a test made is stopped
at its teardown, whatever the test did (failed, timed out under pytest-timeout's signal
method, or stopped it itself). Several fleets per test work. The fixture works in plain
and in pytest-asyncio tests (the fleet runs in a thread of its own; in a coroutine, wait
with ``await fleet.wait_for_async(...)``). Disable the plugin with ``-p no:sitl_sim``.

The simulator is imported when a test first asks for the fixture, not when pytest starts.
See docs/sitl.md, "In your tests".
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    from sitl_sim.harness import FleetHarness

__all__ = ["sitl_fleet"]


@pytest.fixture
def sitl_fleet() -> Iterator[Callable[..., FleetHarness]]:
    """A factory: ``fleet = sitl_fleet(uavs=1, ugvs=0, ...)`` starts a simulated fleet
    (:class:`~sitl_sim.harness.FleetHarness`); each one is stopped at teardown."""
    from sitl_sim.harness import FleetHarness

    fleets: list[FleetHarness] = []

    def start(**options: Any) -> FleetHarness:
        fleet = FleetHarness(**options)
        fleets.append(fleet)
        return fleet.start()

    yield start
    errors = []
    for fleet in reversed(fleets):
        try:
            fleet.stop()
        except Exception as exc:  # stop the others all the same
            errors.append(exc)
    if errors:
        raise errors[0]
