"""What every scenario type shares: its record in a route file, where it can happen on a route,
and the two hooks the episode calls (set up at reset, act on each tick).

A scenario is placed at a trigger point, an arc length along the route. `candidates` finds where on
a given route a type fits (a light the route goes straight through, a long straight mid-block,
an on-ramp...), so the route generator can centre routes on it; at run time the type re-derives the
same places from the route and the trigger, so a route file needs to store only the trigger and the
jittered parameters.
"""

from __future__ import annotations

import functools
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from datagen.scenarios.actors import add_vehicle
from datagen.validate import is_integer
from datagen.worlds.traffic import BACKGROUND_PREFIX
from expert.config import SpeedConfig
from expert.path import DENSE, DensePath
from expert.roadgraph import approaches, connections, next_roads
from expert.route import Command, JunctionPassage, Route, junction_passages
from expert.world import Control, RoadMap, WorldView

if TYPE_CHECKING:
    from datagen.worlds.sumo import SumoWorld

JITTER = 0.10  # scenario distances, speeds and times vary by +-10 % per route (CarLLaVA's recipe)


@dataclass(frozen=True)
class ScenarioSpec:
    """A scenario as a route file stores it: its type, where it centres, its (jittered) parameters."""

    type: str
    trigger_s: float
    params: dict[str, float] = field(default_factory=dict)


MERGE_M = 1.0  # a junction path ending this close to the ego's route merges into it
EGO_ACCEL = 2.0  # m/s², the pull-away `Scenario.time_along` takes the ego to have
SPEED = SpeedConfig()  # the speeds `time_along` takes a car to drive a route at
SYNC_UNTIL_M = 20.0  # a synchronised vehicle stops adapting its speed this far from the meeting point


@dataclass
class Arrival:
    """A vehicle timed to meet the ego where their paths cross (`Scenario.spawn_to_meet`)."""

    vid: str
    meet: np.ndarray  # the crossing point, world frame
    ego_at: float  # its arc length along the ego's route
    lead_time: float  # seconds the vehicle is to be there before the ego
    speed: float  # its nominal speed (adapted within 0.5-1.3 times this)


