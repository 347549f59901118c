"""The sim clocks and the error hierarchy."""

import asyncio

import pytest

from sitl_sim.clock import ScaledClock, VirtualClock
from sitl_sim.config import LinkFaults, VehicleFaults
from sitl_sim.errors import ClockError, SimConfigError, SimError
from sitl_sim.world import WorldError
from tests.sitl_sim.helpers import copter


def test_errors_share_one_hierarchy_and_clocks_validate():
    """Every sitl_sim error is a WorldError; a speedup outside 1..1000 is a ClockError;
    virtual time cannot run backwards; bad configs are SimConfigError."""
    assert issubclass(SimError, WorldError) and issubclass(ClockError, SimError)
    assert issubclass(SimConfigError, SimError)
    with pytest.raises(ClockError):
        ScaledClock(5000)
    clock = VirtualClock()
    clock.advance(2)
    with pytest.raises(ClockError):
        clock.advance_to(1)
    for bad in (lambda: copter(sysid=0), lambda: LinkFaults(loss_to_vehicle=1.0),
                lambda: VehicleFaults(silent_until=3.0), lambda: copter(cruise_speed_mps=0)):
        with pytest.raises(SimConfigError):
            bad()


def test_virtual_clock_runs_callbacks_in_time_order_at_their_due_time():
    """advance_to runs due callbacks in time order with now() equal to each due time;
    cancelled ones never run; later ones wait."""
    clock = VirtualClock()
    seen = []
    clock.call_at(2.0, lambda: seen.append(("b", clock.now())))
    clock.call_at(1.0, lambda: seen.append(("a", clock.now())))
    clock.call_at(1.5, lambda: seen.append(("x", clock.now()))).cancel()
    clock.call_at(9.0, lambda: seen.append(("c", clock.now())))
    assert clock.advance_to(5.0) == 2
    assert seen == [("a", 1.0), ("b", 2.0)] and clock.now() == 5.0 and clock.pending() == 1


def test_scaled_clock_maps_sim_time_to_loop_time():
    """ScaledClock(100): 0.05 s of real time is about 5 s of sim time, and call_at fires
    on the loop at the mapped real time."""

    async def main():
        clock = ScaledClock(100.0)
        loop = asyncio.get_running_loop()
        fired = loop.create_future()
        clock.call_at(clock.now() + 5.0, lambda: fired.set_result(clock.now()))
        t0 = loop.time()
        at = await asyncio.wait_for(fired, 2.0)
        return loop.time() - t0, at, clock.scale

    real, sim, scale = asyncio.run(main())
    assert 0.04 <= real < 0.5 and sim >= 5.0 and scale == 100.0
