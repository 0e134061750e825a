"""Walker scenarios: crossing at a crosswalk, and stepping out from behind a parked car mid-block."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from datagen.scenarios.actors import ScriptedWalker
from datagen.scenarios.base import Scenario, stretch_intervals
from expert.geometry import cross2
from expert.route import Route, route_crossings
from expert.world import LaneKind, RoadMap, StaticObstacle, WorldView


def _route_frame(route: Route, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Point, forward and left unit vectors of the route at s."""
    yaw = route.heading_at(s)
    forward = np.array([np.cos(yaw), np.sin(yaw)])
    return route.point_at(s), forward, np.array([-forward[1], forward[0]])


class PedestrianCrossing(Scenario):
    name = "PedestrianCrossing"
    summary = "walkers cross at a crosswalk the ego is about to drive over"
    defaults = {"walkers": 2, "speed": 1.4, "margin": 1.0}

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        return [(s, s) for s, _ in route_crossings(route, roadmap)]

    def setup(self) -> None:
        s, lane_id = min(route_crossings(self.route, self.map), key=lambda c: abs(c[0] - self.trigger_s))
        self.crossing_s = s
        crossing = self.map.lanes[lane_id]
        point, forward, _ = _route_frame(self.route, s)
        ends = [crossing.centre[0], crossing.centre[-1]]
        # Start on the ego's right (the kerb it is driving along) and walk to the far side.
        start, end = sorted(ends, key=lambda e: cross2(forward, e - point))
        direction = (end - start) / max(np.hypot(*(end - start)), 1e-9)
        self.walkers = []
        for k in range(int(self.p["walkers"])):
            side = np.array([-direction[1], direction[0]]) * (0.8 * k - 0.4)
            path = np.array([start - direction * (1.0 + 0.7 * k), end + direction * 1.5]) + side
            self.walkers.append(
                ScriptedWalker(self.world, f"{self.prefix}.w{k}", path, self.p["speed"] * (1 - 0.08 * k))
            )
        self.to_route = float(np.hypot(*(start - point))) + 1.0

    def tick(self, view: WorldView, ego_s: float) -> None:
        # Start so the first walker reaches the ego's path `margin` seconds before the ego would.
        ready = (
            self.time_to(view, ego_s, self.crossing_s) <= self.to_route / self.p["speed"] + self.p["margin"]
        )
        for walker in self.walkers:
            if ready and not walker.started:
                walker.start()
            walker.step(view.dt)


class DynamicObjectCrossing(Scenario):
    name = "DynamicObjectCrossing"
    summary = "a walker steps out into the ego's lane from behind a car parked at the kerb"
    defaults = {"speed": 1.9, "margin": 0.4, "car_gap": 1.5}
    car_lateral: ClassVar[float] = 0.6  # metres the parked car's centre stands outside the lane edge

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        def by_kerb(lane) -> bool:
            return lane.right is None and any(
                ln.road == lane.road and ln.kind is LaneKind.SIDEWALK for ln in roadmap.lanes.values()
            )

        return stretch_intervals(route, roadmap, 35.0, 20.0, by_kerb)

    def setup(self) -> None:
        s = self.trigger_s
        lane = self.map.lanes[self.route.lane_at(s)]
        half = lane.width / 2
        point, forward, left = _route_frame(self.route, s)
        car_length = 4.6
        car_centre = point - forward * (self.p["car_gap"] + car_length / 2) - left * (half + self.car_lateral)
        yaw = float(np.arctan2(forward[1], forward[0]))
        self.world.add_obstacle(
            StaticObstacle(f"{self.prefix}.car", "parked_car", *car_centre, yaw, car_length, 1.9, 1.5)
        )
        start = point - left * (half + 1.3)
        end = point + left * (half + 4.0)
        self.walker = ScriptedWalker(self.world, f"{self.prefix}.w0", np.array([start, end]), self.p["speed"])
        self.to_route = half + 1.3

    def tick(self, view: WorldView, ego_s: float) -> None:
        if not self.walker.started and (
            self.time_to(view, ego_s, self.trigger_s) <= self.to_route / self.p["speed"] + self.p["margin"]
        ):
            self.walker.start()
        self.walker.step(view.dt)
