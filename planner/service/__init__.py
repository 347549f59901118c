"""The planner service: the asyncio shell over the fleet, its configuration, the rehearsal and the `run`/`rehearse`/`replay` commands."""
