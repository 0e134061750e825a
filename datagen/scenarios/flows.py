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

A flow whose lane the ego's route crosses (at a junction, or changing lanes across it to an exit),
or changes into off an acceleration lane (EnterActorFlow: halfway through the change), is timed to
the ego, as CARLA's junction scenarios time their adversary (SyncArrival): once the ego is
`TIME_FROM_S` from the crossing, the flow car that can reach it just before the ego with the least
change of speed is picked, and every blind flow car takes the speed that keeps that one on time,
so the spacing holds. A driver blind to the flow meets that car; one that gives way lets it pass
and finds the stream at the flow's speed again.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

import numpy as np

from datagen.scenarios.actors import add_vehicle
from datagen.scenarios.base import (
    SYNC_UNTIL_M,
    Movement,
    Scenario,
    crossing_movements,
    junction_triggers,
    polyline_crossing,
    straight_on,
)
from datagen.scenarios.junctions import _approach_from, _passage, turns_at
from datagen.scenarios.vehicles import onramp_merges
from expert.roadgraph import LaneChange, approaches, connections, lane_changes, next_roads
from expert.route import Command, JunctionPassage, Route, junction_passages
from expert.world import RoadMap, WorldView

START_M = 3.0  # front bumper of a new flow vehicle this far into its source lane
FILL_BEFORE_END_M = 40.0  # the initial vehicles stop this far before the source lane's end
BLIND = 0b00110  # SUMO speed mode: max accel and decel only (no safe speed, right of way or lights)
DEFAULT_SPEED_MODE = 0b11111
TIME_FROM_S = 12.0  # a crossing flow is timed to the ego from this many seconds before it gets there
YIELDING_SPEED = 0.5  # m/s: an ego this slow once the flow is timed is giving way to it
HOLD_S = 4.0  # ...to this many seconds before it, when the stream holds its speed
TIMED_LEAD_S = 0.3  # its timed car is to be at the crossing this long before the ego
TIMED_FACTORS = (0.6, 1.5)  # the stream's speed, as a share of the flow's, while it is timed...
# ...and never above the source lane's limit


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
    crosses_at: float | None = None  # route arc length where it crosses the ego's route, if timed
    timed: str | None = None  # the car timed to meet the ego there
    timing_done: bool = False
    seconds: float = 0.0  # the ego's time to the crossing, less the lead, at the last timing
    stream_speed: float = field(init=False)  # what every blind car drives at (`keep_on_time` moves it)
    meet: np.ndarray | None = field(init=False)  # the crossing, world frame

    def __post_init__(self) -> None:
        self.rng = random.Random(f"{self.scenario.rng.random()}-{self.name}")
        self.lane = self.scenario.map.lanes[f"{self.roads[0]}_{self.lane_index}"]
        self.speed = min(self.speed, self.lane.speed_limit)
        self.stream_speed = self.speed
        self.meet = None if self.crosses_at is None else self.scenario.route.point_at(self.crosses_at)
        self.scenario.world.close_road(self.roads[0])
        self.next_gap = self.rng.uniform(*self.gap)

    def fill(self) -> None:
        """Clear the source lane of background traffic and fill it with the flow (`initial_actors`)."""
        self.scenario.clear_lane(self.lane.id)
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
                gap = sim.getLanePosition(last) - START_M
                if gap < self.next_gap and not (gap >= self.gap[0] and self._early(view)):
                    return
        self._insert(START_M)
        self.next_gap = self.rng.uniform(*self.gap)

    def keep_on_time(self, view: WorldView, ego_s: float) -> None:
        """Time the flow to the ego at `crosses_at` (see the module's docstring): from TIME_FROM_S
        before the ego gets there, the flow car short of the crossing that needs the least change
        of speed to be there TIMED_LEAD_S before the ego is its timed car, taken from those that
        can be on time within the stream's speed range where any can (a car inserted later may
        take over from one that cannot), and the whole stream drives at the speed that
        keeps it on time (every blind car alike, so no gap closes). Timing ends once the ego stops
        to give way (the stream goes back to the flow's speed: timing the next car to a waiting
        ego would leave it no gap at all), or once the ego is HOLD_S or the timed car SYNC_UNTIL_M
        from the crossing: the stream holds its speed until that car is through, then goes back
        (a driver judging a gap in it meanwhile sees cars at a steady speed)."""
        if self.crosses_at is None or (self.timing_done and self.stream_speed == self.speed):
            return
        if not self.timing_done and self.scenario.time_to(view, ego_s, self.crosses_at) > TIME_FROM_S:
            return  # a cheap first look: far off at its current speed
        seen = [v for v in self.blind if v in view.vehicles.ids]
        if self.timing_done:
            if self._to_crossing(view, [self.timed]).get(self.timed, -1.0) < 0.0:  # through (or gone)
                self._drive_stream(seen, self.speed)
            return
        distance = self._to_crossing(view, seen)
        if self.timed is not None and self.scenario.ego_speed(view) < YIELDING_SPEED:
            self.timing_done = True  # the ego gives way: the flow has done its part
            self._drive_stream(seen, self.speed)
            return
        ego_in = self.scenario.time_along(view, ego_s, self.crosses_at)
        if self.timed is not None and (
            ego_in < HOLD_S or (self.timed in distance and distance[self.timed] < SYNC_UNTIL_M)
        ):
            self.timing_done = True  # the ego or the timed car is upon the crossing: it holds
            return
        coming = [v for v in seen if distance[v] > SYNC_UNTIL_M]
        if not coming:
            self.timing_done = self.timed is None  # nothing to time: the ego is upon the crossing
            return
        seconds = max(ego_in - TIMED_LEAD_S, 0.1)
        self.seconds = seconds
        lo, hi = self.factors
        need = {v: distance[v] / (self.speed * seconds) for v in coming}  # the share of the flow's speed
        able = [v for v in coming if lo <= need[v] <= hi] or coming
        self.timed = min(able, key=lambda v: abs(math.log(need[v])))
        on_time = distance[self.timed] / seconds
        self._drive_stream(seen, float(np.clip(on_time, lo * self.speed, hi * self.speed)))

    def _to_crossing(self, view: WorldView, ids: list[str]) -> dict[str, float]:
        """Metres each car of `ids` in view still drives to the crossing, along its heading
        (negative: past it)."""
        out = {}
        for vid in ids:
            if vid not in view.vehicles.ids:
                continue
            i = view.vehicles.index(vid)
            yaw = view.vehicles.yaw[i]
            out[vid] = float((self.meet - view.vehicles.xy[i]) @ (math.cos(yaw), math.sin(yaw)))
        return out

    def _drive_stream(self, ids: list[str], speed: float) -> None:
        """Every blind car of the flow (and each one inserted from now) at `speed`: their spacing holds."""
        self.stream_speed = speed
        for vid in ids:
            self.scenario.sim.vehicle.setSpeed(vid, speed)

    def _early(self, view: WorldView) -> bool:
        """While the flow is timed: whether its timed car reaches the crossing before the ego even
        at the stream's lowest speed, so the next car is to enter at the smallest gap of the range
        rather than wait out the drawn one (the spacing stays within the flow's range)."""
        if self.timed is None or self.timing_done:
            return False
        distance = self._to_crossing(view, [self.timed]).get(self.timed)
        return distance is not None and distance < self.factors[0] * self.speed * self.seconds

    @property
    def factors(self) -> tuple[float, float]:
        """The range of the stream's speed while timed, as shares of the flow's (TIMED_FACTORS, at
        most the source lane's limit)."""
        lo, hi = TIMED_FACTORS
        return lo, max(1.0, min(hi, self.lane.speed_limit / self.speed))

    def _insert(self, front: float) -> None:
        vid = f"{self.scenario.prefix}.{self.name}.{len(self.ids)}"
        add_vehicle(self.scenario.world, vid, self.roads, self.lane_index, front, self.stream_speed)
        sim = self.scenario.sim.vehicle
        sim.setLaneChangeMode(vid, 0)  # a flow keeps to its lane
        sim.setSpeedMode(vid, BLIND)
        sim.setSpeed(vid, self.stream_speed)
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

    def tick(self, view: WorldView, ego_s: float) -> None:
        if ego_s > self.trigger_s + self.end_after:
            return
        for flow in self.actor_flows:
            flow.step(view)
            flow.keep_on_time(view, ego_s)

    def gap(self) -> tuple[float, float]:
        return (self.p["min_gap"], self.p["max_gap"])

    def movement_flow(self, name: str, m: Movement) -> ActorFlow:
        """A flow along a movement through a junction, from its road's lane of that movement, timed
        to meet the ego where it crosses the ego's route."""
        lane = self.map.lanes[m.lane]
        speed = self.p["speed_factor"] * lane.speed_limit
        return ActorFlow(self, name, list(m.roads), lane.index, speed, self.gap(), crosses_at=m.ego_at)

    def lane_flows(
        self, roads: list[str], lane_indices, crossing: tuple[str, float] | None = None
    ) -> list[ActorFlow]:
        """Flows along `roads` on the given lanes of the first, at `speed_factor` of its limit; the
        one whose lane leads onto lane `crossing[0]` of the second road is timed to meet the ego at
        route arc length `crossing[1]`."""
        limit = self.map.lanes[f"{roads[0]}_{lane_indices[0]}"].speed_limit
        speed = self.p["speed_factor"] * limit
        onto = {lane: reached for lane, (_, reached) in connections(self.map, roads[0], roads[1]).items()}
        return [
            ActorFlow(
                self,
                f"flow{i}",
                roads,
                i,
                speed,
                self.gap(),
                crosses_at=crossing[1] if crossing and onto.get(f"{roads[0]}_{i}") == crossing[0] else None,
            )
            for i in lane_indices
        ]


