"""A highway-env road network as the simulator-neutral `RoadMap`, so the expert, the route planner,
the event checks and the camera renderer read highway-env's lanes as they read SUMO's.

What maps to what:
- a highway-env road (the lanes between two nodes) is a road `"from>to"`; its lane `k` is the lane
  `"from>to>k"`. highway-env counts lanes from the left (for the driver), the RoadMap from the right,
  so `index` is `count - 1 - k` and the left neighbour of `k` is `k - 1`.
- centre lines are the lanes' own curves (`lane.position(s, 0)`), sampled densely where they bend,
  mirrored into the world frame (datagen.worlds.highway_frames); widths and speed limits are theirs.
- successors join a lane's end to the lanes that start there. highway-env switches a car to the
  closest lane of the next road, and some of its lanes end a few metres off the next one's start
  (the roundabout's entries and exits), so a lane counts as continuing onto a nearby start ahead of
  it, never onto one beside it (a lane that ends by merging sideways) nor back the way it came.
  Such a gap is paved as a small junction area of its own ("join:..."), no lane in it: highway-env's
  cars drive across it, so the camera draws it as road and leaving the road is not judged there.
- junctions: the roads inside the intersection become junction lanes of one junction, control
  "priority"; a turn whose highway-env `priority` is below the highest there `must_yield`. Traffic
  lights and stop signs do not exist in highway-env, so the map has none.
- very long roads (highway-v0's 10 km) are mapped over their first MAX_LANE_M: routes are a few
  hundred metres, and the renderer and the drivable-area raster scale with the map.
"""

from __future__ import annotations

import numpy as np

from datagen.worlds.highway_frames import mirror_xy
from expert.geometry import wrap_angle
from expert.world import Junction, Lane, LaneKind, RoadMap

MAX_LANE_M = 1500.0
STRAIGHT_STEP = 5.0  # metres between centre-line samples on straight lanes
CURVE_STEP = 1.0
JOIN_M = 8.0  # farthest a next lane may start from a lane's end and still continue it
JOIN_SIDEWAYS_M = 3.0  # ... and how far beside the end's heading (less than a lane width)
JOIN_MARGIN = 1.0  # metres the paved gap reaches beyond the lanes' edges: a car cuts across it at an angle
UTURN = 2.0  # radians: a next lane turned back by more than this is the opposite direction


def lane_id(index: tuple[str, str, int]) -> str:
    a, b, k = index
    return f"{a}>{b}>{k}"


def lane_index(lane: str) -> tuple[str, str, int]:
    """A RoadMap lane id back to highway-env's LaneIndex."""
    a, b, k = lane.split(">")
    return a, b, int(k)


def roadmap_from_network(network, name: str, junction: tuple[str, str] | None = None) -> RoadMap:
    """The RoadMap of a highway-env `RoadNetwork`; `junction` as in HighwayKind."""
    lanes = network.lanes_dict()
    inside = {
        idx
        for idx in lanes
        if junction is not None and idx[0].startswith(junction[0]) and idx[1].startswith(junction[1])
    }
    top = max((getattr(lanes[i], "priority", 0) for i in inside), default=0)
    successors = {idx: _successors(network, idx) for idx in lanes}
    predecessors: dict[tuple, list[str]] = {}
    for idx, succ in successors.items():
        for s in succ:
            predecessors.setdefault(lane_index(s), []).append(lane_id(idx))
    out: dict[str, Lane] = {}
    for idx, lane in lanes.items():
        a, b, k = idx
        count = len(network.graph[a][b])
        length = min(float(lane.length), MAX_LANE_M)
        out[lane_id(idx)] = Lane(
            id=lane_id(idx),
            road=f"{a}>{b}",
            index=count - 1 - k,
            kind=LaneKind.DRIVING,
            centre=_centre(lane, length),
            width=float(lane.width_at(0.0)),
            speed_limit=float(lane.speed_limit),
            length=length,
            successors=tuple(successors[idx]),
            predecessors=tuple(predecessors.get(idx, ())),
            left=lane_id((a, b, k - 1)) if k > 0 else None,
            right=lane_id((a, b, k + 1)) if k + 1 < count else None,
            junction="junction" if idx in inside else None,
            must_yield=idx in inside and getattr(lane, "priority", 0) < top,
        )
    junctions = {}
    for idx, succ in successors.items():
        for nxt in succ:
            quad = _join(network.get_lane(idx), network.get_lane(lane_index(nxt)))
            if quad is not None:
                junctions[f"join:{lane_id(idx)}:{nxt}"] = Junction(
                    f"join:{lane_id(idx)}:{nxt}", "priority", quad, tuple(quad.mean(axis=0))
                )
    if inside:
        pts = np.concatenate([out[lane_id(i)].centre for i in inside])
        junctions["junction"] = Junction("junction", "priority", _square(pts), tuple(pts.mean(axis=0)))
    pts = np.concatenate([ln.centre for ln in out.values()])
    (xmin, ymin), (xmax, ymax) = pts.min(axis=0), pts.max(axis=0)
    return RoadMap(
        name=name,
        lanes=out,
        junctions=junctions,
        traffic_lights={},
        stop_signs={},
        bounds=(float(xmin), float(ymin), float(xmax), float(ymax)),
    )


def _centre(lane, length: float) -> np.ndarray:
    step = STRAIGHT_STEP if type(lane).__name__ == "StraightLane" else CURVE_STEP
    s = np.append(np.arange(0.0, length, step), length)
    return mirror_xy(np.array([lane.position(float(v), 0.0) for v in s]))


def _successors(network, idx: tuple[str, str, int]) -> list[str]:
    lane = network.get_lane(idx)
    end, heading = lane.position(lane.length, 0.0), lane.heading_at(lane.length)
    forward = np.array([np.cos(heading), np.sin(heading)])
    out = []
    for nxt, others in network.graph.get(idx[1], {}).items():
        best = None
        for k, other in enumerate(others):
            rel = other.position(0.0, 0.0) - end
            ahead, beside = rel @ forward, abs(rel[0] * forward[1] - rel[1] * forward[0])
            turned = abs(wrap_angle(other.heading_at(0.0) - heading))
            if (
                turned > UTURN
                or np.hypot(*rel) > JOIN_M
                or (np.hypot(*rel) > 1.0 and (ahead < 0 or beside > JOIN_SIDEWAYS_M))
            ):
                continue
            if best is None or np.hypot(*rel) < best[0]:
                best = (np.hypot(*rel), k)
        if best is not None:
            out.append(lane_id((idx[1], nxt, best[1])))
    return out


def _join(lane, nxt) -> np.ndarray | None:
    """The quad between a lane's end and the start of the next one, where they do not meet."""
    if np.hypot(*(nxt.position(0.0, 0.0) - lane.position(lane.length, 0.0))) <= 1.0:
        return None
    a, b = lane.width_at(lane.length) / 2 + JOIN_MARGIN, nxt.width_at(0.0) / 2 + JOIN_MARGIN
    back = max(lane.length - JOIN_MARGIN * 3, 0.0)  # from a little before the end: a car cuts the corner
    quad = mirror_xy([lane.position(back, -a), lane.position(back, a), nxt.position(0.0, b),
                      nxt.position(0.0, -b)])  # fmt: skip
    x, y = quad.T
    area = 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    return quad if area > 0 else quad[::-1]


def _square(points: np.ndarray) -> np.ndarray:
    """The junction area: the square the turns through it span, counter-clockwise."""
    (x0, y0), (x1, y1) = points.min(axis=0), points.max(axis=0)
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
