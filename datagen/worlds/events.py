"""Our own infraction checks on the ego, because SUMO's miss some (off-network obstacles, the
scenery) and know nothing of stop signs being obeyed. Each follows its scenario_runner criterion
(leaderboard-2.0 branch, atomic_criteria.py):

- CollisionTest: every tick the ego touches something is a contact (CARLA's collision sensor fires
  while bodies touch); a contact counts as a collision unless it is with the party of the last
  counted one within 5 s, or within 5 m of where the last one happened, or the ego is (nearly)
  standing. Vehicles (parked scenario cars and their doors too) x0.6, walkers x0.5, static things
  (scenery footprints, cones, barriers, signs) x0.65. Leaving the road is no collision: it is
  outside route lanes (datagen.monitor).
- RunningRedLightTest: the ego's tail crossing a stop line on red.
- RunningStopTest: crossing a stop sign's line without a full stop in the sign's zone.

`impact` tells the world the ego ran into something solid this tick, so it can stop the car there
(the physical answer our kinematic world otherwise lacks: without it the ego drives through walls).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from enum import Enum

import cv2
import numpy as np

from datagen.worlds.scenery import scenery
from expert.geometry import box_corners, boxes_corners, boxes_overlap, cross2, crosses_left_to_right
from expert.world import LaneKind, RoadMap, WorldView


class EventKind(str, Enum):
    COLLISION_VEHICLE = "collision_vehicle"
    COLLISION_WALKER = "collision_walker"
    COLLISION_LAYOUT = "collision_layout"  # a static object: scenery, cone, barrier, sign
    RED_LIGHT = "red_light"
    STOP_SIGN = "stop_sign"


COLLISIONS = (EventKind.COLLISION_VEHICLE, EventKind.COLLISION_WALKER, EventKind.COLLISION_LAYOUT)
# Scenario obstacles that are a car (or part of one): a vehicle collision, as a parked car is a
# vehicle actor in CARLA.
VEHICLE_OBSTACLES = ("parked_car", "door")


@dataclass(frozen=True)
class Event:
    kind: EventKind
    time: float
    step: int
    x: float  # ego centre when it happened
    y: float
    other: str  # the other party's id: actor, obstacle, scenery footprint, light, stop sign
    detail: str = ""


class DrivableArea:
    """Lanes and junctions rasterised once per map, so an off-road test is a few array lookups.
    `near` is the same grown by OutsideRouteLanesTest's allowance (0.5 m, the kerb): a centre
    outside it is outside the driving lanes."""

    ALLOWED_OUT = 0.5

    def __init__(self, roadmap: RoadMap, resolution: float = 0.2, margin: float = 30.0) -> None:
        xmin, ymin, xmax, ymax = roadmap.bounds
        self.origin = np.array([xmin - margin, ymin - margin])
        self._origin = (float(self.origin[0]), float(self.origin[1]))
        self.resolution = resolution
        w = int(np.ceil((xmax - xmin + 2 * margin) / resolution))
        h = int(np.ceil((ymax - ymin + 2 * margin) / resolution))
        self.mask = np.zeros((h, w), dtype=np.uint8)
        shift = 4  # sub-pixel precision for OpenCV's drawing
        scale = (1 << shift) / resolution
        for lane in roadmap.lanes.values():
            if lane.kind is LaneKind.DRIVING:
                pts = np.round((lane.centre - self.origin) * scale).astype(np.int32)
                thickness = max(1, int(round(lane.width / resolution)))
                cv2.polylines(
                    self.mask, [pts], False, 1, thickness=thickness, lineType=cv2.LINE_8, shift=shift
                )
        for junction in roadmap.junctions.values():
            pts = np.round((junction.polygon - self.origin) * scale).astype(np.int32)
            cv2.fillPoly(self.mask, [pts], 1, lineType=cv2.LINE_8, shift=shift)
        # Pixels within the allowance of a drivable one: the mask dilated by a disc of that radius.
        g = int(self.ALLOWED_OUT / resolution)
        yy, xx = np.mgrid[-g : g + 1, -g : g + 1]
        disc = (np.hypot(yy, xx) * resolution <= self.ALLOWED_OUT + 1e-9).astype(np.uint8)
        self.near = cv2.dilate(self.mask, disc)

    def covers(self, points: np.ndarray, near: bool = False) -> bool:
        """Whether every world point (N, 2) lies on a lane or in a junction (`near`: within the
        allowance of one). In plain floats: it is asked every tick, where numpy's per-call cost
        would be most of it."""
        return all(self.covers_point(x, y, near) for x, y in points.tolist())

    def covers_point(self, x: float, y: float, near: bool = False) -> bool:
        """`covers` for one point given as floats (the monitor's per-tick test of the ego's centre)."""
        ox, oy = self._origin
        mask = self.near if near else self.mask
        i, j = math.floor((x - ox) / self.resolution), math.floor((y - oy) / self.resolution)
        return 0 <= i < mask.shape[1] and 0 <= j < mask.shape[0] and bool(mask[j, i])


@functools.lru_cache(maxsize=4)
def drivable_area(roadmap: RoadMap) -> DrivableArea:
    return DrivableArea(roadmap)


class CollisionFilter:
    """CollisionTest's rule for which contacts count (COLLISION_RADIUS, MAX_ID_TIME, EPSILON)."""

    RADIUS_M = 5.0  # two collisions this close count as one
    SAME_ID_S = 5.0  # two with the same party this soon count as one
    EPSILON = 0.1  # m/s: a collision of a standing ego is not its fault

    def __init__(self) -> None:
        self.last_id: str | None = None
        self.last_time = 0.0
        self.last_xy: tuple[float, float] | None = None

    def tick(self, time: float, x: float, y: float) -> None:
        """Forget the last collision's place once the ego is 5 m from it, its party after 5 s."""
        if self.last_xy is not None and math.dist(self.last_xy, (x, y)) > self.RADIUS_M:
            self.last_xy = None
        if self.last_id is not None and time - self.last_time > self.SAME_ID_S:
            self.last_id = None

    def counts(self, other: str, time: float, x: float, y: float, speed: float, has_id: bool) -> bool:
        """Whether a contact with `other` now counts, remembering it if it does. Map scenery has no
        actor id in CARLA (id 0): only the place filter applies to it."""
        if other == self.last_id:
            return False
        if self.last_xy is not None and math.dist(self.last_xy, (x, y)) <= self.RADIUS_M:
            return False
        if speed < self.EPSILON:
            return False
        self.last_time, self.last_xy = time, (x, y)
        if has_id:
            self.last_id = other
        return True


