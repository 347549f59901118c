"""fleet_link: MAVLink 2 to PX4 and ArduPilot vehicles -- missions from routes, over lossy UDP.

Layers (bottom up); import each name from the module that defines it:

* :mod:`fleet_link.endpoint` -- connection strings and link settings;
  :mod:`fleet_link.codec` -- datagrams to messages, one parser per peer (pure);
  :mod:`fleet_link.link` -- asyncio UDP, our GCS heartbeat, routing;
  :mod:`fleet_link.registry` -- who is out there (pure).
* :mod:`fleet_link.mission`, :mod:`fleet_link.commands`, :mod:`fleet_link.firmware`,
  :mod:`fleet_link.telemetry` -- the I/O-free protocol machines, firmware flavours and
  the telemetry tracker.
* :mod:`fleet_link.driver` -- drives the machines over a link;
  :mod:`fleet_link.client` -- one vehicle's operations;
  :mod:`fleet_link.fleet_client` -- uploads fanned out over many vehicles.
* :mod:`fleet_link.fleet` -- the facade a mission uses: typed events from the links,
  typed commands to the vehicles (the one place an application meets MAVLink).
* :mod:`fleet_link.geo`, :mod:`fleet_link.routes` -- sites and routes to mission items.
* :mod:`fleet_link.mission_files` -- QGroundControl .plan and QGC WPL 110 files.
* :mod:`fleet_link.readings` -- hazard readings / cleaning reports in DEBUG_FLOAT_ARRAY;
  :mod:`fleet_link.status` -- STATUSTEXT lines (the vehicle's reasons).
* :mod:`fleet_link.signing` -- MAVLink 2 signing; :mod:`fleet_link.tlog` -- .tlog
  telemetry logs; :mod:`fleet_link.cli` -- ``hazfleet mission``.

All errors derive from :class:`fleet_link.errors.FleetLinkError`.
"""
