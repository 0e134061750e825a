"""The ground of the static scene: road surfaces, sidewalks and kerbs, junction and walking areas,
lane markings and the centre line, stop lines and crosswalk stripes, each a layer of quads or
polygons (faces.GROUND_LAYERS)."""

from __future__ import annotations

import numpy as np

from datagen.camera.builder import SceneBuilder
from datagen.camera.faces import LAYER
from datagen.camera.planar import dash_quads, line_quads, midpoint, offset_polyline, strip, unit
from expert.world import LaneKind

MARKING_WIDTH = 0.15
CENTRE_WIDTH = 0.2
STOP_LINE_WIDTH = 0.45
KERB_WIDTH = 0.3


def add_ground(builder: SceneBuilder) -> None:
    _road_surface(builder)
    _markings(builder)
    _stop_lines(builder)
    _crosswalks(builder)


def _road_surface(builder: SceneBuilder) -> None:
    for lane in builder.lanes.values():
        left = offset_polyline(lane.centre, lane.width / 2)
        right = offset_polyline(lane.centre, -lane.width / 2)
        if lane.kind is LaneKind.DRIVING:
            builder.quads.append((LAYER["road"], strip(left, right)))
        elif lane.kind is LaneKind.SIDEWALK:
            builder.quads.append((LAYER["sidewalk"], strip(left, right)))
            road_side = _road_side(builder, lane)
            inner = offset_polyline(lane.centre, road_side * (lane.width / 2 - KERB_WIDTH))
            edge = left if road_side > 0 else right
            builder.quads.append((LAYER["kerb"], strip(edge, inner) if road_side > 0 else strip(inner, edge)))
    for junction in builder.map.junctions.values():
        builder.polys.append((LAYER["junction"], junction.polygon))
    for lane in builder.map.lanes.values():
        if lane.kind is LaneKind.WALKINGAREA and len(lane.centre) >= 3:
            builder.polys.append((LAYER["walkingarea"], lane.centre))


def _road_side(builder: SceneBuilder, sidewalk) -> int:
    """+1 when the road lies to the sidewalk's left (the usual index-0 sidewalk), else -1."""
    for lane in builder.lanes.values():
        if lane.road == sidewalk.road and lane.kind is LaneKind.DRIVING:
            return 1 if lane.index > sidewalk.index else -1
    return 1


def _markings(builder: SceneBuilder) -> None:
    driving = [ln for ln in builder.lanes.values() if ln.kind is LaneKind.DRIVING]
    leftmost = [ln for ln in driving if ln.left is None]
    mids, dirs = [], []
    for lane in leftmost:
        edge = offset_polyline(lane.centre, lane.width / 2)
        mids.append(midpoint(edge))
        dirs.append(unit(lane.centre[-1] - lane.centre[0]))
    mids, dirs = np.array(mids).reshape(-1, 2), np.array(dirs).reshape(-1, 2)
    for lane in driving:
        w = lane.width
        if lane.right is None:  # the outer edge of the road
            builder.quads.append((LAYER["marking"], line_quads(offset_polyline(lane.centre, -w / 2 + 0.3),
                                                            MARKING_WIDTH)))  # fmt: skip
        if lane.left is not None:  # between lanes of one direction
            builder.quads.append((LAYER["marking"], dash_quads(offset_polyline(lane.centre, w / 2),
                                                            MARKING_WIDTH)))  # fmt: skip
            continue
        edge = offset_polyline(lane.centre, w / 2)
        i = leftmost.index(lane)
        near = np.hypot(*(mids - mids[i]).T) < 0.6
        opposite = near & (dirs @ dirs[i] < -0.9)
        if opposite.any():  # the centre line between the two directions: solid yellow, drawn once
            if min(leftmost[j].id for j in np.flatnonzero(opposite)) > lane.id:
                builder.quads.append((LAYER["centre"], line_quads(edge, CENTRE_WIDTH)))
        else:  # a one-way road's left edge
            builder.quads.append((LAYER["marking"], line_quads(offset_polyline(lane.centre, w / 2 - 0.3),
                                                            MARKING_WIDTH)))  # fmt: skip


def _stop_lines(builder: SceneBuilder) -> None:
    lines = [s for tl in builder.map.traffic_lights.values() for s in tl.stop_lines]
    lines += [sign.stop_line for sign in builder.map.stop_signs.values()]
    for line in lines:
        d = builder.lane_end_direction(line.lane)
        a, b = np.array(line.a), np.array(line.b)
        back = d * STOP_LINE_WIDTH
        builder.quads.append((LAYER["stopline"], np.array([[a - back, a, b, b - back]])))


def _crosswalks(builder: SceneBuilder) -> None:
    for lane in builder.map.lanes.values():
        if lane.kind is not LaneKind.CROSSING or len(lane.centre) < 2:
            continue
        p0, p1 = lane.centre[0], lane.centre[-1]
        length = float(np.linalg.norm(p1 - p0))
        t = unit(p1 - p0)
        n = np.array([-t[1], t[0]]) * lane.width * 0.42
        bars = []
        for s in np.arange(0.5, length - 0.4, 1.0):
            a, b = p0 + t * s, p0 + t * (s + 0.5)
            bars.append([a - n, b - n, b + n, a + n])
        if bars:
            builder.quads.append((LAYER["crosswalk"], np.array(bars)))
