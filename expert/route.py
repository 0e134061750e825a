"""The route the ego is asked to drive, in the simulator-neutral form the expert and the agent read.

A route is a dense centre line (every ROUTE_SPACING metres, lane changes already blended in) with,
per point, the lane it lies on and the high-level command that applies there, plus the sparse target
points Leaderboard 2.0 gives an agent (at junction decisions, at most 200 m apart).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from expert.geometry import crosses_left_to_right
from expert.world import LaneKind, RoadMap

ROUTE_SPACING = 0.5  # metres between route points; the expert densifies further where it needs to


class Command(str, Enum):
    """High-level navigation commands (the CARLA/Leaderboard set)."""

    LEFT = "left"
    RIGHT = "right"
    STRAIGHT = "straight"
    FOLLOW_LANE = "follow_lane"
    CHANGE_LANE_LEFT = "change_lane_left"
    CHANGE_LANE_RIGHT = "change_lane_right"


@dataclass(frozen=True, eq=False)
class Route:
    """points (N, 2) world frame; s (N,) arc length; lanes[i] and commands[i] per point."""

    points: np.ndarray
    s: np.ndarray
    lanes: tuple[str, ...]
    commands: tuple[Command, ...]
    target_points: np.ndarray  # (K, 2)
    target_s: np.ndarray  # (K,) arc length of each target point
    # The last `project` query and its answer: the episode and the expert project the same ego
    # position every tick.
    _last: list = field(default_factory=lambda: [None, None], init=False, repr=False, compare=False)

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def index_at(self, s: float) -> int:
        return min(max(int(np.searchsorted(self.s, s)), 0), len(self.s) - 1)

    def point_at(self, s: float) -> np.ndarray:
        """The point at arc length s (linear between route points, clamped to the ends)."""
        return np.array([np.interp(s, self.s, self.points[:, 0]), np.interp(s, self.s, self.points[:, 1])])

    def heading_at(self, s: float) -> float:
        i = min(self.index_at(s), len(self.s) - 2)
        d = self.points[i + 1] - self.points[max(i, 0)]
        return float(np.arctan2(d[1], d[0]))

    def lane_at(self, s: float) -> str:
        return self.lanes[self.index_at(s)]

    def command_at(self, s: float) -> Command:
        return self.commands[self.index_at(s)]

    def project(self, xy, hint: float | None = None, window: float = 30.0) -> tuple[float, float]:
        """Arc length of the route point nearest to xy and the signed lateral offset (left positive).

        With `hint` (the last known s) only a window around it is searched, which keeps a tick cheap
        and stops a route that passes the same place twice from jumping between its passes.
        """
        key = (float(xy[0]), float(xy[1]), hint, window)
        if self._last[0] == key:
            return self._last[1]
        lo, hi = 0, len(self.s)
        if hint is not None:
            lo = max(0, int(np.searchsorted(self.s, hint - window)))
            hi = min(len(self.s), int(np.searchsorted(self.s, hint + window)) + 1)
        d = self.points[lo:hi] - np.asarray(xy)
        d2 = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]  # ufuncs: a reduction's Python overhead is most of it
        i = lo + int(np.argmin(d2))
        j = min(i, len(self.s) - 2)
        seg = self.points[j + 1] - self.points[j]
        seg_len = float(np.hypot(*seg)) or 1.0
        rel = np.asarray(xy) - self.points[j]
        t = min(max(float(rel @ seg) / seg_len**2, 0.0), 1.0)
        lateral = float((seg[0] * rel[1] - seg[1] * rel[0]) / seg_len)
        self._last[:] = key, (float(self.s[j] + t * seg_len), lateral)
        return self._last[1]

    def next_target_points(self, s: float, count: int = 2) -> np.ndarray:
        """The next `count` target points ahead of s (the last one repeated at the route's end)."""
        k = int(np.searchsorted(self.target_s, s, side="right"))
        idx = np.minimum(np.arange(k, k + count), len(self.target_s) - 1)
        return self.target_points[idx]


@dataclass(frozen=True)
class JunctionPassage:
    """Where a route goes through a junction: entering at `s_in` (the stop line), leaving at `s_out`."""

    junction: str
    s_in: float
    s_out: float
    entry_lane: str  # the incoming lane, which owns the stop line
    via_lane: str  # the first junction lane
    exit_lane: str
    command: Command


def junction_passages(route: Route, roadmap: RoadMap) -> list[JunctionPassage]:
    """Every junction the route goes through, in order."""
    passages = []
    i, n = 0, len(route.lanes)
    while i < n:
        lane = roadmap.lanes[route.lanes[i]]
        if lane.junction is None:
            i += 1
            continue
        j = i
        while j < n and roadmap.lanes[route.lanes[j]].junction == lane.junction:
            j += 1
        if i > 0 and j < n:
            passages.append(
                JunctionPassage(
                    junction=lane.junction,
                    s_in=float(route.s[i - 1]),
                    s_out=float(route.s[j]),
                    entry_lane=route.lanes[i - 1],
                    via_lane=route.lanes[i],
                    exit_lane=route.lanes[j],
                    command=route.commands[i],
                )
            )
        i = j
    return passages


def route_crossings(route: Route, roadmap: RoadMap) -> list[tuple[float, str]]:
    """(route s, crossing lane) wherever the route runs over a crosswalk, in order."""
    a, b = route.points[:-1], route.points[1:]
    out = []
    for lane in roadmap.lanes.values():
        if lane.kind is not LaneKind.CROSSING:
            continue
        c0, c1 = lane.centre[0], lane.centre[-1]
        hit = (crosses_left_to_right(c0, c1, a, b) | crosses_left_to_right(c1, c0, a, b)).nonzero()[0]
        out += [(float(route.s[i]), lane.id) for i in hit[:1]]
    return sorted(out)
