"""Junction scenarios: lights, unprotected turns, right of way, red-light runners, stop signs,
and turns that must find a gap in a stream with right of way."""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np

from datagen.scenarios.actors import IGNORE_RULES, TAKE_WAY
from datagen.scenarios.base import (
    Movement,
    Scenario,
    crossing_movements,
    junction_triggers,
)
from expert.geometry import cross2
from expert.roadgraph import approaches, turn_of
from expert.route import Command, JunctionPassage, Route, junction_passages
from expert.world import RoadMap, TrafficLight, WorldView

U_TURN_COS = -0.7  # a movement turning the heading by more than about 135 degrees turns round


def _passage(route: Route, roadmap: RoadMap, trigger_s: float) -> JunctionPassage:
    return min(junction_passages(route, roadmap), key=lambda p: abs(p.s_in - trigger_s))


def turns_at(roadmap: RoadMap, passage: JunctionPassage, turns: tuple[Command, ...]) -> bool:
    """Whether the ego turns through the passage as one of `turns`, and not round (a U-turn at the
    end of a road is a "left" or "right" to the route's commands; it is not the turn at a crossing
    these scenarios stage)."""
    entry, leave = roadmap.lanes[passage.entry_lane].centre, roadmap.lanes[passage.exit_lane].centre
    h_in, h_out = entry[-1] - entry[-2], leave[1] - leave[0]
    cos = float(h_in @ h_out) / max(float(np.hypot(*h_in) * np.hypot(*h_out)), 1e-9)
    return passage.command in turns and cos > U_TURN_COS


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

    def green_for(self, roads: list[str], yielding: tuple[Command, ...] = ()) -> dict[str, str]:
        """Green for the lanes of `roads`: permissive ("g", give way) for the turns in `yielding`,
        protected ("G") for the others."""
        letters = {}
        for link in self.light.links:
            if self.map.lanes[link.from_lane].road in roads:
                turn = turn_of(self.map, link.from_lane, link.to_lane)
                letters[link.from_lane] = "g" if turn in yielding else "G"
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
    summary = (
        "the light ahead turns yellow, then red, as the ego approaches to go straight"
        " (not an LB2 type: LB2's routes meet red lights along the way)"
    )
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


class OppositeVehicleTakingPriority(_LightScenario):
    name = "OppositeVehicleTakingPriority"
    summary = (
        "a crossing vehicle runs its red light into the junction the ego crosses on green"
        " (LB2's OppositeVehicleRunningRedLight)"
    )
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
                view, ego_s, self.movement, self.p["lead_time"], self.p["speed"], 1, 0.0, IGNORE_RULES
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
                    TAKE_WAY,  # they have right of way and take it: no braking for an ego that cuts in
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
    summary = (
        "an all-way or minor-road stop, with other vehicles arriving at the junction"
        " (not an LB2 type: LB2's routes meet stop signs along the way)"
    )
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


class PriorityAtJunction(_LightScenario):
    name = "PriorityAtJunction"
    summary = "the ego's light is held green, every other approach red, until it has crossed the junction"
    defaults = {"hold_from": 80.0}

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        return junction_triggers(route, roadmap, lambda p: p.entry_lane in roadmap.lane_signals)

    def setup(self) -> None:
        super().setup()
        self.holding = False

    def tick(self, view: WorldView, ego_s: float) -> None:
        # LB2 freezes the lights as the ego comes near (a support scenario: the ego keeps its speed
        # through the junction), not for the whole route: the other approaches queue only meanwhile.
        if not self.holding and self.passage.s_in - ego_s <= self.p["hold_from"]:
            _set_signals(self.sim, self.light, self.green_for([self.ego_road]))
            self.holding = True
        self.release_after_passage(ego_s)


STREAM_LIMIT_SHARE = 0.85  # a stream drives at most this share of its road's limit
SYNC_ROOM = 1.3  # the timed vehicle may go this much faster than the stream, to be on time
RELEASE_AFTER = 4.0  # seconds after its timing ends that the timed vehicle drives on its own


