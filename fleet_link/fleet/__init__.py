"""The fleet facade a mission uses: the one place an application meets MAVLink.

* :mod:`fleet_link.fleet.facade` -- :class:`~fleet_link.fleet.facade.Fleet`: the links,
  their events, the commands carried out;
* :mod:`fleet_link.fleet.events` -- what the fleet heard (typed events);
* :mod:`fleet_link.fleet.commands` -- what a mission asks of it, and the answers.
"""
