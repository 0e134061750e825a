"""Worlds: simulator backends that produce `expert.world.WorldView` snapshots (SUMO through libsumo;
highway-env later), the Python-side ego vehicle, and our own infraction checks."""
