"""Routes: lane-level planning from roads, route files, and the scenario-centred route generator."""
