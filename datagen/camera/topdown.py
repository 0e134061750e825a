"""A top-down debug view of a WorldView: the map, the actors, the signals. North is up.

This is the picture for a human checking what the world holds (the demo writes one, `drivebuckets
view` puts it beside the camera); the model never sees it. By default the whole map; with
`window` a square of that many metres centred on the ego. World-frame overlays (the route, the
expert's path, the waypoints) can be drawn on top.
"""

from __future__ import annotations

import cv2
import numpy as np

from expert.geometry import boxes_corners
from expert.world import ActorKind, LaneKind, WorldView

# BGR colours
GROUND = (64, 84, 60)
ROAD = (70, 70, 70)
SIDEWALK = (150, 150, 145)
CROSSING = (230, 230, 230)
EGO = (40, 200, 255)
VEHICLE = (200, 140, 60)
EMERGENCY = (60, 60, 230)
WALKER = (80, 80, 255)
SIGNAL = {
    "r": (40, 40, 230),
    "y": (40, 210, 240),
    "g": (80, 200, 80),
    "G": (40, 230, 40),
    "o": (120, 120, 120),
}
STOP_SIGN = (30, 30, 200)
ROUTE = (230, 170, 40)
PATH = (230, 60, 230)
WAYPOINT = (40, 230, 250)


def render_topdown(
    view: WorldView,
    pixels_per_metre: float = 1.5,
    margin: float = 10.0,
    *,
    window: float | None = None,
    route: np.ndarray | None = None,
    path: np.ndarray | None = None,
    waypoints: np.ndarray | None = None,
) -> np.ndarray:
    """A BGR image of the whole map at `pixels_per_metre`, or with `window` (metres) of the square
    of that side centred on the ego (on the map's centre without an ego).

    `route` and `path` are world-frame polylines (N, 2), drawn as lines; `waypoints` world-frame
    points (N, 2), drawn as dots. Labels in the ego frame go through the ego pose first.
    """
    origin, w, h = _canvas(view, pixels_per_metre, margin, window)
    img = np.full((h, w, 3), GROUND, dtype=np.uint8)

    def px(points: np.ndarray) -> np.ndarray:
        p = (np.asarray(points, dtype=float) - origin) * (pixels_per_metre, -pixels_per_metre)
        return np.round(p * 16).astype(np.int32)  # 4 bits of sub-pixel precision

    def width(metres: float) -> int:
        return max(1, int(round(metres * pixels_per_metre)))

    lanes = view.map.lanes.values()
    for j in view.map.junctions.values():
        cv2.fillPoly(img, [px(j.polygon)], ROAD, cv2.LINE_AA, shift=4)
    for kind, colour in (
        (LaneKind.WALKINGAREA, SIDEWALK),
        (LaneKind.SIDEWALK, SIDEWALK),
        (LaneKind.DRIVING, ROAD),
    ):
        for lane in lanes:
            if lane.kind is kind:
                cv2.polylines(img, [px(lane.centre)], False, colour, width(lane.width), cv2.LINE_AA, shift=4)
    for lane in lanes:
        if lane.kind is LaneKind.CROSSING:
            cv2.polylines(img, [px(lane.centre)], False, CROSSING, width(lane.width), cv2.LINE_AA, shift=4)

    for light in view.map.traffic_lights.values():
        for line in light.stop_lines:
            state = view.lane_signal(line.lane)
            colour = SIGNAL[state.value] if state else SIGNAL["o"]
            cv2.line(img, *px([line.a, line.b]), colour, width(0.8), cv2.LINE_AA, shift=4)
    for sign in view.map.stop_signs.values():
        cv2.line(img, *px([sign.stop_line.a, sign.stop_line.b]), STOP_SIGN, width(0.5), cv2.LINE_AA, shift=4)

    actors = view.vehicles
    if len(actors):
        boxes = boxes_corners(actors.xy, actors.yaw, actors.length, actors.width)
        colours = [EMERGENCY if k is ActorKind.EMERGENCY else VEHICLE for k in actors.kinds]
        for box, colour in zip(boxes, colours, strict=True):
            cv2.fillPoly(img, [px(box)], colour, cv2.LINE_AA, shift=4)
    for xy in view.walkers.xy:
        cv2.circle(img, tuple(px(xy)), max(2, width(0.6)) << 4, WALKER, -1, cv2.LINE_AA, shift=4)
    for obstacle in view.obstacles:
        cv2.fillPoly(img, [px(obstacle.corners())], (0, 140, 255), cv2.LINE_AA, shift=4)
    if view.ego is not None:
        cv2.fillPoly(img, [px(view.ego.corners())], EGO, cv2.LINE_AA, shift=4)
    for line, colour in ((route, ROUTE), (path, PATH)):
        if line is not None and len(line) >= 2:
            cv2.polylines(img, [px(np.asarray(line)[:, :2])], False, colour, width(0.6), cv2.LINE_AA, shift=4)
    if waypoints is not None:
        for xy in np.asarray(waypoints)[:, :2]:
            cv2.circle(img, tuple(px(xy)), max(2, width(0.5)) << 4, WAYPOINT, -1, cv2.LINE_AA, shift=4)
    return img


def _canvas(view: WorldView, pixels_per_metre: float, margin: float, window: float | None):
    """The world point at the image's top-left corner, and the image's width and height."""
    if window is None:
        xmin, ymin, xmax, ymax = view.map.bounds
        w = int((xmax - xmin + 2 * margin) * pixels_per_metre)
        h = int((ymax - ymin + 2 * margin) * pixels_per_metre)
        return np.array([xmin - margin, ymax + margin]), w, h
    if window <= 0:
        raise ValueError(f"top-down window {window} must be positive metres")
    if view.ego is not None:
        cx, cy = view.ego.x, view.ego.y
    else:
        xmin, ymin, xmax, ymax = view.map.bounds
        cx, cy = (xmin + xmax) / 2, (ymin + ymax) / 2
    side = max(1, int(round(window * pixels_per_metre)))
    return np.array([cx - window / 2, cy + window / 2]), side, side
