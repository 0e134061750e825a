"""InvadingTurn: on a road with one lane each way, cones narrow the oncoming lane and a flow of
oncoming cars comes past them partly in the ego's lane; the ego keeps to the right of its own lane
and slows, without leaving it.

Leaderboard 2.0's: the flow starts `distance` + 30 m ahead of the trigger in the oncoming lane
and ends at the trigger, a car every 40 m at the ego's speed limit, each driving `offset` + half
its lane's width - 0.7 m (0.7: half a car's width, as CARLA takes it) left of its lane's centre,
so its side is `offset` m over the centre line for a car 1.4 m wide (0.25 m wider on each side for
ours); ten cones, 5 m apart from 15 m past the source, stand at 0.8 of the half width right of the
oncoming lane's centre. The oncoming lane has no background traffic while it runs (LB2:
ChangeOppositeBehavior(active=False)), nor has the ego's (RemoveRoadLane); the flow stops once the
ego is at its source.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from datagen.scenarios.actors import ScriptedRider
from datagen.scenarios.base import Scenario, stretch_intervals
from datagen.scenarios.obstacles import CONE
from expert.roadgraph import lane_position, reverse_road, road_lanes
from expert.route import Route
from expert.world import Lane, RoadMap, StaticObstacle, WorldView

SOURCE_AHEAD = 30.0  # metres past `distance` where the flow starts
SPACING = 40.0  # metres between the flow's cars
CAR_HALF = 0.7  # CARLA's half car width in the offset
SINK = 2.0  # a car this close to its path's end is removed
CONES = 10
CONE_FROM, CONE_STEP = 15.0, 5.0  # the first cone's distance past the source, and the spacing
CONE_SIDE = 0.8  # of the oncoming lane's half width, right of its centre (its kerb side)


class InvadingTurn(Scenario):
    name = "InvadingTurn"
    summary = "oncoming cars come past cones partly in the ego's lane: keep right within it and slow down"
    defaults: ClassVar[dict[str, float]] = {"distance": 100.0, "offset": 0.25}
    pre_distance = (40.0, 80.0)
    post_distance = (160.0, 200.0)

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        ahead = cls.defaults["distance"] * 1.1 + SOURCE_AHEAD + 10.0  # the flow's source, jittered
        return stretch_intervals(route, roadmap, 20.0, ahead, lambda lane: cls.passable(roadmap, lane))

    @classmethod
    def passable(cls, roadmap: RoadMap, lane: Lane) -> bool:
        return lane.left is None and reverse_road(roadmap, lane.road) is not None

    def setup(self) -> None:
        lane = self.map.lanes[self.route.lane_at(self.trigger_s)]
        reverse = reverse_road(self.map, lane.road)
        self.oncoming = self.map.lanes[road_lanes(self.map, reverse)[-1]]  # next to the ego's
        self.source_s = self.trigger_s + self.p["distance"] + SOURCE_AHEAD
        # The flow's line, left of the ego's lane centre, from the source back to the trigger.
        self.lateral = (lane.width + self.oncoming.width) / 2 - (
            self.p["offset"] + self.oncoming.width / 2 - CAR_HALF
        )
        self.speed = self.sim.lane.getMaxSpeed(lane.id)
        for k in range(CONES):
            s = self.source_s - CONE_FROM - CONE_STEP * k
            side = (lane.width + self.oncoming.width) / 2 + CONE_SIDE * self.oncoming.width / 2
            x, y = self._beside(s, side)
            self.world.add_obstacle(
                StaticObstacle(f"{self.prefix}.cone{k}", "cone", x, y, self.route.heading_at(s), *CONE)
            )
        self.world.close_road(lane.road)
        self.world.close_road(reverse)
        self.cars: list[ScriptedRider] = []
        self.sent = 0
        self.running = False

    def tick(self, view: WorldView, ego_s: float) -> None:
        self.running |= ego_s >= self.trigger_s
        if self.running and ego_s < self.source_s and self._source_free():
            self.cars.append(self._car())
        for car in list(self.cars):
            car.step(view.dt)
            if car.walked >= car.cum[-1] - SINK:
                car.remove()
                self.cars.remove(car)

    def _source_free(self) -> bool:
        """No car yet, or the last one SPACING metres on from the source (LB2's InvadingActorFlow)."""
        return not self.cars or self.cars[-1].walked > SPACING

    def _beside(self, s: float, lateral: float) -> tuple[float, float]:
        yaw = self.route.heading_at(s)
        x, y = self.route.point_at(s) + lateral * np.array([-np.sin(yaw), np.cos(yaw)])
        return float(x), float(y)

    def _car(self) -> ScriptedRider:
        along = np.linspace(self.source_s, self.trigger_s, 40)
        path = np.array([self._beside(s, self.lateral) for s in along])
        front = lane_position(self.map, self.oncoming.id, path[0])
        car = ScriptedRider(
            self.world, f"{self.prefix}.car{self.sent}", self.oncoming, front, path, self.speed, "scn_car"
        )
        car.start()
        self.sent += 1
        return car
