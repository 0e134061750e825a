"""SUMO-side actions the scenario types share: adding scripted vehicles, hiding lane blockers under
static obstacles, and walkers and riders moved along a scripted path.

Static obstacles (parked cars, cones, accident wrecks) live in Python, in the WorldView, where the
expert and the camera see them. SUMO does not: a hidden, stopped vehicle of the obstacle's length
sits in the lane underneath so that background traffic queues or changes lane there too. Hidden
vehicles never appear in a WorldView (see SumoWorld.HIDDEN_PREFIX).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from datagen.worlds.sumo import HIDDEN_PREFIX, MATCH_RADIUS
from datagen.worlds.sumo_frames import front_from_centre, sumo_angle
from datagen.worlds.traffic import BACKGROUND_PREFIX, define_vtype
from expert.roadgraph import lane_position

if TYPE_CHECKING:
    from datagen.worlds.sumo import SumoWorld
    from expert.world import Lane

# vType id -> (vClass, length, width, height, max speed)
SCENARIO_TYPES = {
    "scn_car": ("passenger", 4.6, 1.9, 1.5, 40.0),
    "scn_emergency": ("emergency", 6.5, 2.3, 2.6, 40.0),
    "scn_hidden": ("passenger", 1.0, 1.9, 1.0, 1.0),
    "scn_bicycle": ("bicycle", 1.8, 0.65, 1.7, 10.0),
}
PASS_S = 8.0  # seconds a background car sent around a blocked lane keeps to the next lane
# SUMO speed-mode bits: safe speed, max accel, max decel; neither right of way nor red lights.
IGNORE_RULES = 0b00111
# Bit 5 as well: nor give way to vehicles already inside the junction. A vehicle with right of way
# that yielded to an ego cutting in would make cutting in safe, and its scenario a test of nothing.
TAKE_WAY = IGNORE_RULES | 1 << 5


def define_types(sim) -> None:
    if "scn_car" in sim.vehicletype.getIDList():
        return
    for tid, shape in SCENARIO_TYPES.items():
        define_vtype(sim, tid, *shape)


def add_vehicle(
    world: SumoWorld,
    vid: str,
    roads: list[str],
    lane_index: int,
    front_s: float,
    speed: float | None,
    type_id: str = "scn_car",
) -> None:
    """A vehicle on `roads`, its front bumper `front_s` metres along the first road's lane, entering
    at `speed` (None: the highest speed SUMO finds safe there, which lets it enter dense traffic)."""
    sim = world.sim
    define_types(sim)
    sim.route.add(f"route.{vid}", roads)
    if speed is not None:  # SUMO refuses a departure faster than the lane allows
        speed = min(max(speed, 0.0), sim.lane.getMaxSpeed(f"{roads[0]}_{lane_index}"))
    depart_speed = "max" if speed is None else f"{speed:.2f}"
    sim.vehicle.add(
        vid,
        f"route.{vid}",
        typeID=type_id,
        departLane=str(lane_index),
        departPos=f"{max(front_s, 0.1):.2f}",
        departSpeed=depart_speed,
    )


def free_slot(
    world: SumoWorld, lane_id: str, fronts: list[float], length: float, speed: float
) -> float | None:
    """The first front position among `fronts` where a car of `length` entering at `speed` keeps a
    safe gap to the cars already on the lane (SUMO refuses, and delays, an insertion that does not)."""
    v = world.sim.vehicle
    others = [
        (v.getLanePosition(o), v.getLength(o), v.getSpeed(o))
        for o in world.sim.lane.getLastStepVehicleIDs(lane_id)
    ]
    for front in fronts:
        if front < length + 1.0:
            continue
        ok = True
        for pos, other_length, other_speed in others:
            if pos >= front:  # a leader: its rear must be clear of us by a second at our speed
                ok &= pos - other_length - front >= 5.0 + 1.0 * max(speed - other_speed, 0.0) + 0.5 * speed
            else:  # a follower: it must not have to brake hard for us
                ok &= front - length - pos >= 8.0 + 2.0 * max(other_speed - speed, 0.0)
        if ok:
            return front
    return None


def block_lane(world: SumoWorld, lane_id: str, s0: float, s1: float, name: str) -> None:
    """A hidden stopped vehicle over [s0, s1] of a lane, so SUMO's traffic respects an obstacle there."""
    sim = world.sim
    define_types(sim)
    lane = world.map.lanes[lane_id]
    vid = f"{HIDDEN_PREFIX}{name}"
    type_id = f"scn_hidden_{name}"
    sim.vehicletype.copy("scn_hidden", type_id)
    sim.vehicletype.setLength(type_id, max(1.0, s1 - s0))
    sim.vehicletype.setMinGap(type_id, 0.5)
    sim.route.add(f"route.{vid}", [lane.road])
    front = min(s1, lane.length - 0.1)
    sim.vehicle.add(
        vid,
        f"route.{vid}",
        typeID=type_id,
        departLane=str(lane.index),
        departPos=f"{front:.2f}",
        departSpeed="0",
    )
    sim.vehicle.setSpeed(vid, 0.0)  # stays where it is inserted for the whole route


