"""The fleet facade (fleet_link/fleet/) against the in-repo simulator over loopback UDP.

A seeded :class:`sitl_sim.fleet.SimFleet` (one UAV, one rover, the world component), one
link per simulated node as a mission opens them (or one ``udpin`` link all nodes send
to), and the :class:`~fleet_link.fleet.facade.Fleet` over them: the tests assert on the
typed events it reports and the typed results of its commands, never on MAVLink
messages. Every wait is on a condition with a generous deadline.
"""

from __future__ import annotations

import socket
from collections.abc import AsyncIterator
from dataclasses import dataclass, field

import pytest
import pytest_asyncio
from pymavlink.dialects.v20 import common as m2

from fleet_link.client import ClientConfig
from fleet_link.endpoint import LinkConfig
from fleet_link.firmware import VehicleKind
from fleet_link.fleet.commands import (
    ArmVehicle,
    CommandOutcome,
    ReadHolding,
    ReturnHome,
    StartMission,
    StepWorld,
    UploadRoute,
)
from fleet_link.fleet.events import (
    ArmedChanged,
    CleaningReport,
    CurrentItem,
    ForeignSysid,
    HazardReading,
    ItemReached,
    LinkBack,
    LinkLost,
    MissionDone,
    ReadingsRefused,
    StatusLine,
    VehicleSeen,
)
from fleet_link.fleet.facade import Fleet
from fleet_link.geo import GeoPoint, Site
from fleet_link.link import MavlinkLink, open_link
from fleet_link.mission import Timeouts
from fleet_link.routes import RouteConfig, route_to_mission
from sitl_sim.config import LinkFaults
from sitl_sim.fleet import FleetOptions, SimFleet, telemetry_rates
from tests.sitl_sim.helpers import scenario
from tests.waiting import wait_until_async

pytestmark = pytest.mark.asyncio

SCENARIO = """
[sites]
count = 6
[fleet]
uavs = 1
ugvs = 1
uav_max_distance_km = 20.0
uav_speed_mps = 15.0
"""
UAV, UGV, WORLD = 1, 2, 250
ROUTE = RouteConfig(survey_alt_m=30.0, sensing_dwell_s=0.5, cleaning_dwell_s=2.0)
CLIENT = ClientConfig(mission=Timeouts(message=0.6, item=0.15), command_timeout=0.3,
                      command_retries=6, confirm_busy_wait=1.0)
SPEEDUP = 100.0


@dataclass
class Mission:
    sim: SimFleet
    fleet: Fleet
    links: list[MavlinkLink]
    events: list = field(default_factory=list)
    home: GeoPoint | None = None
    sites: dict[int, Site] = field(default_factory=dict)

    def of(self, kind: type, sysid: int | None = None) -> list:
        return [e for e in self.events if isinstance(e, kind)
                and (sysid is None or getattr(e, "sysid", None) == sysid)]

    def adopt(self) -> None:
        self.fleet.adopt([(UAV, "uav"), (UGV, "ugv")], self.events.append)

    async def discovered(self) -> None:
        await wait_until_async(
            lambda: {i.sysid for i in self.fleet.vehicles()} == {UAV, UGV}
            and self.fleet.world_present(), 20.0, "the UAV, the rover and the world")


def _area(sim: SimFleet, sc) -> tuple[GeoPoint, dict[int, Site]]:
    home = GeoPoint(sc.home.lat, sc.home.lon, sc.home.alt)
    return home, {i: Site(i, p) for i, p in sim.world.sites_geodetic().items()}


@pytest_asyncio.fixture
async def mission() -> AsyncIterator[Mission]:
    """One link per node (udpout to each), as ``hazfleet run`` and ``rehearse`` open them."""
    sc = scenario(SCENARIO)
    opts = FleetOptions(seed=7, speedup=SPEEDUP, **telemetry_rates(SPEEDUP, 20.0))
    async with SimFleet(sc, opts) as sim:
        links = [await open_link(info.connect, LinkConfig()) for info in sim.endpoints()]
        home, sites = _area(sim, sc)
        fleet = Fleet(links, home=home, sites=sites, route=ROUTE, client=CLIENT,
                      world_sysid=WORLD)
        try:
            yield Mission(sim, fleet, links, home=home, sites=sites)
        finally:
            fleet.close()
            for link in links:
                await link.close()