class Scenario:
    """Base of the scenario types. Subclasses set the class attributes and implement the hooks."""

    name: ClassVar[str]
    summary: ClassVar[str]  # one line, listed by `drivebuckets datagen routes --help`
    worlds: ClassVar[tuple[str, ...]] = ("town",)  # map families it fits: town, highway
    defaults: ClassVar[dict[str, float]] = {}  # parameters before jitter
    pre_distance: ClassVar[tuple[float, float]] = (70.0, 130.0)  # metres of route before the trigger
    post_distance: ClassVar[tuple[float, float]] = (60.0, 150.0)  # metres after it

    def __init__(self, spec: ScenarioSpec, world: SumoWorld, route: Route, seed: int) -> None:
        self.spec = spec
        self.world = world
        self.sim = world.sim
        self.map = world.map
        self.route = route
        self.trigger_s = spec.trigger_s
        self.p = {**self.defaults, **spec.params}
        self.rng = random.Random(f"{seed}-{spec.type}-{spec.trigger_s:.1f}")
        self.prefix = f"scn.{spec.type}.{int(spec.trigger_s)}"
        self.arrivals: list[Arrival] = []  # vehicles being timed to meet the ego

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        """Intervals [lo, hi] of route arc length where this type's trigger fits on `route`
        (lo == hi for a fixed place such as a stop line).

        Intervals must survive cutting the route to [trigger - pre, trigger + post]: a margin a type
        asks for before or after its trigger is never more than its shortest pre or post distance.
        """
        raise NotImplementedError

    @classmethod
    def draw_params(cls, rng: random.Random) -> dict[str, float]:
        """The defaults, each number jittered by +-JITTER; counts stay whole."""
        out = {}
        for key, value in cls.defaults.items():
            if is_integer(value):
                out[key] = value
            else:
                out[key] = round(value * rng.uniform(1 - JITTER, 1 + JITTER), 3)
        return out

    def setup(self) -> None:
        """Place this scenario's actors once the world has been reset."""

    def tick(self, view: WorldView, ego_s: float) -> None:
        """Drive this scenario's actors; `ego_s` is the ego's progress along the route."""

    def perturb(self, control: Control, ego_s: float) -> Control:
        """The control that reaches the ego's wheels from the one its agent chose (ControlLoss);
        the episode calls it only on types that override it."""
        return control

    # Helpers the types share -------------------------------------------------------------------

    def ego_speed(self, view: WorldView) -> float:
        return view.ego.speed if view.ego is not None else 0.0

    def time_to(self, view: WorldView, ego_s: float, s: float, floor_speed: float = 3.0) -> float:
        """Seconds until the ego reaches route position s at its current speed (at least floor_speed)."""
        return (s - ego_s) / max(self.ego_speed(view), floor_speed)

    def time_along(self, view: WorldView, ego_s: float, s: float, floor_speed: float = 0.1) -> float:
        """Seconds until the ego reaches route position s, driven as a car drives the route: from
        its current speed it speeds up at EGO_ACCEL to the expert's cruise (or holds a faster
        speed), no faster than the curves allow (SpeedConfig's lateral acceleration, braked for at
        its curve deceleration). A turn the ego slows into, or pulls out of, is not at its current
        speed, which is all `time_to` assumes."""
        if s <= ego_s:
            return 0.0
        i, j = self._dense.index(float(ego_s)), self._dense.index(float(s))
        v0 = self.ego_speed(view)
        cap = np.minimum(self._dense.envelope[i : j + 1], np.maximum(self._dense.cruise[i : j + 1], v0))
        x = DENSE * np.arange(len(cap))
        # v_k^2 = min(v0^2 + 2 a x_k, min over m <= k of cap_m^2 + 2 a (x_k - x_m)): accelerating from
        # the start or from wherever a cap last held it.
        v2 = 2.0 * EGO_ACCEL * x + np.minimum(v0 * v0, np.minimum.accumulate(cap * cap - 2.0 * EGO_ACCEL * x))
        v = np.sqrt(np.maximum(v2, 0.0))
        # Each step at its mean speed: exact under constant acceleration, from a standstill too.
        return float(DENSE * np.sum(1.0 / np.maximum(0.5 * (v[:-1] + v[1:]), floor_speed)))

    def meet_time(self, view: WorldView, ego_s: float, s: float, floor_speed: float) -> float:
        """The ego's seconds to route position s by which `spawn_to_meet` and `sync_arrivals` time
        their vehicles: here at its current speed (at least `floor_speed`), as CARLA's SyncArrival
        takes it, for an adversary that crosses a straight-on ego (NonSignalizedJunction,
        OppositeVehicleTakingPriority); a type whose ego slows into a turn before the meeting
        point takes `time_along` (the junction streams), as the current speed there puts its
        vehicle seconds early."""
        return self.time_to(view, ego_s, s, floor_speed)

    @functools.cached_property
    def _dense(self) -> DensePath:
        return DensePath(self.route, self.map, SPEED)

    def clear_ego_entry(self) -> None:
        """No background traffic on the ego's way to the trigger, nor more onto its last road
        there (the leaderboard's flow and junction scenarios clear the ego's entry: a background
        car waiting there for the scenario's traffic would otherwise stand in front of the ego and
        keep it back, whatever the ego's own driving)."""
        last = self.route.index_at(self.trigger_s)
        for lane in {lane for lane in self.route.lanes[: last + 1] if self.map.lanes[lane].junction is None}:
            self.clear_lane(lane)
        self.world.close_road(self.map.lanes[self.route.lanes[last]].road)

    def clear_lane(self, lane: str) -> None:
        """Remove the background traffic on `lane` now (a scenario's source lane, which it
        also closes to more: a background car there takes the place its actors enter at)."""
        for vid in self.sim.lane.getLastStepVehicleIDs(lane):
            if vid.startswith(BACKGROUND_PREFIX):
                self.sim.vehicle.remove(vid)

    def spawn_towards(
        self,
        road: str,
        seconds: float,
        speed: float,
        count: int,
        headway: float,
        speed_mode: int | None = None,
    ) -> list[str]:
        """Vehicles that drive through the junction at the end of `road` (straight on where they can),
        the first `seconds` away from its stop line and the others `headway` seconds behind;
        `speed_mode` (SUMO's bits, as actors.IGNORE_RULES: lights and right of way ignored) where
        not SUMO's default."""
        roads = through(self.map, road)
        if roads is None:
            return []
        lane = self.map.lanes[min(connections(self.map, *roads))]  # a lane that leads where it goes
        return self._spawn_on(lane, roads, seconds, speed, count, headway, speed_mode)

    def spawn_to_meet(
        self,
        view: WorldView,
        ego_s: float,
        movement: Movement,
        lead_time: float,
        speed: float,
        count: int,
        headway: float,
        speed_mode: int | None = None,
        type_id: str = "scn_car",
    ) -> list[str]:
        """Vehicles (of SUMO type `type_id`, in SUMO speed mode `speed_mode`) along `movement`,
        timed at the point where it crosses the ego's route: the first is to reach it `lead_time`
        seconds before the ego at its current speed, the others follow `headway` seconds apart;
        `sync_arrivals` then keeps the first on time (CARLA's junction scenarios likewise
        synchronise their adversary's arrival with the ego's)."""
        seconds = (
            self.meet_time(view, ego_s, movement.ego_at, 3.0)
            - lead_time
            - movement.theirs_in / max(speed, 0.1)
        )
        lane = self.map.lanes[movement.lane]
        ids = self._spawn_on(
            lane, list(movement.roads), max(seconds, 0.5), speed, count, headway, speed_mode, type_id
        )
        if ids:
            meet = self.route.point_at(movement.ego_at)
            self.arrivals.append(Arrival(ids[0], meet, movement.ego_at, lead_time, speed))
        return ids

    def sync_arrivals(self, view: WorldView, ego_s: float) -> None:
        """Keep the vehicles of `spawn_to_meet` on time for their meeting points (CARLA's
        SyncArrival): each one's speed is set from its distance and the ego's time to the point,
        until it is SYNC_UNTIL_M away; from there it holds its speed, so braking early avoids it."""
        for sync in list(self.arrivals):
            if sync.vid not in view.vehicles.ids:
                continue  # not inserted yet
            i = view.vehicles.index(sync.vid)
            distance = float(np.hypot(*(view.vehicles.xy[i] - sync.meet)))
            if distance < SYNC_UNTIL_M:
                self.sim.vehicle.setSpeed(sync.vid, float(view.vehicles.speed[i]))
                self.arrivals.remove(sync)
                continue
            seconds = self.meet_time(view, ego_s, sync.ego_at, 1.0) - sync.lead_time
            speed = np.clip(distance / max(seconds, 0.1), 0.5 * sync.speed, 1.3 * sync.speed)
            self.sim.vehicle.setSpeed(sync.vid, float(speed))

    def _spawn_on(
        self,
        lane,
        roads: list[str],
        seconds: float,
        speed: float,
        count: int,
        headway: float,
        speed_mode: int | None,
        type_id: str = "scn_car",
    ) -> list[str]:
        ids = []
        for k in range(count):
            front = lane.length - 2.0 - speed * (seconds + k * headway)
            if front < 1.0:
                break
            vid = f"{self.prefix}.{roads[0]}.{k}"
            add_vehicle(self.world, vid, roads, lane.index, front, speed, type_id)
            if speed_mode is not None:
                self.sim.vehicle.setSpeedMode(vid, speed_mode)
            ids.append(vid)
        return ids


