"""Scenarios staged from cars standing beside the ego's lane: one pulls out in front of the ego, from
a parking spot at the kerb (ParkingCutIn) or from a queue stopped in the next lane (StaticCutIn);
or a walker steps out from in front of a car parked at the kerb (ParkingCrossingPedestrian).

The standing cars are static obstacles (the expert and the camera see them; a hidden blocker under
those in a lane keeps SUMO's traffic out); the one that pulls out becomes a SUMO vehicle at that
moment and sweeps into the lane along a scripted path (actors.ScriptedVehicle), then drives on.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from datagen.scenarios.actors import ScriptedVehicle, block_lane
from datagen.scenarios.base import Scenario, stretch_intervals
from datagen.scenarios.vehicles import _route_roads
from datagen.scenarios.walkers import DynamicObjectCrossing
from datagen.worlds.sumo import HIDDEN_PREFIX
from expert.roadgraph import lane_position
from expert.route import Route
from expert.world import Lane, LaneKind, RoadMap, StaticObstacle, WorldView

CAR = (4.6, 1.9, 1.5)
KERB_GAP = 0.05  # metres between the ego's lane edge and a car parked at the kerb


class _PullsOut(Scenario):
    """A row of cars standing beside the ego's lane; the one at the trigger pulls out into the lane
    when the ego is `reaction_time` seconds, or `min_trigger` metres, from it (CARLA's
    InTimeToArrivalToLocation or InTriggerDistanceToLocation on the point beside it), sweeping in
    over `change_time` seconds as it speeds up at `accel`, then drives on at up to `speed`."""

    defaults: ClassVar[dict[str, float]] = {"accel": 1.5, "change_time": 3.5, "speed": 8.0}
    in_lane: ClassVar[bool]  # the row stands in a lane SUMO's traffic uses (else at the kerb)

    def row(self, lane: Lane) -> tuple[float, list[float]]:
        """Where the cars stand: metres left of the ego's lane centre, and each one's metres along
        the route from the trigger (0: the one that pulls out)."""
        raise NotImplementedError

    def setup(self) -> None:
        s = self.trigger_s
        lane = self.map.lanes[self.route.lane_at(s)]
        lateral, along = self.row(lane)
        yaw = self.route.heading_at(s)
        left = np.array([-np.sin(yaw), np.cos(yaw)])
        self.cutter: StaticObstacle | None = None
        self.side_lane = lane.right if self.in_lane else None
        for k, a in enumerate(along):
            x, y = self.route.point_at(s + a) + left * lateral
            car = StaticObstacle(f"{self.prefix}.car{k}", "parked_car", float(x), float(y), yaw, *CAR)
            self.world.add_obstacle(car)
            if a == 0.0:
                self.cutter = car
            if self.side_lane is not None:
                centre = lane_position(self.map, self.side_lane, (x, y))
                block_lane(
                    self.world, self.side_lane, centre - CAR[0] / 2, centre + CAR[0] / 2, self._block(k)
                )
        self.cutter_k = along.index(0.0)
        self.lane, self.lateral = lane, lateral
        self.car: ScriptedVehicle | None = None

    def _block(self, k: int) -> str:
        return f"{self.prefix}.{k}"

    def tick(self, view: WorldView, ego_s: float) -> None:
        if self.car is not None:
            self.car.step(view.dt)
            return
        front = ego_s + view.ego.length / 2
        if 0.0 < self.trigger_s - front and (
            self.time_to(view, front, self.trigger_s, floor_speed=0.5) <= self.p["reaction_time"]
            or self.trigger_s - front <= self.p["min_trigger"]
        ):
            self._pull_out()

    def _pull_out(self) -> None:
        """Swap the standing car for a SUMO vehicle that sweeps into the ego's lane."""
        self.world.obstacles.remove(self.cutter)
        if self.side_lane is not None:
            self.sim.vehicle.remove(f"{HIDDEN_PREFIX}{self._block(self.cutter_k)}")
        t, accel, speed = self.p["change_time"], self.p["accel"], self.p["speed"]
        sweep = speed * t - speed**2 / (2 * accel) if accel * t > speed else 0.5 * accel * t**2
        along = np.linspace(0.0, sweep, 24)
        u = along / sweep
        offset = self.lateral * (1.0 - u * u * (3 - 2 * u))  # smoothstep from the row to the lane centre
        yaw = np.array([self.route.heading_at(self.trigger_s + a) for a in along])
        left = np.stack([-np.sin(yaw), np.cos(yaw)], axis=1)
        path = np.array([self.route.point_at(self.trigger_s + a) for a in along]) + left * offset[:, None]
        self.car = ScriptedVehicle(
            self.world,
            f"{self.prefix}.cutter",
            _route_roads(self.route, self.map, self.trigger_s),
            self.lane.index,
            path,
            min(speed, self.lane.speed_limit),
            accel,
        )


class ParkingCutIn(_PullsOut):
    name = "ParkingCutIn"
    summary = "a car parked at the kerb pulls out into the ego's lane just ahead of it"
    defaults = {**_PullsOut.defaults, "reaction_time": 2.35, "min_trigger": 10.0, "blocker_gap": 7.0}
    in_lane = False

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        return stretch_intervals(route, roadmap, 40.0, 25.0, lambda ln: ln.right is None)

    def row(self, lane: Lane) -> tuple[float, list[float]]:
        # CARLA's blocker stands 7 m before the car that cuts in (28 and 35 m past its trigger).
        return -(lane.width / 2 + KERB_GAP + CAR[1] / 2), [-self.p["blocker_gap"], 0.0]


class StaticCutIn(_PullsOut):
    name = "StaticCutIn"
    summary = "a car in a queue stopped in the next lane cuts into the ego's lane just ahead of it"
    defaults = {**_PullsOut.defaults, "reaction_time": 2.7, "min_trigger": 15.0, "speed": 10.0, "gap": 11.0}
    in_lane = True
    back, ahead = 2, 3  # CARLA's queue: two cars behind the one that cuts in, three in front

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        def queue_beside(lane) -> bool:
            right = roadmap.lanes.get(lane.right) if lane.right is not None else None
            return right is not None and right.kind is LaneKind.DRIVING

        return stretch_intervals(route, roadmap, 45.0, 45.0, queue_beside)

    def row(self, lane: Lane) -> tuple[float, list[float]]:
        right = self.map.lanes[lane.right]
        gap = self.p["gap"]
        return -(lane.width + right.width) / 2, [gap * k for k in range(-self.back, self.ahead + 1)]


class ParkingCrossingPedestrian(DynamicObjectCrossing):
    name = "ParkingCrossingPedestrian"
    summary = "a walker crosses the ego's lane from just in front of a car parked at the kerb"
    # CARLA's: the walker 0.5 m past the car's front at 2 m/s, going when the ego is 2.15 s away
    # (margin: that less its walk to the lane, on our lanes' 3.2 m).
    defaults = {"speed": 2.0, "margin": 0.7, "car_gap": 0.5}
    car_lateral = KERB_GAP + CAR[1] / 2