async def test_a_sensing_flight_as_typed_events(mission):
    """Upload (verified) -> arm -> start: the UAV's armed state, its progress, one hazard
    reading per site of the route (attributed by the facade's collector, equal to the
    world's draws), the end of its mission and its landing, as typed events; nothing
    refused, nothing foreign; then what it holds (for a resume) and the world's round."""
    await mission.discovered()
    mission.adopt()
    fleet, sites = mission.fleet, (0, 1, 2)
    up = await fleet.execute(UploadRoute(UAV, sites))
    assert up.ok and up.error == "" and up.retries >= 0
    built = route_to_mission(sites, mission.sites, mission.home, VehicleKind.COPTER,
                             config=ROUTE, flavor=fleet.member(UAV).flavor)
    assert up.mission_id == built.mission_id and up.items == len(built.upload_items)
    assert up.site_seqs == tuple(sorted((s, q) for q, s in built.seq_to_site.items()))
    assert [s for s, _ in up.site_seqs] == list(sites)
    assert await fleet.execute(ArmVehicle(UAV)) == CommandOutcome(True, 0, "")
    started = await fleet.execute(StartMission(UAV))
    assert started.ok, started.error

    def landed() -> bool:
        return bool(mission.of(MissionDone, UAV)) and mission.of(ArmedChanged, UAV)[-1:] == [
            ArmedChanged(UAV, False)] and len(mission.of(HazardReading, UAV)) == len(sites)

    await wait_until_async(landed, 60.0, lambda: f"the flight's end: {mission.events[-8:]}")
    kinds = [type(e) for e in mission.events]
    assert mission.of(ArmedChanged, UAV)[0] == ArmedChanged(UAV, True)
    assert kinds.index(ArmedChanged) < kinds.index(ItemReached)
    reached = [e.seq for e in mission.of(ItemReached, UAV)]
    assert len(reached) == len(set(reached))  # de-duplicated
    assert {q for _, q in up.site_seqs} <= set(reached)
    readings = mission.of(HazardReading, UAV)
    assert {(r.site, r.mission_id) for r in readings} == {(s, up.mission_id) for s in sites}
    drawn = {(r.site, r.value) for r in mission.sim.world.readings if r.sysid == UAV}
    assert all(any(site == r.site and abs(v - r.value) <= 1e-9 * max(1.0, abs(v))
                   for site, v in drawn) for r in readings)
    assert any(e.complete for e in mission.of(CurrentItem, UAV))
    assert not mission.of(ReadingsRefused) and not mission.of(ForeignSysid)
    assert not mission.of(CleaningReport) and not mission.of(LinkLost)
    assert fleet.foreign_dropped == 0

    held = await fleet.execute(ReadHolding(UAV, (up.mission_id, sites)))
    assert held.present and not held.armed and held.finished
    assert held.mission_id == up.mission_id and held.current_seq is not None
    other = await fleet.execute(ReadHolding(UAV, (up.mission_id + 1, sites)))
    assert other.present and other.mission_id != up.mission_id + 1

    step = await fleet.execute(StepWorld(2, 3))
    assert step.present and step.ok and mission.sim.world.round == 2
    home = await fleet.execute(ReturnHome(UAV))  # landed and disarmed: refused, in one line
    assert not home.ok and "DENIED" in home.error and "\n" not in home.error


async def test_a_cleaning_visit_and_a_refused_arm(mission):
    """The rover's cleaning report comes as a CleaningReport of its mission (0 or 1); a
    vehicle whose battery failed refuses to arm (a failed CommandOutcome naming the
    refusal) and says why (an error StatusLine); an unknown site cannot be built."""
    await mission.discovered()
    mission.adopt()
    fleet = mission.fleet
    bad = await fleet.execute(UploadRoute(UGV, (99,)))
    assert not bad.ok and bad.error.startswith("cannot build:") and bad.mission_id == 0
    up = await fleet.execute(UploadRoute(UGV, (3,)))
    assert up.ok, up.error
    assert (await fleet.execute(ArmVehicle(UGV))).ok
    assert (await fleet.execute(StartMission(UGV))).ok
    await wait_until_async(lambda: mission.of(CleaningReport, UGV) and mission.of(MissionDone, UGV),
                           60.0, lambda: f"the rover's report: {mission.events[-8:]}")
    (report,) = mission.of(CleaningReport, UGV)
    assert (report.site, report.mission_id) == (3, up.mission_id)
    assert report.value in (0.0, 1.0)
    assert not mission.of(HazardReading)

    mission.sim.fail_battery(UAV)
    refused = await fleet.execute(ArmVehicle(UAV))
    assert not refused.ok and refused.error
    await wait_until_async(lambda: mission.of(StatusLine, UAV), 20.0, "the refusal's text")
    said = mission.of(StatusLine, UAV)[0]
    assert said.level == "error" and "battery" in said.text.lower()