def send_around(world: SumoWorld, lane: Lane, before: float) -> None:
    """Send background cars in `lane` behind `before` (metres along it) into the lane to its left,
    to pass what blocks it there. SUMO's own lane changing keeps a car whose route turns from this
    lane queued behind the block for good (and the ego behind it): CARLA's background activity
    clears such jams too."""
    left = world.map.lanes[lane.left].index
    v = world.sim.vehicle
    for vid in world.sim.lane.getLastStepVehicleIDs(lane.id):
        if vid.startswith(BACKGROUND_PREFIX) and v.getLanePosition(vid) < before:
            v.changeLane(vid, left, PASS_S)


def pose_along(path: np.ndarray, cum: np.ndarray, s: float) -> tuple[float, float, float]:
    """World (x, y, yaw) `s` metres along a polyline whose cumulative arc lengths are `cum`."""
    x = float(np.interp(s, cum, path[:, 0]))
    y = float(np.interp(s, cum, path[:, 1]))
    k = min(int(np.searchsorted(cum, s, side="right")) - 1, len(path) - 2)
    d = path[k + 1] - path[k]
    return x, y, float(np.arctan2(d[1], d[0]))


class _ScriptedMover:
    """An actor moved along a fixed path at a fixed speed once started, with moveToXY each tick:
    a scenario's walker or rider must cross exactly where and when the scenario says, which SUMO's
    own walkers (on sidewalks and crossings) and vehicles (on lanes) do not. It still exists in
    SUMO, so SUMO's vehicles see it."""

    def __init__(self, world: SumoWorld, aid: str, path: np.ndarray, speed: float) -> None:
        self.world, self.aid = world, aid
        self.path = np.asarray(path, dtype=float)
        self.speed = speed
        seg = np.hypot(*np.diff(self.path, axis=0).T)
        self.cum = np.concatenate([[0.0], np.cumsum(seg)])
        self.walked = 0.0
        self.started = False

    @property
    def done(self) -> bool:
        return self.walked >= self.cum[-1]

    def start(self) -> None:
        self.started = True

    def step(self, dt: float) -> None:
        if self.started and not self.done:
            self.walked = min(self.cum[-1], self.walked + self.speed * dt)
        self._place()

    def _pose(self) -> tuple[float, float, float]:
        """Front-centre (x, y) and yaw where the path has brought it."""
        x, y, yaw = pose_along(self.path, self.cum, self.walked)
        fx, fy = front_from_centre(x, y, yaw, self._length())
        return fx, fy, yaw

    def _length(self) -> float:
        raise NotImplementedError

    def _place(self) -> None:
        raise NotImplementedError


class ScriptedWalker(_ScriptedMover):
    """A SUMO person moved along a scripted path."""

    def __init__(self, world: SumoWorld, pid: str, path: np.ndarray, speed: float) -> None:
        super().__init__(world, pid, path, speed)
        self.pid = pid
        p = world.sim.person
        x, y = self.path[0]
        road = world.sim.simulation.convertRoad(float(x), float(y), isGeo=False, vClass="pedestrian")[0]
        p.add(pid, road, 0.0)
        p.appendWaitingStage(pid, 1e6)
        self._place()

    def _length(self) -> float:
        return self.world.sim.person.getLength(self.pid)

    def remove(self) -> None:
        self.world.sim.person.remove(self.pid)

    def _place(self) -> None:
        fx, fy, yaw = self._pose()
        self.world.sim.person.moveToXY(
            self.pid, "", fx, fy, sumo_angle(yaw), keepRoute=2, matchThreshold=MATCH_RADIUS
        )


