"""Tests for fleet_link.registry: the pure heartbeat registry."""

import pytest
from pymavlink.dialects.v20 import common as m2

from fleet_link.errors import InvalidSystemIdError
from fleet_link.registry import (
    ComponentKind,
    Firmware,
    SysidClash,
    VehicleAppeared,
    VehicleLost,
    VehicleRegistry,
    VehicleReturned,
    check_sysid,
)

A = ("127.0.0.1", 5000)
B = ("127.0.0.1", 5001)


class Clock:
    """A settable fake clock."""

    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def _msg(sysid, compid=1, mtype=2, autopilot=12, msg=None):
    enc = m2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    m = msg or m2.MAVLink_heartbeat_message(mtype, autopilot, 0, 0, 4, 3)
    return m2.MAVLink(None).parse_buffer(m.pack(enc))[0]


@pytest.mark.parametrize(
    "mtype,autopilot,kind,fw",
    [
        (2, 12, ComponentKind.MULTICOPTER, Firmware.PX4),
        (13, 3, ComponentKind.MULTICOPTER, Firmware.ARDUPILOT),
        (14, 3, ComponentKind.MULTICOPTER, Firmware.ARDUPILOT),
        (10, 3, ComponentKind.ROVER, Firmware.ARDUPILOT),
        (0, 0, ComponentKind.GENERIC, Firmware.GENERIC),
        (1, 3, ComponentKind.OTHER, Firmware.ARDUPILOT),
    ],
)
def test_kind_and_firmware_from_heartbeat(mtype, autopilot, kind, fw):
    """HEARTBEAT.type and .autopilot map to the vehicle kind and firmware."""
    reg = VehicleRegistry(Clock())
    reg.accept(_msg(3, mtype=mtype, autopilot=autopilot), A)
    info = reg.get(3, 1)
    assert (info.kind, info.firmware) == (kind, fw)


def test_ground_station_is_not_a_vehicle():
    """A GCS heartbeat (type 6, autopilot invalid) is recorded but is not a vehicle."""
    reg = VehicleRegistry(Clock())
    _ok, events = reg.accept(_msg(250, 190, mtype=6, autopilot=8), A)
    assert events == [] and reg.vehicles() == []
    assert reg.get(250, 190).kind is ComponentKind.OTHER


def test_appear_lost_return_with_fake_clock():
    """Appeared on first heartbeat, lost after the timeout of silence, returned on the next."""
    clock = Clock()
    reg = VehicleRegistry(clock, link_loss_timeout=3.0)
    _, ev = reg.accept(_msg(5), A)
    assert [type(e) for e in ev] == [VehicleAppeared]
    clock.t += 2.9
    assert reg.check_timeouts() == []
    clock.t += 0.2
    lost = reg.check_timeouts()
    assert [type(e) for e in lost] == [VehicleLost] and lost[0].silent_for == pytest.approx(3.1)
    assert reg.check_timeouts() == []  # reported once
    _, ev = reg.accept(_msg(5), A)
    assert [type(e) for e in ev] == [VehicleReturned] and not ev[0].peer_changed


def test_clash_second_peer_never_merged():
    """A second peer claiming a live sysid raises one clash event; its messages are dropped."""
    reg = VehicleRegistry(Clock())
    reg.accept(_msg(9, mtype=2, autopilot=12), A)
    ok, ev = reg.accept(_msg(9, mtype=10, autopilot=3), B)
    assert not ok and len(ev) == 1 and isinstance(ev[0], SysidClash)
    assert (ev[0].owner_peer, ev[0].other_peer) == (A, B)
    ok, ev = reg.accept(_msg(9, mtype=10, autopilot=3), B)
    assert not ok and ev == []  # logged/evented once per peer
    info = reg.get(9, 1)
    assert info.peer == A and info.kind is ComponentKind.MULTICOPTER  # untouched by B
    pos = m2.MAVLink_global_position_int_message(0, 1, 2, 3, 4, 0, 0, 0, 0)
    assert reg.accept(_msg(9, msg=pos), B)[0] is False
    assert reg.accept(_msg(9, msg=pos), A)[0] is True
    assert reg.counters.clashes == 1 and reg.counters.clash_messages_dropped == 3


def test_takeover_after_owner_lost_gets_fresh_record():
    """After the owner is lost, a new peer takes the sysid with a fresh record."""
    clock = Clock()
    reg = VehicleRegistry(clock, link_loss_timeout=1.0)
    reg.accept(_msg(9, mtype=2, autopilot=12), A)
    clock.t += 5
    reg.check_timeouts()
    ok, ev = reg.accept(_msg(9, mtype=10, autopilot=3), B)
    assert ok and isinstance(ev[0], VehicleReturned) and ev[0].peer_changed
    info = reg.get(9, 1)
    assert info.peer == B and info.kind is ComponentKind.ROVER and info.first_seen == clock.t


def test_unknown_sysid_not_routable():
    """Non-heartbeat messages from a sysid nobody owns are dropped and counted."""
    reg = VehicleRegistry(Clock())
    reg.accept(_msg(1), A)
    pos = m2.MAVLink_global_position_int_message(0, 1, 2, 3, 4, 0, 0, 0, 0)
    assert reg.accept(_msg(2, msg=pos), A)[0] is False
    assert reg.counters.unknown_source_dropped == 1


@pytest.mark.parametrize("bad", [0, 256, -1, "3", 2.0, True])
def test_sysid_range_check(bad):
    """check_sysid accepts 1..255 only, raising InvalidSystemIdError (a ValueError)."""
    with pytest.raises(InvalidSystemIdError):
        check_sysid(bad)
    with pytest.raises(ValueError):
        check_sysid(bad)
    assert check_sysid(255) == 255 and check_sysid(1) == 1
