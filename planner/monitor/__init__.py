"""Watching and steering a running mission: the terminal monitor and the `monitor` and `control` commands."""
