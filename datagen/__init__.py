"""Data generation: maps, worlds (the SUMO backend), and, as they land, scenarios, routes, the camera
renderer, the shard writer and the collector."""
