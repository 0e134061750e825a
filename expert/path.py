"""The route as the expert drives it: densified once, with its heading, normals, curve speeds and
limits per point, and the (possibly swerved) path at any arc lengths."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from expert.config import SpeedConfig
from expert.route import Route
from expert.world import RoadMap

if TYPE_CHECKING:
    from expert.swerve import Swerve

DENSE = 0.1  # metres between points of the dense path
CURVATURE_WINDOW = 1.0  # metres each side over which the curvature is averaged


class DensePath:
    def __init__(self, route: Route, roadmap: RoadMap, cfg: SpeedConfig) -> None:
        self.route = route
        self.s = np.arange(0.0, route.length + 1e-9, DENSE)
        self.xy = np.stack(
            [np.interp(self.s, route.s, route.points[:, 0]), np.interp(self.s, route.s, route.points[:, 1])],
            1,
        )
        d = np.gradient(self.xy, axis=0)
        self.yaw = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        self.normal = np.stack([-np.sin(self.yaw), np.cos(self.yaw)], axis=1)
        # Curvature from the heading change over +-CURVATURE_WINDOW, and the speed a curve allows.
        k = int(CURVATURE_WINDOW / DENSE)
        curvature = np.abs(np.gradient(self.yaw, DENSE))
        curvature = np.convolve(curvature, np.ones(2 * k + 1) / (2 * k + 1), mode="same")
        self.v_curve = np.sqrt(cfg.lateral_accel / np.maximum(curvature, 1e-4))
        # The most speed at each point that still brakes in time (at curve_decel) for every curve
        # ahead: min over j >= k of v_curve_j^2 + 2 b (s_j - s_k), a reversed running minimum.
        b = cfg.curve_decel
        ahead = np.minimum.accumulate((self.v_curve**2 + 2.0 * b * self.s)[::-1])[::-1]
        self.envelope = np.sqrt(np.maximum(ahead - 2.0 * b * self.s, 0.0))
        # The road's speed limit along the route (junction lanes carry the limit of the road before).
        limits = []
        last = cfg.default_limit
        for lane_id in route.lanes:
            lane = roadmap.lanes[lane_id]
            if lane.junction is None:
                last = lane.speed_limit
            limits.append(last)
        self.limit = np.interp(self.s, route.s, np.array(limits))
        # The expert's cruise with nobody about: a share of the limit, at most its top speed.
        self.cruise = np.minimum(cfg.speed_factor * self.limit, cfg.max_speed)

    def index(self, s) -> np.ndarray | int:
        """The dense path's point nearest to route arc length(s) `s`."""
        if isinstance(s, float):  # one position (half the calls): plain floats, the same rounding
            return min(max(round(s / DENSE), 0), len(self.s) - 1)
        # Bare ufuncs: np.clip and np.round cost more in Python-level checks than the work here.
        return np.minimum(np.maximum(np.rint(np.asarray(s) / DENSE).astype(int), 0), len(self.s) - 1)

    def at(self, s: np.ndarray, swerve: Swerve | None = None) -> np.ndarray:
        """World points of the path at route arc lengths s, shifted by `swerve` where it is committed."""
        i = self.index(s)
        xy = self.xy[i]
        if swerve is not None and swerve.committed:
            xy = xy + swerve.offset(np.asarray(s))[:, None] * self.normal[i]
        return xy