# Route features the candidate finders look for -------------------------------------------------


def stretch_intervals(
    route: Route, roadmap: RoadMap, before: float, after: float, lane_ok=lambda lane: True
) -> list[tuple[float, float]]:
    """Trigger intervals on straight mid-block stretches: at least `before` metres into one and
    `after` metres before its end, on lanes `lane_ok` accepts."""
    return [
        (s0 + before, s1 - after)
        for s0, s1, lane in straight_stretches(route, roadmap, before + after)
        if lane_ok(roadmap.lanes[lane])
    ]


def straight_stretches(route: Route, roadmap: RoadMap, min_length: float) -> list[tuple[float, float, str]]:
    """(s_start, s_end, lane) of mid-block runs on one lane of at least `min_length` metres, where
    the route neither turns nor changes lane."""
    out = []
    start = 0
    for i in range(1, len(route.lanes) + 1):
        if (
            i == len(route.lanes)
            or route.lanes[i] != route.lanes[start]
            or route.commands[i] != Command.FOLLOW_LANE
        ):
            lane = roadmap.lanes[route.lanes[start]]
            if lane.junction is None and route.commands[start] == Command.FOLLOW_LANE:
                s0, s1 = float(route.s[start]), float(route.s[i - 1])
                if s1 - s0 >= min_length:
                    out.append((s0, s1, lane.id))
            start = i
    return out


