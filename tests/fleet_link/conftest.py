"""Shared fixtures for the fleet_link link/client tests.

* :class:`MavsdkVehicle` -- a MAVSDK 4.1 AUTOPILOT (mission_raw_server and
  action_server, compid 1) that ``udpout``s to our link socket. One ``Mavsdk``
  instance per vehicle; :meth:`MavsdkVehicle.stop` ends the subscriptions,
  destroys the plugins and the instance.
* :class:`UdpVehicle` -- helper-1's pure ``VehicleMissionServer`` (PX4 or
  ArduPilot behaviour) behind a small asyncio UDP endpoint that heartbeats,
  answers arm/mode/mission-start commands and can drop packets with a seeded
  RNG. Used for firmware-specific and CLI tests.

Both bind/learn only 127.0.0.1 with OS-chosen ports.
"""

from __future__ import annotations

import asyncio
import contextlib
import random
from typing import Any

import pytest_asyncio
from pymavlink.dialects.v20 import common as m2

from fleet_link.firmware import Flavor
from fleet_link.mission.vehicle import VehicleMissionServer


class MavsdkVehicle:
    """A MAVSDK vehicle (sysid ``sysid``, compid 1) sending to 127.0.0.1:``port``."""

    def __init__(self, sysid: int, port: int) -> None:
        self.sysid = sysid
        self.port = port
        self.incoming: list[Any] = []  # MissionPlan objects received
        self.clears: list[int] = []
        self.modes: list[Any] = []
        self.arms: list[Any] = []
        self._tasks: list[asyncio.Task] = []
        self.sdk = None
        self.mission = None
        self.action = None

    async def start(self) -> MavsdkVehicle:
        """Create the Mavsdk instance, its connection and plugins; start the watchers."""
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.action_server import ActionServerAsync
        from mavsdk.asyncio.plugins.mission_raw_server import MissionRawServerAsync
        from mavsdk.plugins.action_server import AllowableFlightModes

        cfg = Configuration.create_with_component_type(ComponentType.AUTOPILOT)
        cfg.system_id = self.sysid
        self.sdk = Mavsdk(cfg)
        await self.sdk.add_any_connection(f"udpout://127.0.0.1:{self.port}")
        component = await self.sdk.server_component(0)
        self.mission = MissionRawServerAsync(component)
        self.action = ActionServerAsync(component)
        await self.action.set_armable(True, True)
        await self.action.set_allowable_flight_modes(
            AllowableFlightModes(True, True, True, True, True, True, True)
        )
        self._watch(self.mission.subscribe_incoming_mission(), lambda x: self.incoming.append(x[1]))
        self._watch(self.mission.subscribe_clear_all(), self.clears.append)
        self._watch(self.action.subscribe_flight_mode_change(), lambda x: self.modes.append(x[1]))
        self._watch(self.action.subscribe_arm_disarm(), lambda x: self.arms.append(x[1]))
        return self

    def _watch(self, agen: Any, sink: Any) -> None:
        async def run() -> None:
            try:
                async for value in agen:
                    sink(value)
            finally:
                await agen.aclose()

        self._tasks.append(asyncio.create_task(run()))

    async def wait_for(self, predicate: Any, timeout: float = 3.0) -> None:
        """Poll until ``predicate()`` is true (MAVSDK callbacks arrive from its thread)."""
        deadline = asyncio.get_running_loop().time() + timeout
        while not predicate():
            if asyncio.get_running_loop().time() > deadline:
                raise AssertionError("condition not met in time")
            await asyncio.sleep(0.01)

    async def complete_current_item(self) -> None:
        """Tell the MAVSDK mission server the current item is done (it reports progress)."""
        await self.mission.set_current_item_complete()

    async def stop(self) -> None:
        """Cancel watchers, destroy plugins and the Mavsdk instance."""
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._tasks.clear()
        for plugin in (self.action, self.mission):
            if plugin is not None:
                plugin.destroy()
        self.action = self.mission = None
        if self.sdk is not None:
            self.sdk.destroy()
            self.sdk = None


@pytest_asyncio.fixture
async def mavsdk_vehicles():
    """Factory ``await make(sysid, port)`` of MAVSDK vehicles, all stopped at teardown."""
    made: list[MavsdkVehicle] = []

    async def make(sysid: int, port: int) -> MavsdkVehicle:
        vehicle = MavsdkVehicle(sysid, port)
        made.append(vehicle)
        return await vehicle.start()

    yield make
    for vehicle in made:
        await vehicle.stop()


class _VehicleProtocol(asyncio.DatagramProtocol):
    def __init__(self, owner: UdpVehicle) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.owner._on_datagram(data, addr)


