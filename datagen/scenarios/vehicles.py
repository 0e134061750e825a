"""Scenarios about one other vehicle: a leader braking hard, a car cutting in, an emergency vehicle
closing in, merging onto a highway, and the ego leaving a parking spot."""

from __future__ import annotations

import numpy as np

from datagen.scenarios.actors import IGNORE_RULES, add_vehicle, block_lane, free_slot
from datagen.scenarios.base import (
    Scenario,
    stretch_intervals,
)
from expert.roadgraph import approaches, lane_position, pose_on_lane
from expert.route import Route, junction_passages
from expert.world import RoadMap, StaticObstacle, WorldView


def _route_roads(route: Route, roadmap: RoadMap, s: float) -> list[str]:
    """The roads of the route from the one at s onwards (junction lanes skipped)."""
    roads: list[str] = []
    for lane_id in route.lanes[route.index_at(s) :]:
        lane = roadmap.lanes[lane_id]
        if lane.junction is None and (not roads or roads[-1] != lane.road):
            roads.append(lane.road)
    return roads


def _actor_s(route: Route, view: WorldView, vid: str, hint: float) -> float | None:
    if vid not in view.vehicles.ids:
        return None
    return route.project(view.vehicles.xy[view.vehicles.index(vid)], hint=hint, window=60.0)[0]


class HardBrake(Scenario):
    name = "HardBrake"
    summary = "the vehicle the ego follows brakes hard to a stop, then drives on (LB2's HardBreakRoute)"
    worlds = ("town", "highway")
    defaults = {"gap": 30.0, "cruise": 9.0, "decel": 7.0, "hold": 3.0}

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        return stretch_intervals(route, roadmap, 40.0, 10.0)

    def setup(self) -> None:
        s = self.p["gap"]
        while (
            self.map.lanes[self.route.lane_at(s)].junction is not None
        ):  # start on a road, not in a junction
            s += 1.0
        lane = self.map.lanes[self.route.lane_at(s)]
        front = lane_position(self.map, lane.id, self.route.point_at(s))
        self.lead = f"{self.prefix}.lead"
        add_vehicle(self.world, self.lead, _route_roads(self.route, self.map, s), lane.index, front, 0.0)
        self.sim.vehicle.setMaxSpeed(self.lead, self.p["cruise"])
        self.state, self.lead_s, self.since = "cruise", s, 0.0

    def tick(self, view: WorldView, ego_s: float) -> None:
        s = _actor_s(self.route, view, self.lead, self.lead_s)
        if s is None:
            return
        self.lead_s = s
        v = self.sim.vehicle
        if self.state == "cruise" and s >= self.trigger_s:
            speed = v.getSpeed(self.lead)
            v.setDecel(self.lead, self.p["decel"])
            v.setEmergencyDecel(self.lead, max(9.0, self.p["decel"]))
            v.slowDown(self.lead, 0.0, max(speed / self.p["decel"], 0.1))
            self.state, self.since = "braking", view.time
        elif self.state == "braking" and v.getSpeed(self.lead) < 0.05:
            v.setSpeed(self.lead, 0.0)
            self.state, self.since = "stopped", view.time
        elif self.state == "stopped" and view.time - self.since >= self.p["hold"]:
            v.setSpeed(self.lead, -1)  # back to SUMO's own driving
            v.setDecel(self.lead, 4.5)
            self.state = "done"


class ParkingExit(Scenario):
    name = "ParkingExit"
    summary = "the ego starts parked at the kerb between two cars and joins the traffic in the next lane"
    pre_distance = (0.0, 0.0)  # the trigger is the start
    post_distance = (150.0, 300.0)
    defaults = {"front_gap": 4.0, "rear_gap": 2.5}

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        # By the kerb, with a lane to join; the trigger is where the route starts.
        return stretch_intervals(
            route, roadmap, 0.0, 60.0, lambda ln: ln.right is None and ln.left is not None
        )

    def setup(self) -> None:
        ego = self.world.ego
        lane_id = self.route.lane_at(0.0)
        here = lane_position(self.map, lane_id, (ego.x, ego.y))
        half_ego = ego.params.length / 2
        car = (4.6, 1.9, 1.5)
        for k, centre in enumerate(
            [
                here + half_ego + self.p["front_gap"] + car[0] / 2,
                here - half_ego - self.p["rear_gap"] - car[0] / 2,
            ]
        ):
            x, y, yaw = pose_on_lane(self.map, lane_id, centre)
            self.world.add_obstacle(StaticObstacle(f"{self.prefix}.parked{k}", "parked_car", x, y, yaw, *car))
            block_lane(self.world, lane_id, centre - car[0] / 2, centre + car[0] / 2, f"{self.prefix}.{k}")


