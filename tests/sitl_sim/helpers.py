"""Shared helpers for the sitl_sim tests: a home, site worlds, mission builders."""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pymap3d
from pymavlink.dialects.v20 import common as m2

from fleet_link.firmware import VehicleKind
from fleet_link.geo import GeoPoint
from fleet_link.mission.items import MissionItem
from hazmodel.scenario import parse_scenario
from hazmodel.world_params import WorldParams
from sitl_sim.config import VehicleConfig
from sitl_sim.truth import SimWorld
from sitl_sim.world import HazardWorld, Layout

HOME = (47.397742, 8.545594, 488.0)
HOME_GEO = GeoPoint(*HOME)


def at(east_m: float, north_m: float) -> tuple[float, float]:
    """lat, lon of a point east/north (m) of HOME."""
    lat, lon, _ = pymap3d.enu2geodetic(east_m, north_m, 0.0, *HOME)
    return float(lat), float(lon)


def copter(**kw) -> VehicleConfig:
    base = dict(sysid=1, kind=VehicleKind.COPTER, flavor="px4", home=HOME)
    base.update(kw)
    return VehicleConfig(**base)


def rover(**kw) -> VehicleConfig:
    base = dict(sysid=3, kind=VehicleKind.ROVER, flavor="ardupilot", home=HOME,
                cruise_speed_mps=2.0, tank_capacity=100.0)
    base.update(kw)
    return VehicleConfig(**base)


def uav_mission(points_m, alt=20.0, hold=5.0, *, rtl=True, command=16) -> list[MissionItem]:
    """Takeoff at home, a waypoint per (east, north) point, RTL (user items, seq from 0)."""
    items = [MissionItem.waypoint(0, HOME[0], HOME[1], alt, command=22)]
    for e, n in points_m:
        lat, lon = at(e, n)
        items.append(MissionItem.waypoint(len(items), lat, lon, alt, hold=hold, command=command))
    if rtl:
        items.append(MissionItem(seq=len(items), frame=2, command=20))
    return items


def rover_mission(points_m, hold=2.0) -> list[MissionItem]:
    items: list[MissionItem] = []
    for e, n in points_m:
        lat, lon = at(e, n)
        items.append(MissionItem.waypoint(len(items), lat, lon, 0.0, hold=hold))
        items.append(MissionItem(seq=len(items), frame=2, command=183, param1=9, param2=1900))
    items.append(MissionItem(seq=len(items), frame=2, command=20))
    return items


def small_world(hazard=(50.0, 80.0, 10.0), positions_km=((0.1, 0.0), (0.0, 0.2), (-0.15, -0.05)),
                seed=7, **params) -> SimWorld:
    layout = Layout(np.asarray(positions_km, float), np.asarray(hazard, float),
                    np.zeros(len(hazard)))
    return SimWorld(HazardWorld(layout, WorldParams(**params), seed), HOME_GEO)


def command(target: int, cmd: int, *params: float) -> m2.MAVLink_command_long_message:
    p = list(params) + [0.0] * (7 - len(params))
    return m2.MAVLink_command_long_message(target, 1, cmd, 0, *p)


def scenario(text: str = "", name: str = "t"):
    return parse_scenario(f'name = "{name}"\n{text}')


def dist(a, b) -> float:
    return math.dist(a, b)


class Ground:
    """A bare ground station: one UDP socket, MAVLink 2, sysid 255."""

    def __init__(self, signing_key: bytes | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.mav = m2.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 1
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 100_000)
        self.heard: list = []
        self.sources: set[tuple[str, int]] = set()  # every address a datagram came from

    def send(self, address, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), address)

    def hello(self, address) -> None:
        self.send(address, self.mav.heartbeat_encode(6, 8, 0, 0, 4))

    def command(self, address, target, cmd, *params) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(address, self.mav.command_long_encode(target, 1, cmd, 0, *p))

    def drain(self) -> None:
        """Forget what was received and not read yet."""
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recvfrom(65535)
        except BlockingIOError:
            pass
        finally:
            self.sock.settimeout(0.2)

    def listen(self, until, deadline_s: float = 30.0):
        """Receive until ``until(msg)`` holds for a message; return it."""
        end = time.monotonic() + deadline_s
        while time.monotonic() < end:
            try:
                data, source = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            self.sources.add(source)
            for msg in self.mav.parse_buffer(data) or []:
                self.heard.append(msg)
                if until(msg):
                    return msg
        raise AssertionError(f"nothing matched within {deadline_s} s; heard "
                             f"{sorted({m.get_type() for m in self.heard})}")

    def close(self) -> None:
        self.sock.close()
