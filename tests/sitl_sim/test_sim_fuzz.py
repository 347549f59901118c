"""Random and mutated input into the simulator's vehicles (issue 10, item 3), seeded.

* the pure ``SimVehicle.receive`` gets random but decodable messages of every
  common-dialect type (targeted at the vehicle, with NaN/inf/huge floats and edge
  integers), PX4 and ArduPilot, copter and rover, timers run in between;
* a ``SimRuntime`` on a VirtualClock gets the link fuzzer's junk datagrams over
  loopback UDP.

See :mod:`tests.fuzzers`; ``benchmarks/fuzz.py`` runs both for longer.
"""

from __future__ import annotations

import logging
import math

import pytest
from pymavlink.dialects.v20 import common as m2

from sitl_sim.vehicle import SimVehicle
from tests.fuzzers import MESSAGE_CLASSES, Budget, JunkMaker, fuzz_sim_runtime, fuzz_vehicle


@pytest.mark.timeout(60)
def test_random_messages_of_every_type_never_break_a_simulated_vehicle():
    """3,000 messages over four vehicles: nothing raises or is logged as an error, every
    message the vehicles send still packs, timers and positions stay finite; every message
    type of the dialect was tried."""
    report = fuzz_vehicle(Budget(cases=3000), seed=0)
    assert report.failures == [], "\n".join(report.failures[:20])
    assert len(report.kinds) >= len(MESSAGE_CLASSES) - 5  # (a few cannot be encoded at random)
    assert all(n == 0 for k, n in report.counters.items() if k.endswith("_errors"))


@pytest.mark.asyncio
@pytest.mark.timeout(60)
async def test_junk_datagrams_into_the_sim_runtime_are_counted_and_it_still_answers():
    """1,500 junk datagrams over UDP: each is counted (datagrams_in, and as messages or
    parse errors), nothing is logged as an error, and the vehicle then acks a command."""
    report = await fuzz_sim_runtime(Budget(cases=1500), seed=0)
    assert report.failures == [], "\n".join(report.failures[:20])
    assert report.counters["datagrams_in"] >= 1500
    assert report.counters["parse_errors"] > 0
    tried = {k for k in report.kinds if not k.endswith("_not_sent")}
    assert tried >= set(JunkMaker.KINDS) - {"huge"}  # a 1 MiB datagram does not fit UDP


def _acks(vehicle, msg, now=0.0):
    vehicle.receive(msg, now)
    return [m.result for m in vehicle.drain() if m.get_type() == "COMMAND_ACK"]


@pytest.mark.parametrize("command_id,params", [
    (511, (math.inf, 1000.0)),  # SET_MESSAGE_INTERVAL: message id inf (found by the fuzzer)
    (176, (math.nan, 1.0)),  # DO_SET_MODE: base mode NaN (found by the fuzzer)
    (511, (33.0, math.nan)),  # an interval of NaN would stall the stream
])
def test_nan_or_infinite_command_parameters_are_denied_not_raised(command_id, params, caplog):
    """Found by the vehicle fuzzer: a NaN or infinite parameter where an integer is needed
    used to raise inside the autopilot (logged with a traceback, no answer); it is denied."""
    from tests.sitl_sim.helpers import command, copter

    v = SimVehicle(copter())
    with caplog.at_level(logging.ERROR, logger="sitl_sim"):
        assert _acks(v, command(1, command_id, *params)) == [m2.MAV_RESULT_DENIED]
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert v.counters["errors"] == 0
    assert v.next_timer() is not None and math.isfinite(v.next_timer())


def test_a_one_microsecond_message_interval_is_capped():
    """SET_MESSAGE_INTERVAL(GLOBAL_POSITION_INT, 1 us) used to make a vehicle send a million
    positions per sim second (the sim fell behind real time at once); streams are capped at
    MAX_STREAM_HZ."""
    from sitl_sim.telemetry import MAX_STREAM_HZ
    from tests.sitl_sim.helpers import command, copter

    v = SimVehicle(copter())
    assert _acks(v, command(1, 511, 33.0, 1.0)) == [m2.MAV_RESULT_ACCEPTED]
    positions = 0
    while (due := v.next_timer()) is not None and due <= 1.0:
        v.handle_timer(due)
        positions += sum(m.get_type() == "GLOBAL_POSITION_INT" for m in v.drain())
    assert 0 < positions <= MAX_STREAM_HZ + 1