# Highway: the on-ramp and the off-ramp ------------------------------------------------------------


def _ramp_merge(route: Route, roadmap: RoadMap, trigger_s: float) -> tuple[JunctionPassage, list[str]]:
    """The passage from the on-ramp nearest the trigger and the mainline road (then its
    continuation past the merge) that the on-ramp joins."""
    passage = _passage(route, roadmap, trigger_s)
    ramp = roadmap.lanes[passage.entry_lane].road
    mainline = next(r for r in approaches(roadmap, passage.junction) if r != ramp)
    return passage, _onwards(roadmap, mainline)


def _merge_change(route: Route, roadmap: RoadMap, passage: JunctionPassage) -> LaneChange | None:
    """The route's change off the acceleration lane past the on-ramp `passage` (its first change
    to the left after it), if the route makes it."""
    return next((c for c in lane_changes(route, roadmap) if c.start >= passage.s_out and c.side > 0), None)


def _onwards(roadmap: RoadMap, road: str, count: int = 3) -> list[str]:
    """`road` and up to `count - 1` roads straight on after it: a flow drives well past the place
    it is for, rather than ending (vanishing) there."""
    roads = [road]
    while len(roads) < count and (ahead := straight_on(roadmap, roads[-1])) is not None:
        roads.append(ahead[1])
    return roads


