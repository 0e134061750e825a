"""The rule-based expert driver (a PDM-Lite analogue). Knows nothing about any simulator: it reads a
`expert.world.WorldView` and returns `expert.world.Control`.

- world.py: the simulator-neutral view (RoadMap, actors, signals); roadgraph.py: queries on its
  road graph; route.py: the route and its junction passages; geometry.py: boxes, angles, frames;
  timebase.py: the tick and record rates.
- driver.py: the Expert, which each tick runs the parts below and hands the result to
  controllers.py; config.py: every tunable of it.
- path.py: the dense route; forecast.py: tracking and forecasting other road users;
  hazards.py: forecast conflicts, crosswalks, walkers in the lane; junctions.py: lights, stop
  signs, right of way; swerve.py: obstacle and emergency swerves; arbiter.py: candidates to the
  leading object through idm.py.
- plan.py: what the expert decided (the labels' source); relation.py: the oncoming / crossing /
  leading rule shared with the buckets; commentary.py: its sentence; agents.py: the expert and
  the naive baseline as agents.
"""
