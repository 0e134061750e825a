"""Lane-blocking scenarios: a parked car, an accident, a construction site, a door opening.

Each blocks the ego's lane on a straight mid-block stretch. On a road with another lane in the same
direction the expert changes lane; on a two-way road with one lane it must wait for a gap in the
oncoming lane, so those variants send a stream of oncoming vehicles and close the road to
background routing (a queue behind the obstacle would hide the scenario).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from datagen.scenarios.actors import add_vehicle, block_lane, send_around
from datagen.scenarios.base import Scenario, stretch_intervals
from expert.roadgraph import lane_position, next_roads, reverse_road, road_lanes
from expert.route import Command, Route
from expert.world import Lane, RoadMap, StaticObstacle, WorldView

CAR = (4.6, 1.9, 1.5)
CONE = (0.4, 0.4, 0.7)
SIGN = (0.3, 0.9, 1.2)
ROAD_START = 1.0  # metres into its lane where an oncoming car can enter at the earliest
OUT_IN_ONCOMING = 0.3  # metres left of its lane centre from which the ego counts as pulling out


class _LaneBlocked(Scenario):
    """Place static obstacles around the trigger in the ego's lane; send oncoming traffic on two-way roads.

    `layout()` returns the obstacles as (kind, metres along the route from the trigger, metres left of
    the lane centre, size, yaw offset).
    """

    defaults = {"oncoming": 3, "oncoming_speed": 9.0, "headway": 4.5, "spawn_distance": 90.0}
    block: tuple[float, float] = (-3.0, 3.0)  # lane span SUMO's traffic must respect, around the trigger

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        return stretch_intervals(route, roadmap, 55.0, 25.0, lambda lane: cls.passable(roadmap, lane))

    @classmethod
    def passable(cls, roadmap: RoadMap, lane: Lane) -> bool:
        """A lane to change into, or an oncoming lane to wait for."""
        return lane.left is not None or reverse_road(roadmap, lane.road) is not None

    def layout(self, half: float) -> list[tuple[str, float, float, tuple[float, float, float], float]]:
        raise NotImplementedError

    def setup(self) -> None:
        s = self.trigger_s
        self.lane = self.map.lanes[self.route.lane_at(s)]
        yaw = self.route.heading_at(s)
        forward, left = np.array([np.cos(yaw), np.sin(yaw)]), np.array([-np.sin(yaw), np.cos(yaw)])
        centre = self.route.point_at(s)
        for k, (kind, along, lateral, size, dyaw) in enumerate(self.layout(self.lane.width / 2)):
            x, y = centre + forward * along + left * lateral
            self.world.add_obstacle(
                StaticObstacle(f"{self.prefix}.{kind}{k}", kind, float(x), float(y), yaw + dyaw, *size)
            )
        here = lane_position(self.map, self.lane.id, centre)
        block_lane(self.world, self.lane.id, here + self.block[0], here + self.block[1], self.prefix)
        self.block_from = here + self.block[0]
        self.two_way = self.lane.left is None
        self.reverse = reverse_road(self.map, self.lane.road) if self.two_way else None
        if self.two_way:  # the scenario's own stream is the only traffic the other way too
            self.world.close_road(self.lane.road)
            if self.reverse is not None:
                self.world.close_road(self.reverse)
        self.oncoming: list[_Oncoming] | None = None  # the stream, scheduled once the ego is near

    def tick(self, view: WorldView, ego_s: float) -> None:
        if self.reverse and self.oncoming is None and self.trigger_s - ego_s <= self.p["spawn_distance"]:
            self.oncoming = self._schedule_oncoming(view.time, self.time_to(view, ego_s, self.trigger_s))
        if self.oncoming:
            self._release_oncoming(view, ego_s)
        if not self.two_way and view.step % round(1.0 / view.dt) == 0:  # once a second
            send_around(self.world, self.lane, self.block_from)

    def _schedule_oncoming(self, now: float, ego_arrives: float) -> list[_Oncoming]:
        """A stream timed so its first car passes the site just as the ego gets there at its speed
        now: the ego has to wait for the gap behind it (or behind the next). The schedule is fixed
        here, as CARLA's OppositeActorFlow runs from its source whatever the ego does; where the
        timing would start the first car before the reverse road, the stream starts at the road's
        start now (a car that entered later would surprise an ego already committed to its pass)."""
        lane = self.map.lanes[road_lanes(self.map, self.reverse)[-1]]  # the lane next to the ego's
        at_obstacle = lane_position(self.map, lane.id, self.route.point_at(self.trigger_s))
        ahead = [r for r, turn in next_roads(self.map, self.reverse).items() if turn is Command.STRAIGHT]
        roads = [self.reverse, *ahead[:1]]
        speed = self.p["oncoming_speed"]
        first = max(ego_arrives - 1.0, 1.0)
        early = max(first - (at_obstacle - ROAD_START) / speed, 0.0)  # seconds the whole stream moves up
        stream = []
        for k in range(int(self.p["oncoming"])):
            seconds = first - early + k * self.p["headway"] * self.rng.uniform(0.7, 1.3)
            front = at_obstacle - speed * seconds
            late = max(ROAD_START - front, 0.0) / speed  # enters at the road's start this much later
            stream.append(
                _Oncoming(f"{self.prefix}.oncoming{k}", roads, lane.index, max(front, ROAD_START), now + late)
            )
        return stream

    def _release_oncoming(self, view: WorldView, ego_s: float) -> None:
        """Insert the cars that are due, except while the ego is out in their lane passing the site:
        a car that appeared there would meet it head-on, where a real one would have been in sight
        before the ego pulled out (CARLA's flow spawns only while its source is free)."""
        if self.route.project((view.ego.x, view.ego.y), hint=ego_s, window=20.0)[1] > OUT_IN_ONCOMING:
            return
        speed = self.p["oncoming_speed"]
        for car in [c for c in self.oncoming if c.due <= view.time]:
            add_vehicle(self.world, car.vid, car.roads, car.lane_index, car.front, speed)
            self.oncoming.remove(car)


@dataclass(frozen=True)
class _Oncoming:
    """A car of the oncoming stream, waiting to be inserted."""

    vid: str
    roads: list[str]
    lane_index: int
    front: float  # its front bumper along the reverse road's lane at insertion
    due: float  # simulation time it is due


class ParkedObstacle(_LaneBlocked):
    name = "ParkedObstacle"
    summary = "a car parked in the ego's lane blocks it; change lane, or wait for a gap in oncoming traffic"

    def layout(self, half):
        return [("parked_car", 0.0, -0.3, CAR, 0.0)]


class Accident(_LaneBlocked):
    name = "Accident"
    summary = "two crashed cars with a warning triangle and cones block the ego's lane"
    block = (-16.0, 8.0)

    def layout(self, half):
        return [
            ("sign", -15.0, -0.6, SIGN, 0.0),
            *[("cone", -12.0 + 2.0 * k, -half + 0.6 + 0.6 * k, CONE, 0.0) for k in range(3)],
            ("parked_car", 0.0, 0.1, CAR, math.radians(25)),
            ("parked_car", 5.5, -0.3, CAR, math.radians(-15)),
        ]


class ConstructionObstacle(_LaneBlocked):
    name = "ConstructionObstacle"
    summary = "a construction site (sign, taper of cones, barrier) closes the ego's lane"
    block = (-12.0, 12.0)

    def layout(self, half):
        taper = 10.5  # metres over which the cones close the lane
        cones = [
            ("cone", -taper + taper * k / 7, -half + (2 * half - 0.4) * k / 7, CONE, 0.0) for k in range(8)
        ]
        return [
            ("sign", -taper - 2.0, 0.0, SIGN, 0.0),
            *cones,
            ("barrier", 1.0, 0.0, (0.4, 2 * half - 0.4, 1.0), 0.0),
            *[("cone", 3.0 + 2.5 * k, half - 0.4, CONE, 0.0) for k in range(4)],
        ]


class VehicleOpensDoor(_LaneBlocked):
    name = "VehicleOpensDoor"
    summary = "a car parked at the kerb opens its door into the ego's lane as the ego comes near"
    defaults = {**_LaneBlocked.defaults, "open_distance": 25.0, "open_time": 2.5}
    block = (-2.5, 2.5)

    def layout(self, half):
        return [("parked_car", 0.0, -(half + 0.5), CAR, 0.0)]

    def setup(self) -> None:
        super().setup()
        self.door: StaticObstacle | None = None

    def tick(self, view: WorldView, ego_s: float) -> None:
        super().tick(view, ego_s)
        to_car = self.trigger_s - ego_s
        if self.door is None and 0 < to_car <= max(
            self.p["open_distance"], self.ego_speed(view) * self.p["open_time"]
        ):
            self.door = self._door()
            self.world.add_obstacle(self.door)

    def _door(self) -> StaticObstacle:
        """The driver's door, hinged at the car's front-left pillar, open 70 degrees into the lane."""
        car = next(o for o in self.world.obstacles if o.id.startswith(self.prefix))
        forward = np.array([np.cos(car.yaw), np.sin(car.yaw)])
        left = np.array([-forward[1], forward[0]])
        hinge = np.array([car.x, car.y]) + forward * 0.8 + left * car.width / 2
        opening = math.radians(70.0)
        length = 1.1
        # Closed, the door runs back from the hinge along the car's side; opening swings it outwards.
        direction = -math.cos(opening) * forward + math.sin(opening) * left
        centre = hinge + direction * length / 2
        door_yaw = float(np.arctan2(direction[1], direction[0]))
        return StaticObstacle(
            f"{self.prefix}.door", "door", float(centre[0]), float(centre[1]), door_yaw, length, 0.1, 1.2
        )


class _TwoWays:
    """Leaderboard 2.0's TwoWays variant of a lane-blocking type: only on a road with one lane each
    way, so passing means entering the oncoming lane against the oncoming stream (its wrong-direction
    test is off while it runs: datagen.rules)."""

    @classmethod
    def passable(cls, roadmap: RoadMap, lane: Lane) -> bool:
        return lane.left is None and reverse_road(roadmap, lane.road) is not None


class ParkedObstacleTwoWays(_TwoWays, ParkedObstacle):
    name = "ParkedObstacleTwoWays"
    summary = "a car parked in the ego's lane on a two-way road: pass it through the oncoming lane"


class AccidentTwoWays(_TwoWays, Accident):
    name = "AccidentTwoWays"
    summary = "an accident blocks the ego's lane on a two-way road: pass through a gap in oncoming traffic"


class ConstructionObstacleTwoWays(_TwoWays, ConstructionObstacle):
    name = "ConstructionObstacleTwoWays"
    summary = "a construction site closes the ego's lane on a two-way road: pass it against oncoming traffic"


class VehicleOpensDoorTwoWays(_TwoWays, VehicleOpensDoor):
    name = "VehicleOpensDoorTwoWays"
    summary = "a parked car opens its door on a two-way road: go around it into the oncoming lane"