class UdpVehicle:
    """``VehicleMissionServer`` on UDP: heartbeats to ``gcs``, answers commands, seeded loss.

    ``mav_type``/``flavor`` select what the heartbeat says (e.g. 2 + PX4,
    10 + ArduPilot). ``loss`` drops that fraction of packets in each direction.
    ``refuse_commands`` makes every COMMAND_LONG answer MAV_RESULT_DENIED.
    With ``gcs=None`` it behaves as a ``udpin`` vehicle: silent until it hears
    a packet, then it talks to that address (:attr:`address` is its own).
    """

    def __init__(
        self,
        sysid: int,
        flavor: Flavor,
        gcs: tuple[str, int] | None,
        *,
        mav_type: int = 2,
        loss: float = 0.0,
        seed: int = 0,
        heartbeat_interval: float = 0.2,
        refuse_commands: bool = False,
        home: tuple[float, float, float] = (47.397742, 8.545594, 488.0),
    ) -> None:
        self.sysid = sysid
        self.flavor = flavor
        self.gcs = gcs
        self.mav_type = mav_type
        self.loss = loss
        self.rng = random.Random(seed)
        self.heartbeat_interval = heartbeat_interval
        self.refuse_commands = refuse_commands
        self.server = VehicleMissionServer(sysid, 1, flavor, home=home)
        self.codec = m2.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.parser = m2.MAVLink(None)
        self.parser.robust_parsing = True
        self.commands: list[Any] = []
        self.base_mode = 0
        self.custom_mode = 0
        self._transport: asyncio.DatagramTransport | None = None
        self._tasks: list[asyncio.Task] = []
        self._timer: asyncio.TimerHandle | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    async def start(self) -> UdpVehicle:
        """Bind 127.0.0.1:0 and start heartbeating to the ground station."""
        self._loop = asyncio.get_running_loop()
        self._transport, _ = await self._loop.create_datagram_endpoint(
            lambda: _VehicleProtocol(self), local_addr=("127.0.0.1", 0)
        )
        self._tasks.append(asyncio.create_task(self._heartbeat()))
        return self

    async def stop(self) -> None:
        """Stop heartbeating and close the socket."""
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        if self._timer is not None:
            self._timer.cancel()
        if self._transport is not None:
            self._transport.close()

    def _now(self) -> float:
        assert self._loop is not None
        return self._loop.time()

    def send(self, msg: Any) -> None:
        """Send ``msg`` to the ground (subject to loss)."""
        buf = msg.pack(self.codec)
        self.codec.seq = (self.codec.seq + 1) % 256
        if self._transport is None or self.gcs is None:
            return
        if self.rng.random() >= self.loss:
            self._transport.sendto(buf, self.gcs)

    async def _heartbeat(self) -> None:
        while True:
            self.send(
                m2.MAVLink_heartbeat_message(
                    self.mav_type, self.flavor.autopilot, self.base_mode, self.custom_mode, 4, 3
                )
            )
            await asyncio.sleep(self.heartbeat_interval)

    @property
    def address(self) -> tuple[str, int]:
        """The vehicle's own (host, port)."""
        assert self._transport is not None
        host, port = self._transport.get_extra_info("sockname")[:2]
        return host, port

    def _on_datagram(self, data: bytes, addr: Any) -> None:
        if self.gcs is None:
            self.gcs = (addr[0], addr[1])
        if self.rng.random() < self.loss:
            return
        for msg in self.parser.parse_buffer(data) or []:
            if msg.get_type() == "BAD_DATA":
                continue
            if msg.get_type() == "COMMAND_LONG" and msg.target_system == self.sysid:
                self._on_command(msg)
                continue
            self.server.receive(msg, self._now())
        self._pump()

    def _on_command(self, msg: Any) -> None:
        self.commands.append(msg)
        result = m2.MAV_RESULT_DENIED if self.refuse_commands else m2.MAV_RESULT_ACCEPTED
        if not self.refuse_commands:
            if msg.command == m2.MAV_CMD_COMPONENT_ARM_DISARM:
                self.base_mode = (self.base_mode | 128) if msg.param1 == 1 else (self.base_mode & ~128)
            elif msg.command == m2.MAV_CMD_DO_SET_MODE:
                self.base_mode |= int(msg.param1)
                self.custom_mode = int(msg.param2)
        self.send(
            m2.MAVLink_command_ack_message(
                msg.command, result, 255, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def _pump(self) -> None:
        for out in self.server.drain():
            self.send(out)
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        due = self.server.next_timer()
        if due is not None and self._loop is not None:
            self._timer = self._loop.call_later(max(0.0, due - self._now()), self._on_timer)

    def _on_timer(self) -> None:
        self._timer = None
        self.server.handle_timer(self._now())
        self._pump()


@pytest_asyncio.fixture
async def udp_vehicles():
    """Factory ``await make(sysid, flavor, gcs, **kw)`` of UdpVehicles, stopped at teardown."""
    made: list[UdpVehicle] = []

    async def make(sysid: int, flavor: Flavor, gcs: tuple[str, int] | None, **kw: Any) -> UdpVehicle:
        vehicle = UdpVehicle(sysid, flavor, gcs, **kw)
        made.append(vehicle)
        return await vehicle.start()

    yield make
    for vehicle in made:
        await vehicle.stop()
