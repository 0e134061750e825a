"""Junction scenarios: lights, unprotected turns, right of way, red-light runners, stop signs."""

from __future__ import annotations

from datagen.scenarios.actors import IGNORE_RULES
from datagen.scenarios.base import (
    Movement,
    Scenario,
    crossing_movements,
    straight_on,
)
from expert.roadgraph import approaches, turn_of
from expert.route import Command, JunctionPassage, Route, junction_passages
from expert.world import RoadMap, TrafficLight, WorldView


def _passage(route: Route, roadmap: RoadMap, trigger_s: float) -> JunctionPassage:
    return min(junction_passages(route, roadmap), key=lambda p: abs(p.s_in - trigger_s))


def _approaches(roadmap: RoadMap, passage: JunctionPassage) -> tuple[str | None, list[str]]:
    """(the opposite approach road, the crossing approach roads) of the junction the ego enters."""
    ego_road = roadmap.lanes[passage.entry_lane].road
    roads = {road: a.heading for road, a in approaches(roadmap, passage.junction).items()}
    heading = roads.pop(ego_road)
    opposite, crossing = None, []
    for road, h in roads.items():
        dot = float(heading @ h)
        if dot < -0.8:
            opposite = road
        elif abs(dot) < 0.5:
            crossing.append(road)
    return opposite, sorted(crossing)


def _set_signals(sim, light: TrafficLight, letter_for_lane: dict[str, str]) -> None:
    """Force a light's state: each link gets the letter of its incoming lane, else red."""
    state = list("r" * len(sim.trafficlight.getRedYellowGreenState(light.id)))
    for link in light.links:
        state[link.index] = letter_for_lane.get(link.from_lane, "r")
    sim.trafficlight.setRedYellowGreenState(light.id, "".join(state))


class _LightScenario(Scenario):
    """Shared by the scenarios that take over the ego's traffic light for a while."""

    def setup(self) -> None:
        self.passage = _passage(self.route, self.map, self.trigger_s)
        light_id, _ = self.map.lane_signals[self.passage.entry_lane]
        self.light = self.map.traffic_lights[light_id]
        self.ego_road = self.map.lanes[self.passage.entry_lane].road
        self.opposite, self.crossing = _approaches(self.map, self.passage)
        self.released = False

    def green_for(self, roads: list[str], permissive_left: bool = False) -> dict[str, str]:
        letters = {}
        for link in self.light.links:
            if self.map.lanes[link.from_lane].road in roads:
                turn = turn_of(self.map, link.from_lane, link.to_lane)
                letters[link.from_lane] = "g" if permissive_left and turn is Command.LEFT else "G"
        return letters

    def give_back(self, green_for_ego: bool) -> None:
        """Hand the light back to its own program, at a phase that is green for the ego if asked
        (so the ego is not held for a whole cycle after the scenario's red)."""
        tl = self.sim.trafficlight
        tl.setProgram(self.light.id, "0")
        if green_for_ego:
            ego_links = [
                lk.index for lk in self.light.links if self.map.lanes[lk.from_lane].road == self.ego_road
            ]
            phases = tl.getAllProgramLogics(self.light.id)[0].phases
            for k, phase in enumerate(phases):
                if ego_links and all(phase.state[i] in "Gg" for i in ego_links):
                    tl.setPhase(self.light.id, k)
                    break

    def release_after_passage(self, ego_s: float) -> None:
        if not self.released and ego_s > self.passage.s_out + 5.0:
            self.give_back(green_for_ego=False)
            self.released = True


class SignalizedJunctionStraight(_LightScenario):
    name = "SignalizedJunctionStraight"
    summary = "the light ahead turns yellow, then red, as the ego approaches to go straight"
    defaults = {"yellow_time": 3.0, "red_time": 20.0, "min_distance": 20.0}

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        return [
            (p.s_in, p.s_in)
            for p in junction_passages(route, roadmap)
            if p.command is Command.STRAIGHT and p.entry_lane in roadmap.lane_signals
        ]

    def setup(self) -> None:
        super().setup()
        self.phase = "green"
        self.phase_since = 0.0
        _set_signals(self.sim, self.light, self.green_for([self.ego_road]))

    def tick(self, view: WorldView, ego_s: float) -> None:
        p = self.p
        to_line = self.passage.s_in - ego_s
        if self.phase == "green":
            # Turn yellow when the ego would reach the line just as the yellow ends.
            if to_line <= max(p["min_distance"], self.ego_speed(view) * (p["yellow_time"] + 0.5)):
                yellow = {lane: "y" for lane in self.green_for([self.ego_road])}
                _set_signals(self.sim, self.light, yellow)
                self.phase, self.phase_since = "yellow", view.time
        elif self.phase == "yellow" and view.time - self.phase_since >= p["yellow_time"]:
            _set_signals(self.sim, self.light, self.green_for(self.crossing))
            self.phase, self.phase_since = "red", view.time
        elif self.phase == "red" and view.time - self.phase_since >= p["red_time"]:
            self.give_back(green_for_ego=True)
            self.phase = "released"


