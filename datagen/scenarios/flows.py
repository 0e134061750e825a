"""Scenarios about streams of traffic (Leaderboard 2.0's actor-flow family): entering a highway into
a flow, merging into slow traffic, leaving it across a flow, turning left off an interurban road
across an oncoming flow, and turning left onto one across the near flow into the far one.

A flow is CARLA's ActorFlow: vehicles inserted into SUMO at the start of a source lane one after
another, each once the last has moved a drawn 20-50 m (jittered) from the source, driven by SUMO at
the flow's speed along a fixed way, for as long as the scenario runs. The lane starts full
(`initial_actors`), so the stream is there as the ego arrives; background traffic is kept off the
source road, as the leaderboard's scenarios clear their source lanes. As the leaderboard's flows
(constant velocity, ignoring vehicles, lights and signs), a flow vehicle holds its speed and brakes
for nobody, the ego included, until it reaches the flow's last road (its sink), where SUMO drives it
again: the ego must find a gap, the flow makes none.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field

from datagen.scenarios.actors import add_vehicle
from datagen.scenarios.base import Movement, Scenario, crossing_movements, junction_triggers, straight_on
from datagen.scenarios.junctions import _approach_from, _passage, turns_at
from datagen.scenarios.vehicles import onramp_merges
from datagen.worlds.traffic import BACKGROUND_PREFIX
from expert.roadgraph import approaches, lane_changes, next_roads
from expert.route import Command, JunctionPassage, Route, junction_passages
from expert.world import RoadMap, WorldView

START_M = 3.0  # front bumper of a new flow vehicle this far into its source lane
FILL_BEFORE_END_M = 40.0  # the initial vehicles stop this far before the source lane's end
BLIND = 0b00110  # SUMO speed mode: max accel and decel only (no safe speed, right of way or lights)
DEFAULT_SPEED_MODE = 0b11111


@dataclass
class ActorFlow:
    """A stream of vehicles along `roads`, entering lane `lane_index` of the first at `speed`,
    spaced by a gap drawn from `gap` (metres, front to front) each time."""

    scenario: Scenario
    name: str
    roads: list[str]
    lane_index: int
    speed: float
    gap: tuple[float, float]
    ids: list[str] = field(default_factory=list)
    blind: list[str] = field(default_factory=list)  # those still driving blind, before the sink
    next_gap: float = 0.0

    def __post_init__(self) -> None:
        self.rng = random.Random(f"{self.scenario.rng.random()}-{self.name}")
        self.lane = self.scenario.map.lanes[f"{self.roads[0]}_{self.lane_index}"]
        self.speed = min(self.speed, self.lane.speed_limit)
        self.scenario.world.close_road(self.roads[0])
        self.next_gap = self.rng.uniform(*self.gap)

    def fill(self) -> None:
        """Clear the source lane of background traffic and fill it with the flow (`initial_actors`)."""
        sim = self.scenario.sim
        for vid in sim.lane.getLastStepVehicleIDs(self.lane.id):
            if vid.startswith(BACKGROUND_PREFIX):
                sim.vehicle.remove(vid)
        front = self.lane.length - FILL_BEFORE_END_M
        while front >= START_M:
            self._insert(front)
            front -= self.rng.uniform(*self.gap)

    def step(self, view: WorldView) -> None:
        """Keep the flow blind until its sink; insert the next vehicle once the last is `next_gap`
        from the source (or gone from it)."""
        sim = self.scenario.sim.vehicle
        for vid in list(self.blind):
            if vid not in view.vehicles.ids:
                if vid not in sim.getIDList():  # arrived
                    self.blind.remove(vid)
                continue
            if sim.getRoadID(vid) == self.roads[-1]:
                sim.setSpeedMode(vid, DEFAULT_SPEED_MODE)
                sim.setSpeed(vid, -1)
                self.blind.remove(vid)
            else:  # SUMO resets the speed mode of a vehicle as it is inserted
                sim.setSpeedMode(vid, BLIND)
        if self.ids:
            last = self.ids[-1]
            seen = last in view.vehicles.ids
            if not seen and last in self.scenario.sim.simulation.getPendingVehicles():
                return  # SUMO has not found room to insert it yet: one waits, not a queue of them
            if (seen or last in sim.getIDList()) and sim.getRoadID(last) == self.roads[0]:  # not arrived
                if sim.getLanePosition(last) - START_M < self.next_gap:
                    return
        self._insert(START_M)
        self.next_gap = self.rng.uniform(*self.gap)

    def _insert(self, front: float) -> None:
        vid = f"{self.scenario.prefix}.{self.name}.{len(self.ids)}"
        add_vehicle(self.scenario.world, vid, self.roads, self.lane_index, front, self.speed)
        sim = self.scenario.sim.vehicle
        sim.setLaneChangeMode(vid, 0)  # a flow keeps to its lane
        sim.setSpeedMode(vid, BLIND)
        sim.setSpeed(vid, self.speed)
        self.ids.append(vid)
        self.blind.append(vid)


class _FlowScenario(Scenario):
    """Flows that run from setup until the ego is `end_after` metres past the trigger."""

    end_after = 40.0

    def flows(self) -> list[ActorFlow]:
        raise NotImplementedError

    def setup(self) -> None:
        self.clear_ego_entry()
        self.actor_flows = self.flows()
        for flow in self.actor_flows:
            flow.fill()

    def clear_ego_entry(self) -> None:
        """No background traffic on the ego's way to the trigger, nor more onto its last road
        there (the leaderboard's flow scenarios clear the ego's entry: a background car that
        cannot find a gap in a flow would otherwise stand in front of the ego)."""
        sim = self.sim
        last = self.route.index_at(self.trigger_s)
        lanes = {lane for lane in self.route.lanes[: last + 1] if self.map.lanes[lane].junction is None}
        for lane in lanes:
            for vid in sim.lane.getLastStepVehicleIDs(lane):
                if vid.startswith(BACKGROUND_PREFIX):
                    sim.vehicle.remove(vid)
        self.world.close_road(self.map.lanes[self.route.lanes[last]].road)

    def tick(self, view: WorldView, ego_s: float) -> None:
        if ego_s > self.trigger_s + self.end_after:
            return
        for flow in self.actor_flows:
            flow.step(view)

    def gap(self) -> tuple[float, float]:
        return (self.p["min_gap"], self.p["max_gap"])

    def movement_flow(self, name: str, m: Movement) -> ActorFlow:
        """A flow along a movement through a junction, from its road's lane of that movement."""
        lane = self.map.lanes[m.lane]
        speed = self.p["speed_factor"] * lane.speed_limit
        return ActorFlow(self, name, list(m.roads), lane.index, speed, self.gap())

    def lane_flows(self, roads: list[str], lane_indices) -> list[ActorFlow]:
        """Flows along `roads` on the given lanes of the first, at `speed_factor` of its limit."""
        limit = self.map.lanes[f"{roads[0]}_{lane_indices[0]}"].speed_limit
        speed = self.p["speed_factor"] * limit
        return [ActorFlow(self, f"flow{i}", roads, i, speed, self.gap()) for i in lane_indices]