def junction_triggers(
    route: Route, roadmap: RoadMap, keep: Callable[[JunctionPassage], bool]
) -> list[tuple[float, float]]:
    """Triggers at the stop lines of the junction passages `keep` accepts (the junction types'
    candidates)."""
    return [(p.s_in, p.s_in) for p in junction_passages(route, roadmap) if keep(p)]


def straight_on(roadmap: RoadMap, road: str) -> list[str] | None:
    """`road` and the road straight across the junction at its end, if there is one."""
    ahead = [r for r, turn in next_roads(roadmap, road).items() if turn is Command.STRAIGHT]
    return [road, ahead[0]] if ahead else None


def through(roadmap: RoadMap, road: str) -> list[str] | None:
    """`road` and a road beyond the junction at its end: straight on where possible, else a turn."""
    ahead = next_roads(roadmap, road)
    order = sorted(ahead, key=lambda r: (ahead[r] is not Command.STRAIGHT, r))
    return [road, order[0]] if order else None


@dataclass(frozen=True)
class Movement:
    """A way through a junction that crosses the ego's route there, or merges into it."""

    roads: tuple[str, str]  # the road in and the road out
    turn: Command
    lane: str  # the incoming lane it starts from
    ego_at: float  # where it crosses the ego's route: arc length along the route...
    theirs_in: float  # ...and metres past its own stop line
    priority: bool  # whether it has right of way over the ego's movement (no lane of it must yield)


def crossing_movements(roadmap: RoadMap, route: Route, passage: JunctionPassage) -> list[Movement]:
    """Every movement through the passage's junction, from another road, whose path crosses the
    ego's or merges into it: by road id, straight on first (deterministic)."""
    near = np.flatnonzero((route.s >= passage.s_in - 5.0) & (route.s <= passage.s_out + 5.0))
    if len(near) < 2:
        return []
    ego_road = roadmap.lanes[passage.entry_lane].road
    out = []
    for road in sorted(approaches(roadmap, passage.junction)):
        if road == ego_road:
            continue
        turns = next_roads(roadmap, road)
        for nxt in sorted(turns, key=lambda r: (turns[r] is not Command.STRAIGHT, r)):
            for lane, (chain, _) in sorted(connections(roadmap, road, nxt).items()):
                if not chain:
                    continue
                path = np.concatenate([roadmap.lanes[c].centre for c in chain])
                crossing = polyline_crossing(route.points[near], path) or _merging(route, near, path)
                if crossing is not None:
                    priority = not any(roadmap.lanes[c].must_yield for c in chain)
                    ego_at = float(route.s[near[0]] + crossing[0])
                    out.append(Movement((road, nxt), turns[nxt], lane, ego_at, crossing[1], priority))
                    break  # one lane per movement
    return out


def _merging(route: Route, near: np.ndarray, path: np.ndarray) -> tuple[float, float] | None:
    """Where a junction path that ends on the ego's route (a turn into its exit lane) joins it:
    (arc length along the route, the path's length), or None."""
    d = np.hypot(*(route.points[near] - path[-1]).T)
    k = int(np.argmin(d))
    if d[k] > MERGE_M:
        return None
    return float(route.s[near[k]] - route.s[near[0]]), float(np.hypot(*np.diff(path, axis=0).T).sum())


def polyline_crossing(a: np.ndarray, b: np.ndarray) -> tuple[float, float] | None:
    """Where polyline `a` first crosses polyline `b`: (arc length along a, arc length along b),
    or None where they do not cross."""
    p, r = a[:-1], np.diff(a, axis=0)  # segments of a: p + t r
    q, u = b[:-1], np.diff(b, axis=0)  # segments of b: q + w u
    denom = r[:, None, 0] * u[None, :, 1] - r[:, None, 1] * u[None, :, 0]
    d = q[None, :, :] - p[:, None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (d[..., 0] * u[None, :, 1] - d[..., 1] * u[None, :, 0]) / denom
        w = (d[..., 0] * r[:, None, 1] - d[..., 1] * r[:, None, 0]) / denom
    hit = (np.abs(denom) > 1e-12) & (t >= 0) & (t <= 1) & (w >= 0) & (w <= 1)
    if not hit.any():
        return None
    i, j = np.argwhere(hit)[0]  # the first segment of a (rows in order), then the first of b
    len_a, len_b = np.hypot(*r.T), np.hypot(*u.T)
    return float(len_a[:i].sum() + t[i, j] * len_a[i]), float(len_b[:j].sum() + w[i, j] * len_b[j])
