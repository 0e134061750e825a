"""HazardAtSideLane(TwoWays): slow bicycles ride at the right edge of the ego's lane, then stop
there; the ego passes them through the next lane, or on a two-way road partly in the oncoming one.

Leaderboard 2.0's: two bicycles 9 m apart, 0.55 of the half lane width right of the lane centre,
ride `ride` metres (50 by default) at 10 km/h from when the scenario starts, the ego `distance`
metres before the first (100 by default), then hold their brakes.

SUMO has no sublanes here: its cars cannot pass a bicycle within its lane, so background traffic
would queue behind them (and the ego behind that queue, or into it). As CARLA's background
activity leaves space in front of the ego (LeaveSpaceInFront), cars in the bicycles' lane are sent
into the next one, and a two-way road is closed to background routing (the oncoming lane keeps its
traffic, the gap the ego must wait for).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from datagen.scenarios.actors import ScriptedRider, pose_along, send_around
from datagen.scenarios.base import Scenario, stretch_intervals
from expert.roadgraph import lane_position, reverse_road
from expert.route import Route
from expert.world import Lane, RoadMap, WorldView


class HazardAtSideLane(Scenario):
    name = "HazardAtSideLane"
    summary = "two slow bicycles ride at the edge of the ego's lane, then stop; pass them in the next lane"
    defaults: ClassVar[dict[str, float]] = {
        "distance": 100.0,
        "gap": 9.0,
        "offset": 0.55,  # of the half lane width, right of the lane centre
        "speed": 10 / 3.6,
        "ride": 50.0,
    }
    post_distance = (80.0, 150.0)

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        # Straight on past where they stop, so the whole ride stays in this lane.
        return stretch_intervals(route, roadmap, 40.0, 75.0, lambda lane: cls.passable(roadmap, lane))

    @classmethod
    def passable(cls, roadmap: RoadMap, lane: Lane) -> bool:
        return lane.left is not None

    def setup(self) -> None:
        self.lane = self.map.lanes[self.route.lane_at(self.trigger_s)]
        self.bicycles = [self._rider(k, self.trigger_s + k * self.p["gap"]) for k in range(2)]
        if self.lane.left is None:
            self.world.close_road(self.lane.road)

    def tick(self, view: WorldView, ego_s: float) -> None:
        for bicycle in self.bicycles:
            if not bicycle.started and self.trigger_s - ego_s <= self.p["distance"]:
                bicycle.start()
            bicycle.step(view.dt)
        if self.lane.left is not None and view.step % round(1.0 / view.dt) == 0:  # once a second
            ahead = self.bicycles[-1]
            last = lane_position(
                self.map, self.lane.id, np.array(pose_along(ahead.path, ahead.cum, ahead.walked)[:2])
            )
            send_around(self.world, self.lane, last)

    def _rider(self, k: int, s0: float) -> ScriptedRider:
        """The k-th bicycle, standing at route s `s0` until it starts, its path along the lane's
        right side."""
        along = np.linspace(s0, s0 + self.p["ride"], 26)
        yaw = np.array([self.route.heading_at(s) for s in along])
        right = np.stack([np.sin(yaw), -np.cos(yaw)], axis=1)
        centre = np.array([self.route.point_at(s) for s in along])
        path = centre + right * self.p["offset"] * self.lane.width / 2
        front = lane_position(self.map, self.lane.id, centre[0])
        return ScriptedRider(self.world, f"{self.prefix}.bicycle{k}", self.lane, front, path, self.p["speed"])


class HazardAtSideLaneTwoWays(HazardAtSideLane):
    name = "HazardAtSideLaneTwoWays"
    summary = (
        "two slow bicycles at the edge of the ego's lane on a two-way road: pass partly in the oncoming lane"
    )

    @classmethod
    def passable(cls, roadmap: RoadMap, lane: Lane) -> bool:
        return lane.left is None and reverse_road(roadmap, lane.road) is not None
