"""Scenarios at and just after a turn: the exit blocked by a stopped car, a cyclist or a walker
crossing the road the ego turns into."""

from __future__ import annotations

import numpy as np

from datagen.scenarios.actors import ScriptedRider, ScriptedWalker, add_vehicle
from datagen.scenarios.base import Scenario, junction_triggers, through
from datagen.scenarios.junctions import _passage, turns_at
from datagen.scenarios.walkers import _route_frame
from expert.roadgraph import lane_position, reverse_road
from expert.route import Command, JunctionPassage, Route
from expert.world import LaneKind, RoadMap, WorldView

TURNS = (Command.LEFT, Command.RIGHT)


def _on_exit_road(route: Route, roadmap: RoadMap, p: JunctionPassage, s0: float, s1: float) -> bool:
    """Whether route arc lengths s0..s1 past the passage all lie on its exit road (no junction)."""
    road = roadmap.lanes[p.exit_lane].road
    return s1 <= route.length and all(
        roadmap.lanes[route.lane_at(s)].road == road for s in np.arange(p.s_out + s0, p.s_out + s1, 1.0)
    )


class BlockedIntersection(Scenario):
    name = "BlockedIntersection"
    summary = "a car stands just past the junction where the ego turns, blocking its exit for a while"
    defaults = {"blocker_distance": 5.0, "trigger_distance": 13.0, "stop_time": 10.0}

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        reach = cls.defaults["blocker_distance"] * 1.1 + 8.0  # the jittered blocker, its length, a margin
        return junction_triggers(
            route,
            roadmap,
            lambda p: turns_at(roadmap, p, TURNS) and _on_exit_road(route, roadmap, p, 0.5, reach),
        )

    def setup(self) -> None:
        self.passage = _passage(self.route, self.map, self.trigger_s)
        self.blocker_s = self.passage.s_out + self.p["blocker_distance"]  # its rear, on the route
        lane = self.map.lanes[self.route.lane_at(self.blocker_s)]
        rear = lane_position(self.map, lane.id, self.route.point_at(self.blocker_s))
        self.blocker = f"{self.prefix}.blocker"
        add_vehicle(self.world, self.blocker, through(self.map, lane.road), lane.index, rear + 4.6, 0.0)
        self.sim.vehicle.setSpeed(self.blocker, 0.0)
        self.state, self.since = "blocking", 0.0

    def tick(self, view: WorldView, ego_s: float) -> None:
        # LB2: once the ego is within trigger_distance of it, the blocker stays stop_time more
        # seconds, then goes (LB2 removes it; here it drives off).
        ego_front = ego_s + (view.ego.length / 2 if view.ego else 0.0)
        if self.state == "blocking" and self.blocker_s - ego_front <= self.p["trigger_distance"]:
            self.state, self.since = "waiting", view.time
        elif self.state == "waiting" and view.time - self.since >= self.p["stop_time"]:
            self.sim.vehicle.setSpeed(self.blocker, -1)
            self.state = "gone"


def _kerb_lane(roadmap: RoadMap, lane_id: str) -> bool:
    """A lane at the right kerb of a road with a sidewalk (where a walker or cyclist waits)."""
    lane = roadmap.lanes[lane_id]
    return lane.right is None and any(
        ln.road == lane.road and ln.kind is LaneKind.SIDEWALK for ln in roadmap.lanes.values()
    )


def _width_left(roadmap: RoadMap, lane_id: str) -> float:
    """Metres of carriageway left of a lane's centre: the rest of it, its other lanes, the road
    the other way."""
    lane = roadmap.lanes[lane_id]
    width = lane.width / 2
    while lane.left is not None and lane.left in roadmap.lanes:
        lane = roadmap.lanes[lane.left]
        width += lane.width
    back = reverse_road(roadmap, lane.road)
    if back is not None:
        width += sum(
            ln.width for ln in roadmap.lanes.values() if ln.road == back and ln.kind is LaneKind.DRIVING
        )
    return width


class _CrossingAfterTurn(Scenario):
    """Someone waits at the right kerb of the road the ego turns into, `distance` metres past the
    junction, and crosses the road as the ego comes: timed to reach the ego's lane centre `margin`
    seconds before the ego would (LB2's VehicleTurningRoute: the adversary sets off as the ego
    comes within its reaction time of the crossing point). Across, it leaves the world, as LB2's
    does: where the far kerb is not known (a divided road) it would stand in a lane."""

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        d = cls.defaults["distance"]

        def fits(p: JunctionPassage) -> bool:
            return (
                turns_at(roadmap, p, TURNS)
                and _on_exit_road(route, roadmap, p, 0.5, d * 1.1 + 8.0)
                and _kerb_lane(roadmap, route.lane_at(p.s_out + d))
            )

        return junction_triggers(route, roadmap, fits)

    def setup(self) -> None:
        passage = _passage(self.route, self.map, self.trigger_s)
        self.cross_s = passage.s_out + self.p["distance"]
        lane_id = self.route.lane_at(self.cross_s)
        half = self.map.lanes[lane_id].width / 2
        point, _, left = _route_frame(self.route, self.cross_s)
        start = point - left * (half + 1.5)
        end = point + left * (_width_left(self.map, lane_id) + 1.5)
        self.to_route = half + 1.5
        self.actor = self.make(lane_id, point, np.array([start, end]), self.p["speed"])

    def make(self, lane_id: str, point: np.ndarray, path: np.ndarray, speed: float):
        """The actor that will cross along `path`; `point`: where it crosses the route, on `lane_id`."""
        raise NotImplementedError

    def tick(self, view: WorldView, ego_s: float) -> None:
        if self.actor is None:
            return
        if not self.actor.started and (
            self.time_to(view, ego_s, self.cross_s) <= self.to_route / self.p["speed"] + self.p["margin"]
        ):
            self.actor.start()
        if self.actor.done:
            self.actor.remove()
            self.actor = None
            return
        self.actor.step(view.dt)


class VehicleTurningRoute(_CrossingAfterTurn):
    name = "VehicleTurningRoute"
    summary = "a cyclist crosses the road the ego turns into, just past the junction"
    defaults = {"distance": 11.0, "speed": 1.8, "margin": 0.6}

    def make(self, lane_id: str, point: np.ndarray, path: np.ndarray, speed: float) -> ScriptedRider:
        at = lane_position(self.map, lane_id, point)
        return ScriptedRider(self.world, f"{self.prefix}.bike", self.map.lanes[lane_id], at, path, speed)


class VehicleTurningRoutePedestrian(_CrossingAfterTurn):
    name = "VehicleTurningRoutePedestrian"
    summary = "a walker crosses the road the ego turns into, just past the junction"
    defaults = {"distance": 11.0, "speed": 1.8, "margin": 0.6}

    def make(self, lane_id: str, point: np.ndarray, path: np.ndarray, speed: float) -> ScriptedWalker:
        return ScriptedWalker(self.world, f"{self.prefix}.w0", path, speed)