class SignalizedJunctionLeftTurn(_LightScenario):
    name = "SignalizedJunctionLeftTurn"
    summary = "unprotected left turn on green across a stream of oncoming traffic"
    defaults = {"oncoming": 4, "speed": 9.0, "headway": 3.0, "lead_time": 1.5, "spawn_distance": 60.0}

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        out = []
        for p in junction_passages(route, roadmap):
            if p.command is Command.LEFT and p.entry_lane in roadmap.lane_signals:
                opposite, _ = _approaches(roadmap, p)
                if opposite and straight_on(roadmap, opposite):
                    out.append((p.s_in, p.s_in))
        return out

    def setup(self) -> None:
        super().setup()
        _set_signals(
            self.sim, self.light, self.green_for([self.ego_road, self.opposite], permissive_left=True)
        )
        self.spawned = False

    def tick(self, view: WorldView, ego_s: float) -> None:
        if not self.spawned and self.passage.s_in - ego_s <= self.p["spawn_distance"]:
            seconds = self.time_to(view, ego_s, self.passage.s_in) - self.p["lead_time"]
            self.spawn_towards(
                self.opposite, max(seconds, 0.5), self.p["speed"], int(self.p["oncoming"]), self.p["headway"]
            )
            self.spawned = True
        self.release_after_passage(ego_s)


class OppositeVehicleTakingPriority(_LightScenario):
    name = "OppositeVehicleTakingPriority"
    summary = "a crossing vehicle runs its red light into the junction the ego crosses on green"
    defaults = {"speed": 11.0, "spawn_distance": 55.0, "lead_time": 0.3}

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        return [
            (p.s_in, p.s_in)
            for p in junction_passages(route, roadmap)
            if p.command is Command.STRAIGHT
            and p.entry_lane in roadmap.lane_signals
            and _runner_movement(roadmap, route, p) is not None
        ]

    def setup(self) -> None:
        super().setup()
        _set_signals(self.sim, self.light, self.green_for([self.ego_road]))
        self.runner: str | None = None
        self.movement = _runner_movement(self.map, self.route, self.passage)
        self.world.close_road(self.movement.roads[0])  # no queue at its red to hold the runner back

    def tick(self, view: WorldView, ego_s: float) -> None:
        if self.runner is None and self.passage.s_in - ego_s <= self.p["spawn_distance"]:
            ids = self.spawn_to_meet(
                view, ego_s, self.movement, self.p["lead_time"], self.p["speed"], 1, 0.0, rules=False
            )
            self.runner = ids[0] if ids else ""
        elif self.runner and self.runner in view.vehicles.ids:
            # SUMO resets a vehicle's speed mode when it is inserted: keep it running the red.
            self.sim.vehicle.setSpeedMode(self.runner, IGNORE_RULES)
        self.sync_arrivals(view, ego_s)
        self.release_after_passage(ego_s)


def _runner_movement(roadmap: RoadMap, route: Route, passage: JunctionPassage) -> Movement | None:
    """The red-light runner's way: straight across the ego's path from a crossing road."""
    _, crossing = _approaches(roadmap, passage)
    return next(
        (
            m
            for m in crossing_movements(roadmap, route, passage)
            if m.roads[0] in crossing and m.turn is Command.STRAIGHT
        ),
        None,
    )


class NonSignalizedJunction(Scenario):
    name = "NonSignalizedJunction"
    summary = "crossing traffic with priority arrives at an unsignalised junction the ego must yield at"
    defaults = {"count": 2, "speed": 10.0, "headway": 2.5, "lead_time": 0.3, "spawn_distance": 60.0}

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        out = []
        for p in junction_passages(route, roadmap):
            junction = roadmap.junctions.get(p.junction)
            if junction and junction.control == "priority" and roadmap.lanes[p.via_lane].must_yield:
                if _priority_movements(roadmap, route, p):
                    out.append((p.s_in, p.s_in))
        return out

    def setup(self) -> None:
        self.passage = _passage(self.route, self.map, self.trigger_s)
        self.movements = _priority_movements(self.map, self.route, self.passage)
        self.spawned = False

    def tick(self, view: WorldView, ego_s: float) -> None:
        if not self.spawned and self.passage.s_in - ego_s <= self.p["spawn_distance"]:
            for movement in self.movements:
                self.spawn_to_meet(
                    view,
                    ego_s,
                    movement,
                    self.p["lead_time"],
                    self.p["speed"],
                    int(self.p["count"]),
                    self.p["headway"],
                    rules=False,  # they have right of way and take it: no braking for an ego that cuts in
                )
            self.spawned = True
        self.sync_arrivals(view, ego_s)


def _priority_movements(roadmap: RoadMap, route: Route, passage: JunctionPassage) -> list[Movement]:
    """One movement per approach that crosses the ego's path with right of way over it."""
    out, roads = [], set()
    for m in crossing_movements(roadmap, route, passage):
        if m.priority and m.roads[0] not in roads:
            out.append(m)
            roads.add(m.roads[0])
    return out


class StopSign(Scenario):
    name = "StopSign"
    summary = "an all-way or minor-road stop, with other vehicles arriving at the junction"
    defaults = {"count": 1, "speed": 8.0, "lead_time": 0.5, "spawn_distance": 50.0}

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        return [
            (p.s_in, p.s_in)
            for p in junction_passages(route, roadmap)
            if p.entry_lane in roadmap.lane_stop_signs
        ]

    def setup(self) -> None:
        self.passage = _passage(self.route, self.map, self.trigger_s)
        self.sign = self.map.lane_stop_signs[self.passage.entry_lane]
        opposite, crossing = _approaches(self.map, self.passage)
        self.others = (crossing + [opposite] if opposite else crossing)[:2]
        self.spawned = False

    def tick(self, view: WorldView, ego_s: float) -> None:
        if not self.spawned and self.passage.s_in - ego_s <= self.p["spawn_distance"]:
            seconds = self.time_to(view, ego_s, self.passage.s_in) - self.p["lead_time"]
            for road in self.others:
                self.spawn_towards(road, max(seconds, 0.5), self.p["speed"], int(self.p["count"]), 3.0)
            self.spawned = True
