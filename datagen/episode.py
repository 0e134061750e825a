"""One route driven once: the map built (or taken from the cache), the route planned on it, the world
reset with the route's seed and traffic, the scenarios set up, and every tick the scenarios told
where the ego has got to. The expert, the collector and the evaluator all drive through this.

The route file's `world` picks the backend: SUMO (its scenarios are our classes, set up here) or
highway-env (the environment is the scenario; imported only for such routes, so SUMO-only use never
loads it). Both are a `datagen.worlds.base.World`."""

from __future__ import annotations

from pathlib import Path

from datagen.maps import build_map
from datagen.maps.roadmap import load_roadmap
from datagen.routes.file import RouteFile
from datagen.routes.plan import plan_route
from datagen.scenarios import SCENARIOS, Scenario
from datagen.worlds.base import EgoStart, World
from datagen.worlds.sumo import SumoWorld
from expert.world import Control, RoadMap, WorldView


def open_world(route_file: RouteFile, map_cache: str | Path) -> World:
    """The world a route file asks for, on its map."""
    if route_file.highway is not None:
        from datagen.worlds.highway import HighwayWorld

        return HighwayWorld(route_file.highway)
    return SumoWorld(build_map(route_file.map, map_cache))


def route_map(route_file: RouteFile, map_cache: str | Path) -> RoadMap:
    """The static road map a route file drives on, without starting its simulator (for `view`)."""
    if route_file.highway is not None:
        from datagen.worlds.highway import scene_roadmap

        return scene_roadmap(route_file.highway)
    return load_roadmap(build_map(route_file.map, map_cache).net_file)


class Episode:
    def __init__(self, route_file: RouteFile, map_cache: str | Path, source: str | None = None) -> None:
        self.file = route_file
        self.world = open_world(route_file, map_cache)
        self.route = plan_route(
            self.world.map,
            route_file.roads,
            route_file.start_lane,
            route_file.start_s,
            route_file.end_s,
            source=source or route_file.id,
        )
        self.scenarios: list[Scenario] = []
        self.perturbing: list[Scenario] = []  # the scenarios that act on the ego's own controls
        self.ego_s = 0.0
        self.lateral = 0.0

    @property
    def map(self):
        return self.world.map

    def reset(self) -> WorldView:
        rf = self.file
        self.scenarios = [
            SCENARIOS[spec.type](spec, self.world, self.route, rf.seed)
            for spec in rf.scenarios
            if rf.highway is None  # highway-env's scenario is the environment itself
        ]
        self.perturbing = [sc for sc in self.scenarios if type(sc).perturb is not Scenario.perturb]
        start = EgoStart(route=rf.roads, lane=rf.start_lane, s=rf.start_s, speed=rf.start_speed)
        view = self.world.reset(seed=rf.seed, traffic=rf.traffic, ego=start, prepare=self._setup_scenarios)
        self.ego_s, self.lateral = 0.0, 0.0
        return view

    def _setup_scenarios(self) -> None:
        for scenario in self.scenarios:
            scenario.setup()

    def step(self, control: Control) -> WorldView:
        for scenario in self.perturbing:
            control = scenario.perturb(control, self.ego_s)
        view = self.world.step(control)
        self.ego_s, self.lateral = self.route.project((view.ego.x, view.ego.y), hint=self.ego_s)
        for scenario in self.scenarios:
            scenario.tick(view, self.ego_s)
        return view

    @property
    def finished(self) -> bool:
        """The ego has reached the end of its route."""
        return self.ego_s >= self.route.length - 1.0
