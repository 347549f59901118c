"""Many vehicles behind one link: :class:`FleetClient`, uploads fanned out with a bound.

A tool's view of a fleet (``hazfleet mission``-style uploads to many vehicles at once,
benchmarks/mission_upload.py); a mission's fleet is :class:`fleet_link.fleet.facade.Fleet`.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from fleet_link.client import ClientConfig, VehicleClient, VerifyResult
from fleet_link.errors import FleetLinkError, LinkError
from fleet_link.link import MavlinkLink
from fleet_link.mission.items import MissionItem, MissionResult

__all__ = ["FleetClient"]


class FleetClient:
    """Many vehicles behind one link, with bounded fan-out.

    ``max_concurrency`` bounds how many vehicles are served at once (an
    :class:`asyncio.Semaphore`); each vehicle still runs one transfer at a time.
    """

    def __init__(
        self,
        link: MavlinkLink,
        *,
        max_concurrency: int = 8,
        config: ClientConfig | None = None,
    ) -> None:
        if max_concurrency < 1:
            raise ValueError("max_concurrency must be >= 1")
        self.link = link
        self.config = config or ClientConfig()
        self._sem = asyncio.Semaphore(max_concurrency)
        self._vehicles: dict[int, VehicleClient] = {}

    def vehicle(self, sysid: int, **kw: Any) -> VehicleClient:
        """The (cached) client for ``sysid``."""
        client = self._vehicles.get(sysid)
        if client is None:
            client = VehicleClient(self.link, sysid, config=self.config, **kw)
            self._vehicles[sysid] = client
        return client

    async def _bounded(self, coro_fn: Callable[[], Any]) -> Any:
        async with self._sem:
            return await coro_fn()

    async def upload_many(
        self,
        missions: Mapping[int, Sequence[MissionItem]],
        *,
        verify: bool = False,
        home: tuple[float, float, float] | None = None,
        connect_timeout: float | None = None,
    ) -> dict[int, MissionResult | VerifyResult | FleetLinkError]:
        """Upload ``{sysid: items}`` concurrently; each vehicle gets only its own mission.

        Returns ``{sysid: result}``; a link problem for one vehicle (e.g. no
        heartbeat) is returned as its exception rather than raised.
        """

        async def one(sysid: int, items: Sequence[MissionItem]) -> Any:
            client = self.vehicle(sysid)
            try:
                await client.connect(connect_timeout)
                if verify:
                    return await client.upload_and_verify(items, home=home)
                return await client.upload_mission(items, home=home)
            except LinkError as exc:
                return exc

        sysids = list(missions)
        results = await asyncio.gather(
            *(self._bounded(lambda s=s: one(s, missions[s])) for s in sysids)
        )
        return dict(zip(sysids, results, strict=True))

    def close(self) -> None:
        """Close every vehicle client (telemetry subscriptions)."""
        for client in self._vehicles.values():
            client.close()
        self._vehicles.clear()
