"""sitl_sim: a lightweight SITL fleet that speaks MAVLink like PX4 and ArduPilot.

See ``docs/sitl.md``. Entry points: :class:`sitl_sim.fleet.SimFleet` (a
scenario's fleet on UDP), :class:`sitl_sim.vehicle.SimVehicle` (one vehicle,
pure), :class:`sitl_sim.truth.SimWorld` (the ground truth), ``hazfleet sim``.
"""