# Highway: the on-ramp and the off-ramp ------------------------------------------------------------


def _ramp_merge(route: Route, roadmap: RoadMap, trigger_s: float) -> tuple[JunctionPassage, list[str]]:
    """The passage from the on-ramp nearest the trigger and the mainline road (then its
    continuation past the merge) that the on-ramp joins."""
    passage = _passage(route, roadmap, trigger_s)
    ramp = roadmap.lanes[passage.entry_lane].road
    mainline = next(r for r in approaches(roadmap, passage.junction) if r != ramp)
    return passage, _onwards(roadmap, mainline)


def _onwards(roadmap: RoadMap, road: str, count: int = 3) -> list[str]:
    """`road` and up to `count - 1` roads straight on after it: a flow drives well past the place
    it is for, rather than ending (vanishing) there."""
    roads = [road]
    while len(roads) < count and (ahead := straight_on(roadmap, roads[-1])) is not None:
        roads.append(ahead[1])
    return roads


class EnterActorFlow(_FlowScenario):
    name = "EnterActorFlow"
    summary = "the ego joins a highway from the on-ramp into a continuous flow on every lane"
    worlds = ("highway",)
    pre_distance = (120.0, 220.0)
    # Leaderboard 2.0's training routes run this flow at 15-20 m/s, 15-70 m apart; here 55 % of the
    # limit, below the expert's cruise (72 %, at most 20 m/s): a flow brakes for nobody, so a car
    # that merges must be able to end up at its speed.
    defaults = {"speed_factor": 0.55, "min_gap": 20.0, "max_gap": 60.0}

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        return onramp_merges(route, roadmap)

    def flows(self) -> list[ActorFlow]:
        _, roads = _ramp_merge(self.route, self.map, self.trigger_s)
        lanes = [ln.index for ln in self.map.lanes.values() if ln.road == roads[0]]
        return self.lane_flows(roads, sorted(lanes))


class MergerIntoSlowTraffic(EnterActorFlow):
    name = "MergerIntoSlowTraffic"
    summary = "the ego joins a highway from the on-ramp into a slow, dense flow in the lane it merges into"
    # LB2's training routes: 10-12 m/s, 10-40 m apart; here 30 % of the limit (7-9 m/s), 14-26 m.
    defaults = {"speed_factor": 0.3, "min_gap": 14.0, "max_gap": 26.0}

    def flows(self) -> list[ActorFlow]:
        _, roads = _ramp_merge(self.route, self.map, self.trigger_s)
        return self.lane_flows(roads, [0])


