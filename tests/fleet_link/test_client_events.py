"""VehicleClient's telemetry events, fed in memory through a link that never opens a socket."""

from pymavlink.dialects.v20 import common as m2

from fleet_link.client import VehicleClient
from fleet_link.link import MavlinkLink
from fleet_link.telemetry import ArmedState

PEER = ("127.0.0.1", 6000)
ARMED = m2.MAV_MODE_FLAG_SAFETY_ARMED | m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
DISARMED = m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def _hb(base_mode, sysid=1, compid=1):
    msg = m2.MAVLink_heartbeat_message(2, 12, base_mode, 0, 4, 3)
    return msg.pack(m2.MAVLink(None, srcSystem=sysid, srcComponent=compid))


def test_every_autopilot_heartbeat_gives_its_armed_state():
    """One ArmedState per heartbeat of the vehicle's autopilot, carrying base_mode's armed
    flag; another component's or another vehicle's heartbeat gives none; none after close."""
    link = MavlinkLink("udpin:127.0.0.1:0")
    client = VehicleClient(link, 1)
    got = []
    client.add_listener(lambda ev: got.append(ev) if isinstance(ev, ArmedState) else None)
    for base_mode in (DISARMED, ARMED, ARMED, DISARMED):
        link.feed_datagram(_hb(base_mode), PEER)
    link.feed_datagram(_hb(ARMED, compid=191), PEER)  # a companion computer, not the autopilot
    link.feed_datagram(_hb(ARMED, sysid=2), ("127.0.0.1", 6001))
    assert [ev.armed for ev in got] == [False, True, True, False]
    client.close()
    link.feed_datagram(_hb(ARMED), PEER)
    assert len(got) == 4