class EnterActorFlow(_FlowScenario):
    """The route goes on past the acceleration lane into the main road's lane beside it, and the
    flow in that lane is timed to meet the ego halfway through its change there (the acceleration
    lane ends: a driver blind to the flow changes into the timed car's side)."""

    name = "EnterActorFlow"
    summary = "the ego joins a highway from the on-ramp into a continuous flow on every lane"
    worlds = ("highway",)
    pre_distance = (120.0, 220.0)
    post_distance = (130.0, 180.0)  # past the acceleration lane (about 95 m on our highways)
    end_after = 180.0
    # Leaderboard 2.0's training routes run this flow at 15-20 m/s, 15-70 m apart; here 55 % of the
    # limit, below the expert's cruise (72 %, at most 20 m/s): a flow brakes for nobody, so a car
    # that merges must be able to end up at its speed.
    defaults = {"speed_factor": 0.55, "min_gap": 20.0, "max_gap": 60.0}

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        return [
            (lo, hi)
            for lo, hi in onramp_merges(route, roadmap)
            if _merge_change(route, roadmap, _passage(route, roadmap, lo)) is not None
        ]

    def merge(self) -> tuple[list[str], tuple[str, float]]:
        """The flow's roads, and where it meets the ego: the main road's lane the route changes
        into, and halfway through that change."""
        passage, roads = _ramp_merge(self.route, self.map, self.trigger_s)
        change = _merge_change(self.route, self.map, passage)
        return roads, (self.route.lane_at(change.end), 0.5 * (change.start + change.end))

    def flows(self) -> list[ActorFlow]:
        roads, crossing = self.merge()
        lanes = [ln.index for ln in self.map.lanes.values() if ln.road == roads[0]]
        return self.lane_flows(roads, sorted(lanes), crossing)


class MergerIntoSlowTraffic(_FlowScenario):
    """Untimed, on routes that may end on the acceleration lane: run on past it, the expert stands
    at the start of its change with the slow flow beside it (the merge check takes a change from
    a standstill to span the route's whole change, 50-60 m, and no gap in the flow is that long);
    a merge that waits for a gap at the speed of the flow is the way on, left for the expert's
    next revision. A driver blind to a slower flow follows its car ahead into the lane in any case."""

    name = "MergerIntoSlowTraffic"
    summary = "the ego joins a highway from the on-ramp into a slow, dense flow in the lane it merges into"
    worlds = ("highway",)
    pre_distance = (120.0, 220.0)
    # LB2's training routes: 10-12 m/s, 10-40 m apart; here 30 % of the limit (7-9 m/s), 14-26 m.
    defaults = {"speed_factor": 0.3, "min_gap": 14.0, "max_gap": 26.0}

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        return onramp_merges(route, roadmap)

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
        # Timed where the route crosses the centre of the lane the flow drives on along the change.
        _, lane = connections(self.map, roads[0], roads[1]).get(f"{roads[0]}_0", ((), None))
        hit = None if lane is None else polyline_crossing(self.route.points, self.map.lanes[lane].centre)
        return self.lane_flows(roads, [0], None if hit is None else (lane, hit[0]))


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
