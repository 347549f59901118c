"""Giving a vehicle its geofence and rally points, and checking it still holds them.

:func:`transfer_geofence` carries out :class:`fleet_link.fleet.commands.UploadGeofence`
for :class:`fleet_link.fleet.facade.Fleet`: the FENCE mission, then the RALLY mission,
each uploaded and verified by download as a route's mission is
(:meth:`fleet_link.client.VehicleClient.upload_and_verify`); with ``check_first`` each
is downloaded first and uploaded only if the vehicle does not hold exactly it.
"""

from __future__ import annotations

from fleet_link.client import VehicleClient
from fleet_link.errors import FleetLinkError
from fleet_link.fleet.commands import GeofenceResult, UploadGeofence
from fleet_link.fleet.fence import FENCE, RALLY, fence_items, rally_items
from fleet_link.mission.items import missions_equal

__all__ = ["transfer_geofence"]


async def _holds(client: VehicleClient, items, mission_type: int) -> tuple[bool, int]:
    """(whether the vehicle holds exactly ``items`` of ``mission_type``, retries)."""
    down = await client.download_mission(mission_type=mission_type)
    return bool(down.ok and down.items is not None
                and missions_equal(tuple(items), tuple(down.items))), down.retries


async def transfer_geofence(client: VehicleClient, command: UploadGeofence) -> GeofenceResult:
    """Upload (or, ``check_first``, check and mend) a vehicle's fence and rally points."""
    missions = ((FENCE, "fence", fence_items(command.fence)),
                (RALLY, "rally points", rally_items(command.fence)))
    retries, uploaded = 0, False
    try:
        for mission_type, what, items in missions:
            if command.check_first:
                held, spent = await _holds(client, items, mission_type)
                retries += spent
                if held:
                    continue
            res = await client.upload_and_verify(items, mission_type=mission_type)
            retries += res.upload.retries + (res.download.retries if res.download else 0)
            if not res.ok:
                return GeofenceResult(False, retries, f"{what}: {res.error}", uploaded)
            uploaded = True
    except FleetLinkError as error:
        return GeofenceResult(False, retries, str(error), uploaded)
    return GeofenceResult(True, retries, "", uploaded, len(missions[0][2]), len(missions[1][2]))