def _exit_changes(route: Route, roadmap: RoadMap) -> list[tuple[float, list[str]]]:
    """(where it starts, the flow's roads) of each route lane change onto a lane that leaves for an
    off-ramp, made from a lane at least two over, so that it crosses the through lane beside the
    exit lane. The flow runs along that lane from the road before the change's (on the route) and on
    along the highway past the off-ramp; a change with no such roads is left out."""
    out = []
    exits = {p.entry_lane for p in junction_passages(route, roadmap) if p.exit_lane.startswith("offramp")}
    for change in lane_changes(route, roadmap):
        i = route.index_at(change.start)
        if i == 0:  # under way where the route starts: no road before it for the flow
            continue
        lane_from = roadmap.lanes[route.lanes[i - 1]]
        lane_to = roadmap.lanes[route.lanes[route.index_at(change.end)]]
        if change.side > 0 or lane_to.id not in exits or lane_from.index - lane_to.index < 2:
            continue
        before = [roadmap.lanes[ln].road for ln in route.lanes[:i] if roadmap.lanes[ln].junction is None]
        upstream = [r for r in before if r != lane_from.road]
        onward = sorted(r for r in next_roads(roadmap, lane_from.road) if not r.startswith("offramp"))
        if upstream and onward:
            out.append((change.start, [upstream[-1], lane_from.road, *_onwards(roadmap, onward[0], 2)]))
    return out


class HighwayExit(_FlowScenario):
    name = "HighwayExit"
    summary = "the ego leaves the highway at an off-ramp, crossing a flow in the lane beside the exit lane"
    worlds = ("highway",)
    pre_distance = (120.0, 220.0)
    end_after = 80.0
    # LB2: 10 m/s, 20-50 m apart; here 50 % of the limit (11-15 m/s), below the expert's cruise,
    # so it comes up beside the flow and slots into a gap, as the leaderboard's route asks.
    defaults = {"speed_factor": 0.5, "min_gap": 30.0, "max_gap": 80.0}

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        return [(start, start) for start, _ in _exit_changes(route, roadmap)]

    def flows(self) -> list[ActorFlow]:
        _, roads = min(_exit_changes(self.route, self.map), key=lambda c: abs(c[0] - self.trigger_s))
        return self.lane_flows(roads, [0])


# Interurban junctions: turning left off and onto a road with flows -------------------------------


def _unsignalised_left(roadmap: RoadMap, p: JunctionPassage) -> bool:
    junction = roadmap.junctions.get(p.junction)
    return (
        p.command is Command.LEFT
        and junction is not None
        and junction.control == "priority"
        and p.entry_lane not in roadmap.lane_signals
        and roadmap.lanes[p.via_lane].must_yield
    )


class InterurbanActorFlow(_FlowScenario):
    name = "InterurbanActorFlow"
    summary = "the ego turns left off a priority road at an unsignalised junction across an oncoming flow"
    defaults = {"speed_factor": 0.9, "min_gap": 40.0, "max_gap": 90.0}  # LB2: 20 m/s, 35-120 m

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        return junction_triggers(
            route,
            roadmap,
            lambda p: _unsignalised_left(roadmap, p) and _through_with_way(roadmap, route, p, "opposite"),
        )

    def flows(self) -> list[ActorFlow]:
        passage = _passage(self.route, self.map, self.trigger_s)
        return [self.movement_flow("oncoming", _through_with_way(self.map, self.route, passage, "opposite"))]


class InterurbanAdvancedActorFlow(_FlowScenario):
    name = "InterurbanAdvancedActorFlow"
    summary = "the ego turns left from a minor road onto a priority road, across the near flow into the far"
    # LB2: 10 m/s, 20-50 m apart, per flow. With two flows to clear at once, gaps that short seldom
    # line up into one long enough to turn through from a standstill; here 60 % of the limit
    # (7-9 m/s), 70-130 m apart.
    defaults = {"speed_factor": 0.6, "min_gap": 70.0, "max_gap": 130.0}

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        return junction_triggers(
            route,
            roadmap,
            lambda p: (
                _unsignalised_left(roadmap, p)
                and turns_at(roadmap, p, (Command.LEFT,))
                and all(_through_with_way(roadmap, route, p, side) for side in ("left", "right"))
            ),
        )

    def flows(self) -> list[ActorFlow]:
        passage = _passage(self.route, self.map, self.trigger_s)
        return [
            self.movement_flow(name, _through_with_way(self.map, self.route, passage, side))
            for name, side in (("near", "left"), ("far", "right"))
        ]


def _through_with_way(roadmap: RoadMap, route: Route, p: JunctionPassage, side: str) -> Movement | None:
    """The straight-on movement from the ego's `side` ("opposite", "left", "right") that has right of
    way over the ego's movement and crosses or joins its path through the junction."""
    source = _approach_from(roadmap, p, side)
    return next(
        (
            m
            for m in crossing_movements(roadmap, route, p)
            if m.roads[0] == source and m.turn is Command.STRAIGHT and m.priority
        ),
        None,
    )
