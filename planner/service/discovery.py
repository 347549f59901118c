"""Finding a mission's fleet: wait for the heartbeats it needs, then name the roles.

:func:`find_roles` waits (up to ``discovery_timeout_s``) until the fleet facade
(:class:`fleet_link.fleet.facade.Fleet`) hears at least the mission's UAVs and rovers and,
when the service needs one, the simulator's world component; the roles are then
assigned by heartbeat kind (:func:`planner.service.config.assign_roles`). A resumed
mission keeps its journaled roles, by sysid, whoever heartbeats now.
"""

from __future__ import annotations

import asyncio
import logging

from fleet_link.fleet.facade import Fleet
from hazmodel.scenario import Scenario
from planner.mission.machine import MissionRun
from planner.service.config import Role, ServiceConfig, ServiceError, assign_roles

__all__ = ["find_roles"]

log = logging.getLogger(__name__)


async def find_roles(fleet: Fleet, config: ServiceConfig, scenario: Scenario,
                     resumed: MissionRun | None = None) -> list[Role]:
    """The mission's roles once its fleet heartbeats (``resumed``: the journaled fleet's).

    Raises :class:`ServiceError` when no UAV or no rover (or no required world)
    heartbeats within ``discovery_timeout_s`` (naming a signing mismatch or the links
    that heard nothing, when that is why), and when the links have no key but the
    vehicles sign (they would drop every command).
    """
    if resumed is not None:
        want_uav = sum(v.kind == "uav" for v in resumed.vehicles.values())
        want_ugv = len(resumed.vehicles) - want_uav
    else:
        want_uav, want_ugv = scenario.fleet.uavs, scenario.fleet.ugvs
    loop = asyncio.get_running_loop()
    deadline = loop.time() + config.discovery_timeout_s
    while True:
        roles = assign_roles(fleet.vehicles())
        n_uav = sum(r.kind == "uav" for r in roles)
        n_ugv = len(roles) - n_uav
        world_ok = (config.world_sysid is None or not config.world_required
                    or fleet.world_present())
        if (n_uav >= want_uav and n_ugv >= want_ugv and world_ok) or loop.time() >= deadline:
            break
        await asyncio.sleep(0.05)
    if not n_uav or not n_ugv:
        why = fleet.link_trouble()
        raise ServiceError(f"found {n_uav} UAV(s) and {n_ugv} rover(s) within "
                           f"{config.discovery_timeout_s:g} s; need at least one of each"
                           + (f": {why}" if why else ""))
    # heard without a key, vehicles that sign would drop every command: say so now
    signers = fleet.unverified_signers(r.sysid for r in roles)
    if signers:
        raise ServiceError(signers)
    if config.world_sysid is not None and not fleet.world_present() and config.world_required:
        raise ServiceError(f"no simulator world component (sysid {config.world_sysid}) "
                           "heartbeats")
    if resumed is None:
        return roles
    # a vehicle of the journal that does not heartbeat is reported absent (and lost); a
    # new one gets no role
    heard = {info.sysid for info in fleet.vehicles()}
    roles = [Role(v.name, v.sysid, v.kind) for v in resumed.vehicles.values()]
    missing = [r.name for r in roles if r.sysid not in heard]
    if missing:
        log.warning("resume: %s do(es) not heartbeat", ", ".join(missing))
    return roles
