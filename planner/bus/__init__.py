"""The Zenoh bus: key space, configuration, the planner's and the monitors' sides, the messages and the one state reducer."""
