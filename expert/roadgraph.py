"""Queries on the road graph of a `RoadMap`: which roads follow which, through which lanes, with which
turn, how each road enters a junction, and where a route changes lanes.

The route planner, the scenarios and the expert all ask these questions, so they live here, beside
the map they read (`expert.world`), and every package above imports them from here.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from expert.geometry import point_along, wrap_angle
from expert.route import Command, Route
from expert.world import LaneKind, RoadMap

TURN_DEG = 30.0  # heading change through a junction beyond which it is a turn


@dataclass(frozen=True)
class Approach:
    """How one road enters a junction: the end of its lane's centre line (the stop line), the unit
    heading there, and whether it has priority (any of its movements does not give way)."""

    end: np.ndarray
    heading: np.ndarray
    priority: bool


def _driving_lanes(roadmap: RoadMap, road: str) -> list[str]:
    """Driving lanes of a road, in the map's order."""
    return [ln.id for ln in roadmap.lanes.values() if ln.road == road and ln.kind is LaneKind.DRIVING]


def road_lanes(roadmap: RoadMap, road: str) -> list[str]:
    """Driving lanes of a road, right-most first."""
    return sorted(_driving_lanes(roadmap, road), key=lambda lid: roadmap.lanes[lid].index)


def turn_of(roadmap: RoadMap, from_lane: str, to_lane: str) -> Command:
    """The command for going from the end of `from_lane` onto `to_lane`: left, right or straight."""
    a, b = roadmap.lanes[from_lane].centre, roadmap.lanes[to_lane].centre
    h_in = np.arctan2(*(a[-1] - a[-2])[::-1])
    h_out = np.arctan2(*(b[1] - b[0])[::-1])
    delta = np.degrees(wrap_angle(h_out - h_in))
    if delta > TURN_DEG:
        return Command.LEFT
    if delta < -TURN_DEG:
        return Command.RIGHT
    return Command.STRAIGHT


def next_roads(roadmap: RoadMap, road: str) -> dict[str, Command]:
    """Roads reachable from `road` through the junction at its end -> the turn that takes."""
    out = {}
    for lane_id in _driving_lanes(roadmap, road):
        for first in roadmap.lanes[lane_id].successors:
            lane = roadmap.lanes[first]
            while lane.junction is not None and lane.successors:
                lane = roadmap.lanes[lane.successors[0]]
            if lane.junction is None and lane.kind is LaneKind.DRIVING and lane.road not in out:
                out[lane.road] = turn_of(roadmap, lane_id, lane.id)
    return out


def connections(roadmap: RoadMap, road: str, nxt: str) -> dict[str, tuple[tuple[str, ...], str]]:
    """Lanes of `road` that lead onto `nxt`: lane -> (junction lanes passed, lane reached)."""
    options = {}
    for lane_id in road_lanes(roadmap, road):
        for first in roadmap.lanes[lane_id].successors:
            chain, lane = [], roadmap.lanes[first]
            while lane.junction is not None and lane.kind is LaneKind.DRIVING:
                chain.append(lane.id)
                if not lane.successors:
                    break
                lane = roadmap.lanes[lane.successors[0]]
            if lane.road == nxt and lane.kind is LaneKind.DRIVING and lane_id not in options:
                options[lane_id] = (tuple(chain), lane.id)
    return options


def reverse_road(roadmap: RoadMap, road: str) -> str | None:
    """The road running the other way between the same junctions (two-way streets), if any."""
    lanes = _driving_lanes(roadmap, road)
    if not lanes:
        return None
    first = roadmap.lanes[lanes[0]]
    start, end = first.centre[0], first.centre[-1]
    best, best_d = None, 15.0
    for other in roadmap.lanes.values():
        if other.road == road or other.junction or other.kind is not LaneKind.DRIVING:
            continue
        d = np.hypot(*(other.centre[0] - end)) + np.hypot(*(other.centre[-1] - start))
        if d < best_d:
            best, best_d = other.road, d
    return best


def approaches(roadmap: RoadMap, junction: str) -> dict[str, Approach]:
    """Every road entering `junction` -> how it enters (from its first lane that leads into it)."""
    out: dict[str, Approach] = {}
    for lane in roadmap.lanes.values():
        if lane.junction is not None or lane.kind is not LaneKind.DRIVING:
            continue
        vias = [roadmap.lanes[v] for v in lane.successors if roadmap.lanes[v].junction == junction]
        if not vias:
            continue
        priority = any(not v.must_yield for v in vias)
        if lane.road in out:
            old = out[lane.road]
            out[lane.road] = Approach(old.end, old.heading, old.priority or priority)
        else:
            d = lane.centre[-1] - lane.centre[-2]
            out[lane.road] = Approach(lane.centre[-1], d / max(np.hypot(*d), 1e-9), priority)
    return out


def lane_position(roadmap: RoadMap, lane_id: str, xy) -> float:
    """Arc length along a lane of the point nearest to xy."""
    line = roadmap.lanes[lane_id].centre
    seg = np.diff(line, axis=0)
    lengths = np.hypot(*seg.T)
    rel = np.asarray(xy) - line[:-1]
    t = np.clip(np.einsum("kd,kd->k", rel, seg) / np.maximum(lengths**2, 1e-9), 0.0, 1.0)
    d = np.hypot(*(line[:-1] + t[:, None] * seg - xy).T)
    k = int(np.argmin(d))
    return float(lengths[:k].sum() + t[k] * lengths[k])


def pose_on_lane(
    roadmap: RoadMap, lane_id: str, s: float, lateral: float = 0.0
) -> tuple[float, float, float]:
    """World (x, y, yaw) at `s` metres along a lane, shifted `lateral` metres to its left."""
    (x, y), yaw = point_along(roadmap.lanes[lane_id].centre, s)
    return float(x - lateral * np.sin(yaw)), float(y + lateral * np.cos(yaw)), yaw


class LaneChange(NamedTuple):
    """A lane change the route blends in: where it starts and ends (route arc length), the side
    (+1 left, -1 right) and how far across it moves the ego (metres: a lane's width per lane; 0
    where the change is under way at the route's start, which the merge check then takes as one
    lane)."""

    start: float
    end: float
    side: int
    shift: float


def lane_changes(route: Route, roadmap: RoadMap) -> list[LaneChange]:
    """Every lane change the route blends in, in route order. The shift is measured from the lane
    left to the change's end, so it holds on a curve as on a straight."""
    sides = {Command.CHANGE_LANE_LEFT: 1, Command.CHANGE_LANE_RIGHT: -1}
    spans = []
    for i, command in enumerate(route.commands):
        if command in sides and (i == 0 or route.commands[i - 1] != command):
            spans.append([i, i, sides[command]])
        if command in sides:
            spans[-1][1] = i
    out = []
    for i0, i1, side in spans:
        shift = 0.0  # under way where the route starts: the lane it leaves is not on the route
        if i0 > 0:
            from_lane, end = route.lanes[i0 - 1], route.points[i1]
            x, y, _ = pose_on_lane(roadmap, from_lane, lane_position(roadmap, from_lane, end))
            shift = float(np.hypot(end[0] - x, end[1] - y))
        out.append(LaneChange(float(route.s[i0]), float(route.s[i1]), side, shift))
    return out
