"""fleet_link package."""