class _Stream(Scenario):
    """The ego turns where it must give way, and a stream of vehicles with right of way crosses or
    joins its path there, the first timed to reach the meeting point `lead_time` seconds before the
    ego, the others `headway` seconds apart (LB2's JunctionLeftTurn / JunctionRightTurn, whose
    ActorFlow the ego must find a gap in). The stream drives on regardless: it has the way."""

    turns: ClassVar[tuple[Command, ...]]  # the ego's movement
    side: ClassVar[str]  # where the stream comes from (`_approach_from`)
    vehicle_type: ClassVar[str] = "scn_car"
    defaults = {"count": 4, "speed": 9.0, "headway": 2.0, "lead_time": 0.2, "spawn_distance": 45.0}

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        return junction_triggers(
            route,
            roadmap,
            lambda p: (
                turns_at(roadmap, p, cls.turns)
                and cls.controlled(roadmap, p)
                and cls.stream(roadmap, route, p)
            ),
        )

    @classmethod
    def controlled(cls, roadmap: RoadMap, passage: JunctionPassage) -> bool:
        """An unsignalised junction where the ego's movement gives way, with no stop sign (at one,
        the ego stands for the sign as the stream passes: StopSign's case, not this one)."""
        junction = roadmap.junctions.get(passage.junction)
        return (
            junction is not None
            and junction.control == "priority"
            and roadmap.lanes[passage.via_lane].must_yield
            and passage.entry_lane not in roadmap.lane_stop_signs
        )

    @classmethod
    def stream(cls, roadmap: RoadMap, route: Route, passage: JunctionPassage) -> Movement | None:
        """The movement the stream takes: straight on from `side` with right of way, crossing or
        joining the ego's path."""
        source = _approach_from(roadmap, passage, cls.side)
        if source is None and cls.side != "any":
            return None
        return next(
            (
                m
                for m in crossing_movements(roadmap, route, passage)
                if source in (m.roads[0], None) and m.turn is Command.STRAIGHT and cls.has_way(m)
            ),
            None,
        )

    @classmethod
    def has_way(cls, movement: Movement) -> bool:
        return movement.priority

    def meet_time(self, view: WorldView, ego_s: float, s: float, floor_speed: float) -> float:
        return self.time_along(view, ego_s, s)  # the ego turns: it slows before it gets there

    def setup(self) -> None:
        self.clear_ego_entry()  # LB2's junction flows clear it: a car queued there holds the ego back
        self.passage = _passage(self.route, self.map, self.trigger_s)
        self.movement = self.stream(self.map, self.route, self.passage)
        self.world.close_road(self.movement.roads[0])  # LB2 removes the source entry's traffic
        self.spawned = False
        self.pending: set[str] = set()  # stream vehicles not inserted yet
        self.speed = 0.0
        self.timed: str | None = None  # the vehicle `sync_arrivals` times; its speed held after
        self.release_at = math.inf

    def tick(self, view: WorldView, ego_s: float) -> None:
        p = self.p
        if not self.spawned and self.passage.s_in - ego_s <= p["spawn_distance"]:
            # Below the road's limit, which SUMO holds it to: `sync_arrivals` needs room to catch up.
            self.speed = min(p["speed"], STREAM_LIMIT_SHARE * self.sim.lane.getMaxSpeed(self.movement.lane))
            self.clear_lane(self.movement.lane)
            ids = self.spawn_to_meet(
                view,
                ego_s,
                self.movement,
                p["lead_time"],
                self.speed,
                int(p["count"]),
                p["headway"],
                TAKE_WAY,
                type_id=self.vehicle_type,
            )
            for vid in ids:  # it keeps the lane it is timed along (SUMO would change to the other)
                self.sim.vehicle.setLaneChangeMode(vid, 0)
            self.pending |= set(ids)
            self.timed = ids[0] if ids else None
            self.spawned = True
        for vid in [v for v in self.pending if v in view.vehicles.ids]:
            v = self.sim.vehicle
            v.setSpeedMode(vid, TAKE_WAY)  # SUMO resets it at insertion
            v.setMaxSpeed(vid, self.speed * (SYNC_ROOM if vid == self.timed else 1.0))
            self.pending.discard(vid)
        self.sync_arrivals(view, ego_s)
        if self.timed and self.timed not in self.pending and not self.arrivals:
            if self.release_at == math.inf:
                self.release_at = view.time + RELEASE_AFTER
            elif view.time >= self.release_at and self.timed in view.vehicles.ids:
                # Through the meeting point: back to SUMO's driving, or the stream queues behind it.
                self.sim.vehicle.setSpeed(self.timed, -1)
                self.sim.vehicle.setMaxSpeed(self.timed, self.speed)
                self.timed = None