class YieldToEmergencyVehicle(Scenario):
    name = "YieldToEmergencyVehicle"
    summary = "an emergency vehicle with lights on closes in from behind; the ego must move aside"
    worlds = ("town", "highway")
    defaults = {"behind": 60.0, "extra_speed": 8.0}
    post_distance = (100.0, 160.0)

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        return stretch_intervals(
            route, roadmap, 30.0, 90.0, lambda ln: ln.left is not None or ln.right is not None
        )

    def setup(self) -> None:
        self.ev: str | None = None

    def tick(self, view: WorldView, ego_s: float) -> None:
        if self.ev is not None or ego_s < self.trigger_s:
            return
        lane_id = self.route.lane_at(ego_s)
        lane = self.map.lanes[lane_id]
        here = lane_position(self.map, lane_id, (view.ego.x, view.ego.y))
        front = max(1.0, here - self.p["behind"])
        speed = view.ego.speed + self.p["extra_speed"]
        self.ev = f"{self.prefix}.ev"
        add_vehicle(
            self.world,
            self.ev,
            _route_roads(self.route, self.map, ego_s),
            lane.index,
            front,
            speed,
            type_id="scn_emergency",
        )
        v = self.sim.vehicle
        v.setSpeedMode(self.ev, IGNORE_RULES)
        v.setMaxSpeed(self.ev, speed + 2.0)
        v.setSpeed(self.ev, speed)
        v.setSignals(self.ev, 0b1 << 11)  # the emergency blue light bit


def onramp_merges(route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
    """Where the route enters a junction from an on-ramp (the merge onto the highway)."""
    return [
        (p.s_in, p.s_in)
        for p in junction_passages(route, roadmap)
        if roadmap.lanes[p.entry_lane].road.startswith("onramp")
    ]


class HighwayMerge(Scenario):
    name = "HighwayMerge"
    summary = "the ego enters a highway from the on-ramp into background traffic (LB2's flow: EnterActorFlow)"
    worlds = ("highway",)
    pre_distance = (120.0, 220.0)
    defaults = {"count": 4, "speed": 22.0, "headway": 2.0, "lead_time": 1.0, "spawn_time": 9.0}

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        return onramp_merges(route, roadmap)

    def setup(self) -> None:
        passage = min(junction_passages(self.route, self.map), key=lambda p: abs(p.s_in - self.trigger_s))
        ramp = self.map.lanes[passage.entry_lane].road
        self.mainline = [r for r in approaches(self.map, passage.junction) if r != ramp]
        self.merge_s = passage.s_in
        self.spawned = False

    def tick(self, view: WorldView, ego_s: float) -> None:
        if not self.spawned and self.time_to(view, ego_s, self.merge_s) <= self.p["spawn_time"]:
            seconds = self.time_to(view, ego_s, self.merge_s) - self.p["lead_time"]
            for road in self.mainline:
                self.spawn_towards(
                    road, max(seconds, 0.5), self.p["speed"], int(self.p["count"]), self.p["headway"]
                )
            self.spawned = True


class HighwayCutIn(Scenario):
    name = "HighwayCutIn"
    summary = "a faster vehicle in the next lane overtakes and cuts in close ahead of the ego"
    worlds = ("highway",)
    defaults = {"behind": 12.0, "extra_speed": 5.0, "cut_gap": 7.0, "spawn_before": 60.0}

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        return stretch_intervals(
            route, roadmap, 60.0, 60.0, lambda ln: ln.left is not None and ln.road.startswith("main")
        )

    def setup(self) -> None:
        self.car: str | None = None
        self.cut = False
        self.attempts = 0

    def tick(self, view: WorldView, ego_s: float) -> None:
        v = self.sim.vehicle
        if self.car is not None and self.car not in view.vehicles.ids and not self.cut:
            # SUMO found no room where it was asked to insert the car; it would enter later, far
            # behind the ego. Withdraw it and try again beside the ego's new position. A car that
            # is gone already (driven off the end of its roads past an ego that crawls, or dropped
            # by SUMO) is not SUMO's to remove any more: try again all the same.
            if self.car in (*v.getIDList(), *self.sim.simulation.getPendingVehicles()):
                v.remove(self.car)
            self.car = None
        if self.car is None and ego_s >= self.trigger_s - self.p["spawn_before"] and self.attempts < 40:
            lane = self.map.lanes[self.route.lane_at(ego_s)]
            if lane.left is None:
                return
            here = lane_position(self.map, lane.left, (view.ego.x, view.ego.y))
            speed = view.ego.speed + self.p["extra_speed"]
            fronts = [here - self.p["behind"] - d for d in range(-6, 40, 3)]
            front = free_slot(self.world, lane.left, fronts, 4.6, speed)
            if front is None:  # the next lane is busy here: look again next tick
                return
            self.attempts += 1
            self.car = f"{self.prefix}.cutter{self.attempts}"
            add_vehicle(
                self.world,
                self.car,
                _route_roads(self.route, self.map, ego_s),
                self.map.lanes[lane.left].index,
                front,
                None,
            )
            v.setLaneChangeMode(self.car, 0)
            v.setSpeed(self.car, speed)
            self.ego_lane_index = lane.index
        elif self.car is not None and not self.cut and self.car in view.vehicles.ids:
            i = view.vehicles.index(self.car)
            heading = np.array([np.cos(view.ego.yaw), np.sin(view.ego.yaw)])
            rear = view.vehicles.xy[i] - heading * view.vehicles.length[i] / 2
            ego_front = np.array([view.ego.x, view.ego.y]) + heading * view.ego.length / 2
            if (rear - ego_front) @ heading >= self.p["cut_gap"]:
                v.changeLane(self.car, self.ego_lane_index, 3.0)
                v.slowDown(self.car, max(view.ego.speed - 1.0, 5.0), 4.0)
                self.cut = True
