"""sitl_sim package."""