class ScriptedRider(_ScriptedMover):
    """A SUMO bicycle (or a vehicle of another `type_id`) moved along a scripted path: across a
    road, off its lanes' directions, or off its lane's centre line (SUMO has no sublanes here).
    It is added standing on a lane (`front_s` metres along it) at its first step, not at reset
    (a bicycle added while the world resets crashed libsumo in the reset's first step), and
    placed on the path from the step after, once SUMO has inserted it."""

    def __init__(
        self,
        world: SumoWorld,
        vid: str,
        lane: Lane,
        front_s: float,
        path: np.ndarray,
        speed: float,
        type_id: str = "scn_bicycle",
    ) -> None:
        super().__init__(world, vid, path, speed)
        self.vid, self.lane, self.front_s, self.type_id = vid, lane, front_s, type_id
        self.added = False

    def _length(self) -> float:
        return SCENARIO_TYPES[self.type_id][1]

    def remove(self) -> None:
        self.world.sim.vehicle.remove(self.vid)

    def _place(self) -> None:
        if not self.added:
            add_vehicle(
                self.world, self.vid, [self.lane.road], self.lane.index, self.front_s, 0.0, self.type_id
            )
            self.added = True
            return
        fx, fy, yaw = self._pose()
        v = self.world.sim.vehicle
        v.moveToXY(self.vid, "", -1, fx, fy, sumo_angle(yaw), keepRoute=2, matchThreshold=MATCH_RADIUS)
        v.setPreviousSpeed(self.vid, self.speed if self.started and not self.done else 0.0)


class ScriptedVehicle:
    """A SUMO vehicle moved along a fixed path from standing (moveToXY each tick), speeding up at
    `accel` to `speed`, then handed to SUMO's own driving on its route at the path's end.

    SUMO's lane changes are a jump between lane centres (no sublane model here); a car pulling out
    of a parking spot or a queue into the ego's lane must sweep across it as a real one does.
    The path's end must lie on the centre of a lane of `roads[0]`.
    """

    def __init__(
        self,
        world: SumoWorld,
        vid: str,
        roads: list[str],
        lane_index: int,
        path: np.ndarray,
        speed: float,
        accel: float,
    ) -> None:
        self.world, self.vid = world, vid
        self.path = np.asarray(path, dtype=float)
        self.speed, self.accel = speed, accel
        seg = np.hypot(*np.diff(self.path, axis=0).T)
        self.cum = np.concatenate([[0.0], np.cumsum(seg)])
        self.driven = 0.0
        self.v = 0.0
        lane = f"{roads[0]}_{lane_index}"
        end = float(world.sim.lane.getLength(lane)) - 0.1
        front = min(end, lane_position(world.map, lane, self.path[0]) + SCENARIO_TYPES["scn_car"][1] / 2)
        add_vehicle(world, vid, roads, lane_index, front, 0.0)
        world.sim.vehicle.setMaxSpeed(vid, speed)
        self._place()

    @property
    def released(self) -> bool:
        return self.driven >= self.cum[-1]

    def step(self, dt: float) -> None:
        if self.released:
            return
        self.v = min(self.speed, self.v + self.accel * dt)
        self.driven = min(self.cum[-1], self.driven + self.v * dt)
        self._place()
        if self.released:  # SUMO drives it from here on, from the speed it has
            self.world.sim.vehicle.setPreviousSpeed(self.vid, self.v)
            self.world.sim.vehicle.setSpeed(self.vid, -1)

    def _place(self) -> None:
        x, y, yaw = pose_along(self.path, self.cum, self.driven)
        fx, fy = front_from_centre(x, y, yaw, self.world.sim.vehicle.getLength(self.vid))
        self.world.sim.vehicle.moveToXY(
            self.vid, "", -1, fx, fy, sumo_angle(yaw), keepRoute=2, matchThreshold=MATCH_RADIUS
        )
