"""From a sequence of roads to a lane-level `Route`: which lane on each road, the junction lanes
between them, lane changes blended in where the next road is reached from another lane, the
commands per point and the sparse target points.

Deterministic: the same map and roads give the same route, so a route file stores only the roads
and the start, and every run derives the rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from datagen.errors import InputError
from expert.roadgraph import connections, road_lanes, turn_of
from expert.route import ROUTE_SPACING, Command, Route
from expert.world import RoadMap

LANE_CHANGE_LENGTH = 30.0  # metres over which a route lane change is blended, at least...
LANE_CHANGE_TIME = 2.5  # ...or this many seconds at the lane's limit (a highway change is longer)
LANE_CHANGE_END_GAP = 10.0  # the change completes this far before the lane's end
TARGET_SPACING = 200.0  # Leaderboard 2.0: target points at most this far apart


@dataclass(frozen=True)
class _Piece:
    points: np.ndarray
    lane: str
    command: Command


def plan_route(
    roadmap: RoadMap,
    roads: tuple[str, ...],
    start_lane: str,
    start_s: float = 0.0,
    end_s: float | None = None,
    source: str = "route",
) -> Route:
    """The Route along `roads` from `start_s` on `start_lane` to `end_s` on the last road's lane.

    Raises InputError (naming `source`) when the roads do not connect or the lane is not on them.
    """
    if start_lane not in roadmap.lanes or roadmap.lanes[start_lane].road != roads[0]:
        raise InputError(f"{source}: start lane {start_lane!r} is not a lane of the first road {roads[0]!r}")
    unknown = [r for r in roads if not road_lanes(roadmap, r)]
    if unknown:
        raise InputError(f"{source}: road {unknown[0]!r} is not a driving road of map {roadmap.name}")
    pieces: list[_Piece] = []
    current = start_lane
    for road, nxt in zip(roads, roads[1:], strict=False):
        options = connections(roadmap, road, nxt)
        if not options:
            raise InputError(f"{source}: road {road!r} does not connect to {nxt!r}")
        target = current if current in options else _nearest_lane(roadmap, current, options)
        pieces += _along_road(roadmap, current, target)
        chain, to_lane = options[target]
        turn = turn_of(roadmap, target, to_lane)
        pieces += [_Piece(roadmap.lanes[v].centre, v, turn) for v in chain]
        current = to_lane
    pieces.append(_Piece(roadmap.lanes[current].centre, current, Command.FOLLOW_LANE))
    return _assemble(roadmap, pieces, start_s, end_s, source)


def _nearest_lane(roadmap: RoadMap, current: str, options: dict) -> str:
    index = roadmap.lanes[current].index
    return min(options, key=lambda lid: (abs(roadmap.lanes[lid].index - index), roadmap.lanes[lid].index))


def _along_road(roadmap: RoadMap, current: str, target: str) -> list[_Piece]:
    """The stretch of one road, with a blended lane change from `current` to `target` if they differ."""
    lane = roadmap.lanes[current]
    if current == target:
        return [_Piece(lane.centre, current, Command.FOLLOW_LANE)]
    other = roadmap.lanes[target]
    n = max(2, int(np.ceil(lane.length / ROUTE_SPACING)) + 1)
    u = np.linspace(0.0, 1.0, n)
    a, b = _resample_fraction(lane.centre, u), _resample_fraction(other.centre, u)
    blend = max(LANE_CHANGE_LENGTH, LANE_CHANGE_TIME * lane.speed_limit)
    change = min(blend, 0.6 * lane.length) / max(lane.length, 1e-6)
    u1 = max(change, 1.0 - LANE_CHANGE_END_GAP / max(lane.length, 1e-6))
    u0 = u1 - change
    w = np.clip((u - u0) / max(u1 - u0, 1e-9), 0.0, 1.0)
    w = w * w * (3 - 2 * w)  # smoothstep: no kink where the change starts and ends
    points = a + w[:, None] * (b - a)
    command = Command.CHANGE_LANE_LEFT if other.index > lane.index else Command.CHANGE_LANE_RIGHT
    i0, i1 = int(np.searchsorted(u, u0)), int(np.searchsorted(u, u1))
    return [
        _Piece(points[: i0 + 1], current, Command.FOLLOW_LANE),
        _Piece(points[i0 : i1 + 1], target, command),
        _Piece(points[i1:], target, Command.FOLLOW_LANE),
    ]


def _resample_fraction(line: np.ndarray, u: np.ndarray) -> np.ndarray:
    seg = np.hypot(*np.diff(line, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = u * cum[-1]
    return np.stack([np.interp(s, cum, line[:, 0]), np.interp(s, cum, line[:, 1])], axis=1)


def _assemble(
    roadmap: RoadMap, pieces: list[_Piece], start_s: float, end_s: float | None, source: str
) -> Route:
    pts, owner = [], []
    for k, piece in enumerate(pieces):
        for p in piece.points:
            if pts and np.hypot(*(p - pts[-1])) < 1e-3:
                continue
            pts.append(p)
            owner.append(k)
    points = np.array(pts)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(points, axis=0).T))])
    first_lane = roadmap.lanes[pieces[0].lane]
    last_lane = roadmap.lanes[pieces[-1].lane]
    begin = float(start_s)
    finish = cum[-1] - last_lane.length + (last_lane.length if end_s is None else float(end_s))
    if not 0.0 <= begin < first_lane.length:
        raise InputError(
            f"{source}: start_s {begin:g} is outside lane {first_lane.id} (0..{first_lane.length:.1f})"
        )
    if not begin < finish <= cum[-1] + 1e-6:
        raise InputError(f"{source}: end_s {end_s} is outside the last lane {last_lane.id}")
    grid = np.arange(begin, finish + 1e-9, ROUTE_SPACING)
    xy = np.stack([np.interp(grid, cum, points[:, 0]), np.interp(grid, cum, points[:, 1])], axis=1)
    # A segment belongs to the piece that added its far end (a piece's first point is often dropped
    # as the duplicate of the previous piece's last).
    seg_end = np.clip(np.searchsorted(cum, grid, side="right"), 1, len(owner) - 1)
    lanes = tuple(pieces[owner[i]].lane for i in seg_end)
    commands = tuple(pieces[owner[i]].command for i in seg_end)
    s = grid - begin
    return Route(xy, s, lanes, commands, *_target_points(xy, s, commands))


def _target_points(xy: np.ndarray, s: np.ndarray, commands) -> tuple[np.ndarray, np.ndarray]:
    """Sparse targets as Leaderboard 2.0 gives them: where each junction passage ends, the route's
    end, and between them no more than TARGET_SPACING apart."""
    turning = np.array([c in (Command.LEFT, Command.RIGHT, Command.STRAIGHT) for c in commands])
    exits = np.flatnonzero(turning[:-1] & ~turning[1:]) + 1
    keys = sorted({*s[exits].tolist(), float(s[-1])})
    targets, last = [], 0.0
    for key in keys:
        gaps = int(np.ceil((key - last) / TARGET_SPACING))
        targets += [last + (key - last) * (k + 1) / gaps for k in range(gaps)]
        last = key
    ts = np.array(targets)
    return np.stack([np.interp(ts, s, xy[:, 0]), np.interp(ts, s, xy[:, 1])], axis=1), ts
