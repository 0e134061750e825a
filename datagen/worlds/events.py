"""Our own infraction checks on the ego, because SUMO's miss some (off-network obstacles, anything
while the ego is off the road) and know nothing of stop signs being obeyed.

Each check reports the onset of an event once: a collision when contact with a party begins, a
layout collision when the ego leaves the drivable area, a red light or a stop sign when the ego's
front crosses the stop line. The scorer multiplies penalties per event, so counting a long contact
as many events would be wrong.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from enum import Enum

import cv2
import numpy as np

from expert.geometry import box_corners, boxes_corners, boxes_overlap, cross2, crosses_left_to_right
from expert.world import LaneKind, RoadMap, WorldView


class EventKind(str, Enum):
    COLLISION_VEHICLE = "collision_vehicle"
    COLLISION_WALKER = "collision_walker"
    COLLISION_LAYOUT = "collision_layout"  # a static obstacle, or leaving the drivable area
    RED_LIGHT = "red_light"
    STOP_SIGN = "stop_sign"


@dataclass(frozen=True)
class Event:
    kind: EventKind
    time: float
    step: int
    x: float  # ego centre when it happened
    y: float
    other: str  # the other party's id: actor, obstacle, light, stop sign; "" for leaving the road
    detail: str = ""


class DrivableArea:
    """Lanes and junctions rasterised once per map, so an off-road test is a few array lookups."""

    def __init__(self, roadmap: RoadMap, resolution: float = 0.2, margin: float = 30.0) -> None:
        xmin, ymin, xmax, ymax = roadmap.bounds
        self.origin = np.array([xmin - margin, ymin - margin])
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

    def covers(self, points: np.ndarray) -> bool:
        """Whether every world point (N, 2) lies on a lane or in a junction. In plain floats: it is
        asked of the ego's four corners every tick, where numpy's per-call cost would be most of it."""
        (ox, oy), res = self.origin.tolist(), self.resolution
        h, w = self.mask.shape
        for x, y in points.tolist():
            i, j = math.floor((x - ox) / res), math.floor((y - oy) / res)
            if not (0 <= i < w and 0 <= j < h and self.mask[j, i]):
                return False
        return True


@functools.lru_cache(maxsize=4)
def drivable_area(roadmap: RoadMap) -> DrivableArea:
    return DrivableArea(roadmap)


class EventMonitor:
    """Watches one ego over one route; `check` once per tick after the world has moved."""

    OFFROAD_TOLERANCE = 0.3  # metres a footprint corner may stick out before it counts
    FULL_STOP_SPEED = 0.1  # m/s, as CARLA's stop-sign test
    STOP_ZONE = 8.0  # metres before a stop line in which the full stop must happen

    def __init__(self, roadmap: RoadMap) -> None:
        self.roadmap = roadmap
        self.drivable = drivable_area(roadmap)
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
        # A move of the front can cross a line only if it ends within the line's half length plus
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
        self._offroad = False
        self._stopped_at: set[int] = set()  # stop-sign lines where the ego has made its full stop
        self._prev_front: np.ndarray | None = None
        self._obstacles: tuple = ((),)  # the obstacles, their corners, centres and radii (see check)

    def check(self, view: WorldView, route_roads: tuple[str, ...] = ()) -> list[Event]:
        ego = view.ego
        if ego is None:
            return []
        events: list[Event] = []

        def emit(kind: EventKind, other: str, detail: str = "") -> None:
            events.append(Event(kind, view.time, view.step, ego.x, ego.y, other, detail))

        box = box_corners(ego.x, ego.y, ego.yaw, ego.length, ego.width)
        reach = 0.5 * np.hypot(ego.length, ego.width)
        contacts = set()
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
                for i in idx[boxes_overlap(box, corners)]:
                    contacts.add(actors.ids[i])
                    if actors.ids[i] not in self._contacts:
                        emit(kind, actors.ids[i], actors.kinds[i].value)
        if view.obstacles:
            if self._obstacles[0] != view.obstacles:  # they do not move: their corners once
                corners = np.stack([o.corners() for o in view.obstacles])
                centre = corners.mean(axis=1)
                radius = np.hypot(*(corners[:, 0] - centre).T)
                self._obstacles = (view.obstacles, corners, centre, radius)
            _, corners, centre, radius = self._obstacles
            near = (np.hypot(*(centre - (ego.x, ego.y)).T) <= reach + radius).nonzero()[0]
            for i in near[boxes_overlap(box, corners[near])] if len(near) else ():
                obstacle = view.obstacles[i]
                contacts.add(obstacle.id)
                if obstacle.id not in self._contacts:
                    emit(EventKind.COLLISION_LAYOUT, obstacle.id, obstacle.kind)
        self._contacts = contacts

        tol = 2 * self.OFFROAD_TOLERANCE
        inner = box_corners(ego.x, ego.y, ego.yaw, ego.length - tol, ego.width - tol)
        offroad = not self.drivable.covers(inner)
        if offroad and not self._offroad:
            emit(EventKind.COLLISION_LAYOUT, "", "left the drivable area")
        self._offroad = offroad

        half = 0.5 * ego.length
        front = np.array([ego.x + half * math.cos(ego.yaw), ego.y + half * math.sin(ego.yaw)])
        if len(self._line_lane):
            self._check_lines(view, front, route_roads, emit)
        self._prev_front = front
        return events

    def _check_lines(self, view: WorldView, front: np.ndarray, route_roads, emit) -> None:
        ego = view.ego
        if ego.speed < self.FULL_STOP_SPEED:
            heading = np.array([np.cos(ego.yaw), np.sin(ego.yaw)])
            along = self._line_dir @ heading > 0.3  # driving over the line the way its lane runs
            mid = self._line_mid
            ahead = np.einsum("kd,kd->k", mid - front, self._line_dir)
            lateral = np.abs(cross2(self._line_dir, mid - front))
            zone = self._line_is_sign & along & (ahead >= -0.5) & (ahead <= self.STOP_ZONE) & (lateral < 2.5)
            self._stopped_at.update(zone.nonzero()[0].tolist())
        if self._prev_front is None:
            return
        # Stop lines run from the lane's right edge to its left, so driving on crosses them left to right.
        move = math.dist(self._prev_front, front)
        near = (np.hypot(*(self._line_mid - front).T) <= self._line_reach + move).nonzero()[0]
        if not len(near):
            return
        crossed = crosses_left_to_right(self._prev_front, front, self._line_a[near], self._line_b[near])
        for k in near[crossed].tolist():
            lane, owner = self._line_lane[k], self._line_owner[k]
            if self._line_is_sign[k]:
                if k not in self._stopped_at:
                    emit(EventKind.STOP_SIGN, owner, lane)
                self._stopped_at.discard(k)
            else:
                road = self.roadmap.lanes[lane].road
                nxt = route_roads[route_roads.index(road) + 1] if road in route_roads[:-1] else None
                signal = view.lane_signal(lane, nxt)
                if signal is not None and signal.value == "r":
                    emit(EventKind.RED_LIGHT, owner, lane)


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 0 else v