class EventMonitor:
    """Watches one ego over one route; `check` once per tick after the world has moved."""

    FULL_STOP_SPEED = 0.1  # m/s, as CARLA's stop-sign test
    # RunningStopTest: the stop must happen while the ego is "affected": its waypoint or one up to
    # PROXIMITY_THRESHOLD (4 m) ahead inside the sign's trigger volume grown 1.2x, the ego's location
    # within 4 m of the volume's centre. Our maps have no trigger volumes: one STOP_TRIGGER_M long
    # on the lane, ending at the stop line, is assumed. So the ego's centre must stop between
    # 0.3 m past the line and 5.5 m before it.
    PROXIMITY_M = 4.0
    STOP_TRIGGER_M = 3.0
    TAIL = 0.8  # RunningRedLightTest: the tail point is 0.8 of the half length behind the centre

    def __init__(self, roadmap: RoadMap) -> None:
        self.roadmap = roadmap
        self.drivable = drivable_area(roadmap)
        self.scenery = scenery(roadmap)
        half = self.STOP_TRIGGER_M / 2
        self.stop_zone = (-(1.2 * half - half), min(half + self.PROXIMITY_M, 2.2 * half + self.PROXIMITY_M))
        lines = [
            (s.lane, s.a, s.b, light.id, False)
            for light in roadmap.traffic_lights.values()
            for s in light.stop_lines
        ]
        lines += [
            (sign.lane, sign.stop_line.a, sign.stop_line.b, sign.id, True)
            for sign in roadmap.stop_signs.values()
        ]
        self._line_lane = [ln[0] for ln in lines]
        self._line_a = np.array([ln[1] for ln in lines]).reshape(-1, 2)
        self._line_b = np.array([ln[2] for ln in lines]).reshape(-1, 2)
        self._line_owner = [ln[3] for ln in lines]
        self._line_is_sign = np.array([ln[4] for ln in lines], dtype=bool)
        # A move of a point can cross a line only if it ends within the line's half length plus
        # the move's length of the line's midpoint (+1 m against rounding): lines farther away are
        # not tested.
        self._line_mid = 0.5 * (self._line_a + self._line_b)
        self._line_reach = 0.5 * np.hypot(*(self._line_b - self._line_a).T) + 1.0
        # Direction of travel over each line: the lane's last segment.
        self._line_dir = np.array(
            [
                _unit(roadmap.lanes[lane].centre[-1] - roadmap.lanes[lane].centre[-2])
                for lane in self._line_lane
            ]
        ).reshape(-1, 2)
        self.reset()

    def reset(self) -> None:
        self._contacts: set[str] = set()
        self._filter = CollisionFilter()
        self.impact = False  # the ego ran into something solid on the last checked tick
        self.solid_contacts: list[str] = []  # the solid things it touched then
        self._stopped_at: set[int] = set()  # stop-sign lines where the ego has made its full stop
        self._prev: tuple[np.ndarray, np.ndarray] | None = None  # the last front and tail points
        self._obstacles: tuple = ((),)  # the obstacles, their corners, centres and radii (see check)

    def forget_contacts(self, ids: set[str]) -> None:
        """The world moved the ego back out of these (after an impact): they are no longer touched."""
        self._contacts -= ids

    def check(self, view: WorldView, route_roads: tuple[str, ...] = ()) -> list[Event]:
        ego = view.ego
        self.impact, self.solid_contacts = False, []
        if ego is None:
            return []
        events: list[Event] = []

        def emit(kind: EventKind, other: str, detail: str = "") -> None:
            events.append(Event(kind, view.time, view.step, ego.x, ego.y, other, detail))

        self._filter.tick(view.time, ego.x, ego.y)
        contacts = self._touching(view)
        for other, kind, detail, solid, has_id in contacts:
            if solid and other not in self._contacts:
                self.impact = True
            if self._filter.counts(other, view.time, ego.x, ego.y, ego.speed, has_id):
                emit(kind, other, detail)
        self._contacts = {c[0] for c in contacts}
        self.solid_contacts = [c[0] for c in contacts if c[3]]

        c, s, half = math.cos(ego.yaw), math.sin(ego.yaw), 0.5 * ego.length
        front = np.array([ego.x + half * c, ego.y + half * s])
        tail = np.array([ego.x - self.TAIL * half * c, ego.y - self.TAIL * half * s])
        if len(self._line_lane):
            self._check_lines(view, front, tail, route_roads, emit)
        self._prev = (front, tail)
        return events

    def _touching(self, view: WorldView) -> list[tuple[str, EventKind, str, bool, bool]]:
        """What the ego's box overlaps now: (id, collision kind, detail, whether it stops the ego,
        whether it has an actor id). Solid: static things, and vehicles ahead of the ego's centre
        (one that runs into the ego from behind does not stop it)."""
        ego = view.ego
        box = box_corners(ego.x, ego.y, ego.yaw, ego.length, ego.width)
        reach = 0.5 * np.hypot(ego.length, ego.width)
        heading = (math.cos(ego.yaw), math.sin(ego.yaw))
        out = []
        for actors, kind in (
            (view.vehicles, EventKind.COLLISION_VEHICLE),
            (view.walkers, EventKind.COLLISION_WALKER),
        ):
            if len(actors) == 0:
                continue
            d = actors.xy - (ego.x, ego.y)
            r = reach + 0.5 * np.hypot(actors.length, actors.width)
            idx = (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] <= r * r).nonzero()[0]
            if len(idx):
                corners = boxes_corners(
                    actors.xy[idx], actors.yaw[idx], actors.length[idx], actors.width[idx]
                )
                for i in idx[boxes_overlap(box, corners)].tolist():
                    ahead = kind is EventKind.COLLISION_VEHICLE and float(d[i] @ heading) > 0
                    out.append((actors.ids[i], kind, actors.kinds[i].value, ahead, True))
        if view.obstacles:
            if self._obstacles[0] != view.obstacles:  # they do not move: their corners once
                corners = np.stack([o.corners() for o in view.obstacles])
                centre = corners.mean(axis=1)
                radius = np.hypot(*(corners[:, 0] - centre).T)
                self._obstacles = (view.obstacles, corners, centre, radius)
            _, corners, centre, radius = self._obstacles
            near = (np.hypot(*(centre - (ego.x, ego.y)).T) <= reach + radius).nonzero()[0]
            for i in near[boxes_overlap(box, corners[near])].tolist() if len(near) else ():
                o = view.obstacles[i]
                kind = (
                    EventKind.COLLISION_VEHICLE if o.kind in VEHICLE_OBSTACLES else EventKind.COLLISION_LAYOUT
                )
                out.append((o.id, kind, o.kind, True, True))
        for k in self.scenery.touching(box, ego.x, ego.y):
            name = self.scenery.names[k]
            out.append((name, EventKind.COLLISION_LAYOUT, name.split(".")[1], True, False))
        return out

    def _check_lines(self, view: WorldView, front: np.ndarray, tail: np.ndarray, route_roads, emit) -> None:
        ego = view.ego
        if ego.speed < self.FULL_STOP_SPEED:
            centre = np.array([ego.x, ego.y])
            heading = np.array([np.cos(ego.yaw), np.sin(ego.yaw)])
            along = self._line_dir @ heading > 0.3  # driving over the line the way its lane runs
            mid = self._line_mid
            ahead = np.einsum("kd,kd->k", mid - centre, self._line_dir)
            lateral = np.abs(cross2(self._line_dir, mid - centre))
            near, far = self.stop_zone
            zone = self._line_is_sign & along & (ahead >= near) & (ahead <= far) & (lateral < 2.5)
            self._stopped_at.update(zone.nonzero()[0].tolist())
        if self._prev is None:
            return
        # Stop lines run from the lane's right edge to its left, so driving on crosses them left to
        # right. A stop sign is judged as the front crosses its line, a light as the tail does. The
        # lines either point can reach lie within a car's length more of the front's reach.
        move = math.dist(self._prev[0], front)
        near = (np.hypot(*(self._line_mid - front).T) <= self._line_reach + move + ego.length).nonzero()[0]
        if not len(near):
            return
        for point, prev, signs in ((front, self._prev[0], True), (tail, self._prev[1], False)):
            mine = near[self._line_is_sign[near] == signs]
            if len(mine):
                crossed = crosses_left_to_right(prev, point, self._line_a[mine], self._line_b[mine])
                for k in mine[crossed].tolist():
                    self._crossed(k, view, route_roads, emit)

    def _crossed(self, k: int, view: WorldView, route_roads, emit) -> None:
        lane, owner = self._line_lane[k], self._line_owner[k]
        if self._line_is_sign[k]:
            if k not in self._stopped_at:
                emit(EventKind.STOP_SIGN, owner, lane)
            self._stopped_at.discard(k)
            return
        road = self.roadmap.lanes[lane].road
        nxt = route_roads[route_roads.index(road) + 1] if road in route_roads[:-1] else None
        signal = view.lane_signal(lane, nxt)
        if signal is not None and signal.value == "r":
            emit(EventKind.RED_LIGHT, owner, lane)


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 0 else v
