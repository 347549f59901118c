"""fleet_link: MAVLink 2 to PX4 and ArduPilot vehicles -- missions from routes, over lossy UDP.

Layers (bottom up):

* :mod:`fleet_link.link` -- asyncio UDP + pymavlink codec, one parser per peer,
  our GCS heartbeat; :mod:`fleet_link.registry` -- who is out there (pure).
* :mod:`fleet_link.mission_protocol`, :mod:`fleet_link.commands`,
  :mod:`fleet_link.firmware` -- the I/O-free protocol machines and firmware flavours.
* :mod:`fleet_link.client` -- drives the machines over a link (one vehicle or a fleet).
* :mod:`fleet_link.geo`, :mod:`fleet_link.routes` -- sites and routes to mission items.
* :mod:`fleet_link.mission_files` -- QGroundControl .plan and QGC WPL 110 files.
* :mod:`fleet_link.readings` -- hazard readings / cleaning reports in DEBUG_FLOAT_ARRAY;
  :mod:`fleet_link.status` -- STATUSTEXT lines (the vehicle's reasons).
* :mod:`fleet_link.tlog` -- .tlog telemetry logs; :mod:`fleet_link.cli` -- ``hazfleet mission``.

All errors derive from :class:`fleet_link.errors.FleetLinkError`.
"""

from fleet_link.client import (
    Battery,
    ClientConfig,
    FleetClient,
    Position,
    StartResult,
    VehicleClient,
    VerifyResult,
    attach_reading_collector,
    run_machine,
)
from fleet_link.commands import CommandResult, MissionEvent
from fleet_link.errors import FleetLinkError
from fleet_link.firmware import (
    ArduPilotFlavor,
    Flavor,
    PX4Flavor,
    VehicleKind,
    flavor_for_autopilot,
)
from fleet_link.geo import (
    GeoPoint,
    Site,
    enu_km_to_geodetic,
    geodetic_to_enu_km,
    sites_from_local_km,
)
from fleet_link.link import LinkConfig, MavlinkLink, open_link, parse_connection_string
from fleet_link.mission import MissionItem, MissionResult, Timeouts, missions_equal
from fleet_link.mission_files import MissionFile, read_mission_file, write_mission_file
from fleet_link.readings import (
    Reading,
    ReadingCollector,
    ReadingKind,
    decode_reading,
    encode_reading,
    mission_id_for_items,
)
from fleet_link.registry import ComponentKind, Firmware, VehicleInfo, VehicleRegistry
from fleet_link.routes import (
    MissionLimits,
    RouteConfig,
    RouteMission,
    route_to_mission,
    validate_items,
)
from fleet_link.tlog import TlogWriter

__all__ = [
    "ArduPilotFlavor",
    "Battery",
    "ClientConfig",
    "CommandResult",
    "ComponentKind",
    "Firmware",
    "FleetClient",
    "FleetLinkError",
    "Flavor",
    "GeoPoint",
    "LinkConfig",
    "MavlinkLink",
    "MissionEvent",
    "MissionFile",
    "MissionItem",
    "MissionLimits",
    "MissionResult",
    "PX4Flavor",
    "Position",
    "Reading",
    "ReadingCollector",
    "ReadingKind",
    "RouteConfig",
    "RouteMission",
    "Site",
    "StartResult",
    "Timeouts",
    "TlogWriter",
    "VehicleClient",
    "VehicleInfo",
    "VehicleKind",
    "VehicleRegistry",
    "VerifyResult",
    "attach_reading_collector",
    "decode_reading",
    "encode_reading",
    "enu_km_to_geodetic",
    "flavor_for_autopilot",
    "geodetic_to_enu_km",
    "mission_id_for_items",
    "missions_equal",
    "open_link",
    "parse_connection_string",
    "read_mission_file",
    "route_to_mission",
    "run_machine",
    "sites_from_local_km",
    "validate_items",
    "write_mission_file",
]
