"""Traffic lights and stop signs of the static scene: a pole at the right end of each approach's
stop line (with a low head, or the sign), and for lights a mast arm over the lanes beyond the
junction, one head per lane."""

from __future__ import annotations

import numpy as np

from datagen.camera.builder import POLE, SceneBuilder, SignalHead
from datagen.camera.faces import DETAIL, NEAR, SIGNAL, STOP_SIGN
from datagen.camera.models import SIGNAL_LAMPS, Role
from datagen.camera.planar import polygon_area, unit
from expert.world import StopLine

SIGN_RED = (40, 35, 190)
SIGN_BACK = (150, 150, 150)


def add_signals(builder: SceneBuilder) -> None:
    _traffic_lights(builder)
    _stop_signs(builder)


def _approaches(builder: SceneBuilder, lines: list[StopLine]) -> list[list[StopLine]]:
    """Stop lines grouped by road, each group from the right-most lane to the left-most."""
    by_road: dict[str, list[StopLine]] = {}
    for line in lines:
        by_road.setdefault(builder.map.lanes[line.lane].road, []).append(line)
    return [sorted(g, key=lambda s: builder.map.lanes[s.lane].index) for _, g in sorted(by_road.items())]


def _kerb_pole(
    builder: SceneBuilder, group: list[StopLine]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For an approach's stop lines (right-most first): the driving direction at the line, the
    line's right end, the unit vector to the right, and a pole's foot 0.9 m beyond the kerb."""
    d = builder.lane_end_direction(group[0].lane)
    a = np.array(group[0].a)
    right = unit(a - np.array(group[0].b))
    return d, a, right, a + right * 0.9


def _traffic_lights(builder: SceneBuilder) -> None:
    """A pole at the right end of each approach's stop line with a low head for its right lane, and
    a mast arm on the far side of the junction with one head over each lane: so the light facing a
    lane stays in the camera's view right up to the line, whichever lane the ego is in."""
    for tl in builder.map.traffic_lights.values():
        junction = builder.map.junctions.get(tl.junction)
        for group in _approaches(builder, list(tl.stop_lines)):
            d, a, right, pole = _kerb_pole(builder, group)
            d3 = np.array([d[0], d[1], 0.0])
            obj = builder.item([*pole, 2.0], 1.5, SIGNAL)
            builder.board([*pole, 0.0], 3.5, 0.16, 0.16, POLE, obj)
            _head(builder, np.array([*(pole - right * 0.35), 2.35]), d3, group[0].lane, obj)
            if junction is None:
                continue
            far = float(np.max((junction.polygon - a) @ d)) + 1.5
            if far <= 2.0:
                continue
            fpole = pole + d * far
            lefts = [np.add(s.a, s.b) / 2 + d * far for s in group]
            span = float(np.linalg.norm(lefts[-1] - fpole)) + 0.6
            fobj = builder.item([*(fpole + lefts[-1]) / 2, 4.0], span / 2 + 1.0, SIGNAL)
            builder.board([*fpole, 0.0], 5.9, 0.2, 0.16, POLE, fobj)
            tip = fpole - right * span
            arm = [[*fpole, 5.55], [*tip, 5.55], [*tip, 5.75], [*fpole, 5.75]]
            builder.face(arm, POLE, Role.FIXED, 1, fobj, two_sided=True)
            for line, centre in zip(group, lefts, strict=True):
                _head(builder, np.array([*centre, 4.4]), d3, line.lane, fobj)


def _head(builder: SceneBuilder, bottom: np.ndarray, d3: np.ndarray, lane: str, obj: int) -> None:
    """A head 1.1 m tall from `bottom`, its lamps facing traffic that drives along d3."""
    head = len(builder.heads)
    builder.heads.append(SignalHead(lane, obj, builder.map.lane_signals[lane][0]))
    side = np.array([-d3[1], d3[0], 0.0]) * 0.22
    back = d3 * 0.3
    foot = np.array([bottom - side, bottom - side + back, bottom + side + back, bottom + side])
    foot2 = foot[:, :2]
    if polygon_area(foot2) < 0:
        foot2 = foot2[::-1]
    builder.box(foot2, bottom[2], bottom[2] + 1.1, None, obj, 2, role=Role.HOUSING)
    front = bottom - d3 * 0.012
    for k, (lamp, halo) in enumerate(SIGNAL_LAMPS):
        centre = front + np.array([0, 0, 0.82 - 0.29 * k])
        builder.octagon(centre - d3 * 0.004, -d3, 0.26, None, halo, 3, obj, head)
        builder.octagon(centre - d3 * 0.008, -d3, 0.13, None, lamp, 4, obj, head, detail=NEAR | DETAIL)


def _stop_signs(builder: SceneBuilder) -> None:
    lines = [sign.stop_line for sign in builder.map.stop_signs.values()]
    for group in _approaches(builder, lines):
        d, _a, _right, pole = _kerb_pole(builder, group)
        d3 = np.array([d[0], d[1], 0.0])
        obj = builder.item([*pole, 1.5], 1.0, STOP_SIGN)
        builder.board([*pole, 0.0], 2.2, 0.08, 0.08, POLE, obj)
        centre = np.array([*pole, 2.3])
        builder.octagon(centre + d3 * 0.02, d3, 0.4, SIGN_BACK, Role.FIXED, 1, obj)
        builder.octagon(centre, -d3, 0.4, (235, 235, 235), Role.FIXED, 1, obj)
        builder.octagon(centre - d3 * 0.005, -d3, 0.35, SIGN_RED, Role.FIXED, 2, obj)