def _approach_from(roadmap: RoadMap, passage: JunctionPassage, side: str) -> str | None:
    """The approach road facing the ego ("opposite"), coming from its left ("left": heading
    across it, towards the ego's right) or from its right ("right"); None for "any"."""
    opposite, crossing = _approaches(roadmap, passage)
    if side == "any":
        return None
    if side == "opposite":
        return opposite
    roads = approaches(roadmap, passage.junction)
    heading = roads[roadmap.lanes[passage.entry_lane].road].heading
    sign = -1.0 if side == "left" else 1.0
    return next((r for r in crossing if sign * cross2(heading, roads[r].heading) > 0), None)


class NonSignalizedJunctionLeftTurn(_Stream):
    name = "NonSignalizedJunctionLeftTurn"
    summary = "left turn at an unsignalised junction across a stream of oncoming traffic with right of way"
    turns, side = (Command.LEFT,), "opposite"


class NonSignalizedJunctionRightTurn(_Stream):
    name = "NonSignalizedJunctionRightTurn"
    summary = "right turn at an unsignalised junction into a stream from the left with right of way"
    turns, side = (Command.RIGHT,), "left"


class _SignalisedStream(_Stream, _LightScenario):
    """A stream at a light the scenario sets (`letters`) until the ego has crossed."""

    @classmethod
    def controlled(cls, roadmap: RoadMap, passage: JunctionPassage) -> bool:
        return passage.entry_lane in roadmap.lane_signals

    @classmethod
    def has_way(cls, movement: Movement) -> bool:
        return True  # the light, not the junction's priorities, says who goes: see `letters`

    def letters(self) -> dict[str, str]:
        raise NotImplementedError

    def setup(self) -> None:
        _LightScenario.setup(self)
        _Stream.setup(self)
        _set_signals(self.sim, self.light, self.letters())

    def tick(self, view: WorldView, ego_s: float) -> None:
        _Stream.tick(self, view, ego_s)
        self.release_after_passage(ego_s)


class SignalizedJunctionLeftTurn(_SignalisedStream):
    """LB2's: the oncoming flow has its green as the ego has its own, permissive for the turn; the
    stream's first car is timed to meet an ego that turns without giving way."""

    name = "SignalizedJunctionLeftTurn"
    summary = "unprotected left turn on green across a stream of oncoming traffic"
    turns, side = (Command.LEFT,), "opposite"
    defaults = {"count": 4, "speed": 9.0, "headway": 3.0, "lead_time": 0.2, "spawn_distance": 60.0}

    def letters(self) -> dict[str, str]:
        return self.green_for([self.ego_road, self.movement.roads[0]], yielding=(Command.LEFT,))


class SignalizedJunctionRightTurn(_SignalisedStream):
    name = "SignalizedJunctionRightTurn"
    summary = "right turn on a permissive green into a stream from the left that has its own green"
    turns, side = (Command.RIGHT,), "left"

    def letters(self) -> dict[str, str]:
        every = (Command.LEFT, Command.STRAIGHT, Command.RIGHT)
        return self.green_for([self.ego_road], yielding=every) | self.green_for([self.movement.roads[0]])


class CrossingBicycleFlow(_SignalisedStream):
    name = "CrossingBicycleFlow"
    summary = "the ego turns on green across a stream of bicycles that ride on through their red"
    turns, side = (Command.LEFT, Command.RIGHT), "any"
    vehicle_type = "scn_bicycle"
    # LB2's flow: 10 m/s, 20-50 m apart (here 27 m); scn_bicycle rides at up to 10 m/s.
    defaults = {"count": 5, "speed": 6.0, "headway": 2.5, "lead_time": 0.0, "spawn_distance": 45.0}

    def letters(self) -> dict[str, str]:
        # LB2's bicycles ride a bike lane no light controls: here they ride on through their red.
        return self.green_for([self.ego_road])