async def test_status_lines_are_whole_and_only_warnings(mission):
    """STATUSTEXT from a member on its own link: a WARNING is a "warning" StatusLine, a
    text in two chunks one line, an INFO nothing."""
    await mission.discovered()
    mission.adopt()
    link = mission.fleet.link_of(UAV)
    peer = link.registry.owner_peer(UAV)
    enc = m2.MAVLink(None, srcSystem=UAV, srcComponent=1)
    long = "Preflight Fail: " + "x" * 60
    for msg in (m2.MAVLink_statustext_message(m2.MAV_SEVERITY_INFO, b"Takeoff detected"),
                m2.MAVLink_statustext_message(m2.MAV_SEVERITY_WARNING, b"Wind too strong"),
                m2.MAVLink_statustext_message(m2.MAV_SEVERITY_ERROR, long[:50].encode(), 7, 0),
                m2.MAVLink_statustext_message(m2.MAV_SEVERITY_ERROR, long[50:].encode(), 7, 1)):
        link.feed_datagram(msg.pack(enc), peer)
    assert mission.of(StatusLine, UAV) == [StatusLine(UAV, "warning", "Wind too strong"),
                                           StatusLine(UAV, "error", long)]


async def test_a_members_sysid_on_another_link_is_dropped_and_counted(mission):
    """An attacker heartbeats as the UAV on the rover's and the world's links and sends
    readings and a failsafe text in its name there: ForeignSysid events (counted), each
    reading refused, no StatusLine, and the spoofer falling silent there is no LinkLost."""
    await mission.discovered()
    mission.adopt()
    fleet = mission.fleet
    targets = [link for link in mission.links if link is not fleet.link_of(UAV)]
    enc = m2.MAVLink(None, srcSystem=UAV, srcComponent=1)
    data = [0.0] * 58
    data[:7] = [1.0, 12345.0, 1.0, 0.0, 1.0, 150.0, 0.0]
    packets = [m2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(enc),
               m2.MAVLink_statustext_message(2, b"Spoofed: failsafe").pack(enc),
               m2.MAVLink_debug_float_array_message(0, b"HZFLEET", 1, data).pack(enc)]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    try:
        for link in targets:
            for packet in packets:
                sock.sendto(packet, link.local_address)
        await wait_until_async(lambda: len(mission.of(ReadingsRefused)) == len(targets), 10.0,
                               lambda: f"the spoofed readings refused: {mission.events}")
    finally:
        sock.close()
    foreign = mission.of(ForeignSysid, UAV)
    assert fleet.foreign_dropped == len(foreign) >= 2 * len(targets)
    assert mission.of(ReadingsRefused) == [ReadingsRefused(1)] * len(targets)
    # the spoofed heartbeat made the UAV's sysid owned on those links: it falls silent there
    await wait_until_async(lambda: all(link.registry.get(UAV, 1).lost for link in targets),
                           20.0, "the spoofer lost on the other links")
    assert not mission.of(StatusLine) and not mission.of(LinkLost)
    assert not mission.of(HazardReading)


async def test_lost_and_back_on_its_own_link(mission):
    """A member silent for its link's loss timeout is LinkLost (the rover's radio drops
    nearly everything), and LinkBack when it heartbeats again; the UAV is not lost."""
    await mission.discovered()
    mission.adopt()
    mission.sim.set_link_faults(UGV, LinkFaults(loss_from_vehicle=0.999))
    await wait_until_async(lambda: mission.of(LinkLost, UGV), 30.0, "the rover lost")
    mission.sim.set_link_faults(UGV, LinkFaults())
    await wait_until_async(lambda: mission.of(LinkBack, UGV), 30.0, "the rover back")
    lost = mission.of(LinkLost, UGV)
    assert len(lost) == 1 and lost[0].silent_for > 0
    assert mission.events.index(lost[0]) < mission.events.index(LinkBack(UGV))
    assert not mission.of(LinkLost, UAV)


async def test_vehicles_seen_on_one_udpin_link_and_no_world_to_step():
    """Adopted before anything heartbeats, on one ``udpin`` link every node sends to: a
    VehicleSeen per vehicle (not the world component, which is no vehicle); with no world
    configured the round signal reports it absent."""
    sc = scenario(SCENARIO)
    link = await open_link("udpin:127.0.0.1:0")
    try:
        opts = FleetOptions(seed=5, speedup=SPEEDUP, remote=link.local_address,
                            **telemetry_rates(SPEEDUP, 20.0))
        async with SimFleet(sc, opts) as sim:
            home, sites = _area(sim, sc)
            fleet = Fleet([link], home=home, sites=sites, route=ROUTE, client=CLIENT)
            mission = Mission(sim, fleet, [link])
            mission.adopt()
            try:
                await wait_until_async(lambda: len(mission.of(VehicleSeen)) == 2, 20.0,
                                       lambda: f"both vehicles: {mission.events}")
                assert sorted((e.sysid, e.kind) for e in mission.of(VehicleSeen)) == [
                    (UAV, "multicopter"), (UGV, "rover")]
                assert not fleet.world_present()
                step = await fleet.execute(StepWorld(2, 3))
                assert not step.present and not step.ok and step.retries == 0
                assert sim.world.round == 1
            finally:
                fleet.close()
    finally:
        await link.close()
