"""Procedural scenery: buildings (with window bands), trees and street lamps beyond the sidewalks,
placed by a generator seeded from the map's content and checked against a raster of the paved
area, so the same map always looks the same and nothing stands on a road."""

from __future__ import annotations

import math
import zlib

import cv2
import numpy as np

from datagen.camera.builder import POLE, SceneBuilder
from datagen.camera.faces import BUILDING, LAMP, TREE
from datagen.camera.models import ROLE_COLOUR, Role
from datagen.camera.planar import offset_polyline, polygon_area, square, unit
from expert.world import LaneKind, RoadMap

FACADES = np.array([
    (165, 190, 210), (70, 85, 150), (150, 150, 148), (212, 214, 210), (95, 95, 100), (185, 160, 125),
    (90, 150, 200), (165, 185, 165), (120, 130, 160), (200, 200, 185),
], dtype=float)  # fmt: skip
ROOF = (80, 80, 84)
TRUNK = (40, 60, 85)
LEAVES = np.array([(50, 110, 60), (40, 95, 50), (60, 125, 80), (45, 120, 95), (35, 85, 60)], dtype=float)


def add_scenery(builder: SceneBuilder) -> None:
    """Buildings, trees and street lamps along the outer side of every road, beyond the sidewalk."""
    grid = PavedGrid(builder.map)
    rng = _rng(builder.map, "scenery")
    for road in sorted({ln.road for ln in builder.lanes.values() if ln.kind is not LaneKind.CROSSING}):
        lanes = sorted((ln for ln in builder.lanes.values() if ln.road == road), key=lambda ln: ln.index)
        outer = lanes[0]
        if outer.kind not in (LaneKind.DRIVING, LaneKind.SIDEWALK) or len(outer.centre) < 2:
            continue
        edge = offset_polyline(outer.centre, -outer.width / 2)
        fast = max(ln.speed_limit for ln in lanes) > 22.0
        if outer.kind is LaneKind.SIDEWALK:
            _lamps(builder, edge, rng, grid)
        _trees(builder, edge, rng, grid, spacing=9.0 if fast else 13.0)
        if not fast:
            _buildings(builder, edge, rng, grid)


def _walk(edge: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Point, tangent and outward (right-hand) normal at arc length s along a road's outer edge."""
    seg = np.diff(edge, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1))
    t = seg[i] / max(lengths[i], 1e-9)
    p = edge[i] + t * (s - cum[i])
    return p, t, np.array([t[1], -t[0]])


def _lamps(builder: SceneBuilder, edge: np.ndarray, rng: np.random.Generator, grid: PavedGrid) -> None:
    total = float(np.sum(np.linalg.norm(np.diff(edge, axis=0), axis=1)))
    for s in np.arange(12.0 + rng.uniform(0, 8), total - 10.0, 34.0):
        p, _t, out = _walk(edge, s)
        base = p - out * 0.4  # on the sidewalk, near its outer edge
        head = base - out * 1.4
        obj = builder.item([*((base + head) / 2), 3.5], 2.0, LAMP)
        builder.board([*base, 0.0], 6.2, 0.14, 0.1, POLE, obj)
        builder.face([[*base, 6.05], [*head, 6.05], [*head, 6.2], [*base, 6.2]], POLE, Role.FIXED, 1, obj,
                   two_sided=True, detail=True)  # fmt: skip
        builder.board([*head, 5.82], 0.22, 0.34, 0.3, ROLE_COLOUR[Role.STREETLAMP], obj, 2,
                    role=Role.STREETLAMP, detail=True)  # fmt: skip


def _trees(
    builder: SceneBuilder, edge: np.ndarray, rng: np.random.Generator, grid: PavedGrid, spacing: float
) -> None:
    total = float(np.sum(np.linalg.norm(np.diff(edge, axis=0), axis=1)))
    for s in np.arange(rng.uniform(3, spacing), total - 2.0, spacing):
        if rng.random() < 0.3:
            continue
        p, _t, out = _walk(edge, s + rng.uniform(-2, 2))
        crown = rng.uniform(1.6, 2.8)
        centre = p + out * (crown * 0.6 + rng.uniform(0.8, 2.0))
        if not grid.free_disc(centre, 0.6, margin=0.6):
            continue
        grid.claim_disc(centre, crown * 0.8)
        trunk = rng.uniform(2.2, 3.6)
        colour = LEAVES[rng.integers(len(LEAVES))] * rng.uniform(0.85, 1.1)
        obj = builder.item([*centre, trunk + crown * 0.6], crown + 0.5, TREE)
        builder.board([*centre, 0.0], trunk + crown * 0.3, 0.34, 0.26, TRUNK, obj)
        radii = crown * rng.uniform(0.85, 1.12, 8)  # a little irregular, like foliage
        builder.board([*centre, trunk + crown * 0.8], 0.0, 0.0, 0.0, colour, obj, 1, octagon=radii)
        top = np.array([*centre, trunk + crown * 1.25])
        builder.board(top, 0.0, 0.0, 0.0, np.minimum(colour * 1.15, 255), obj, 2, octagon=radii * 0.62,
                    detail=True)  # fmt: skip


def _buildings(builder: SceneBuilder, edge: np.ndarray, rng: np.random.Generator, grid: PavedGrid) -> None:
    total = float(np.sum(np.linalg.norm(np.diff(edge, axis=0), axis=1)))
    s = rng.uniform(0, 6)
    while s < total:
        front = rng.uniform(10, 24)
        depth = rng.uniform(10, 20)
        p, t, out = _walk(edge, s + front / 2)
        s += front + rng.uniform(1.5, 8)
        if rng.random() < 0.12:  # a gap: a yard or a park
            continue
        setback = rng.uniform(4.5, 8.0)
        c = p + out * (setback + depth / 2)
        along, across = t * front / 2, out * depth / 2
        foot = np.array([c - along - across, c + along - across, c + along + across, c - along + across])
        if polygon_area(foot) < 0:
            foot = foot[::-1]
        if not grid.free_polygon(foot, margin=1.0):
            continue
        grid.claim_polygon(foot)
        r = rng.random()
        floors = int(
            rng.integers(2, 4) if r < 0.55 else rng.integers(4, 7) if r < 0.9 else rng.integers(7, 12)
        )
        height = floors * 3.2 + rng.uniform(0.3, 1.2)
        colour = FACADES[rng.integers(len(FACADES))] * rng.uniform(0.9, 1.05)
        obj = builder.item([*c, height / 2], float(np.hypot(front, depth)) / 2, BUILDING)
        builder.box(foot, 0.0, height, colour, obj, 0, roof=ROOF)
        builder.occluders.append((obj, foot, height))
        _windows(builder, foot, floors, obj, rng)


def _windows(
    builder: SceneBuilder, foot: np.ndarray, floors: int, obj: int, rng: np.random.Generator
) -> None:
    """A window band per floor and wall (one face each, to keep the face count low); a third of
    them lit at night (WINDOW_LIT)."""
    centre = foot.mean(axis=0)
    for i in range(4):
        a, b = foot[i], foot[(i + 1) % 4]
        wall = float(np.linalg.norm(b - a))
        if wall < 3.0:
            continue
        t = (b - a) / wall
        lift = unit((a + b) / 2 - centre) * 0.03
        p0, p1 = a + t * 0.9 + lift, b - t * 0.9 + lift
        for f in range(floors):
            z0 = 1.0 + f * 3.2
            role = Role.WINDOW_LIT if rng.random() < 0.35 else Role.WINDOW
            builder.face([[*p0, z0], [*p1, z0], [*p1, z0 + 1.5], [*p0, z0 + 1.5]], None, role, 1, obj,
                       detail=True)  # fmt: skip


def _rng(roadmap: RoadMap, what: str) -> np.random.Generator:
    """A generator seeded from the map's content, not its object identity or path."""
    key = f"{what}|{len(roadmap.lanes)}|{roadmap.bounds}|" + "|".join(sorted(roadmap.lanes)[:50])
    return np.random.default_rng(zlib.crc32(key.encode()))


class PavedGrid:
    """A 0.5 m raster of what is paved (every lane and junction) or already built on, for placing
    scenery where it stands on neither."""

    RES = 0.5

    def __init__(self, roadmap: RoadMap) -> None:
        xmin, ymin, xmax, ymax = roadmap.bounds
        self.origin = np.array([xmin - 60.0, ymin - 60.0])
        w = int((xmax - xmin + 120.0) / self.RES) + 1
        h = int((ymax - ymin + 120.0) / self.RES) + 1
        self.paved = np.zeros((h, w), dtype=np.uint8)
        for lane in roadmap.lanes.values():
            if lane.kind is LaneKind.WALKINGAREA and len(lane.centre) >= 3:
                cv2.fillPoly(self.paved, [self._px(lane.centre)], 1)
            else:
                thick = max(1, int(math.ceil(lane.width / self.RES)))
                cv2.polylines(self.paved, [self._px(lane.centre)], False, 1, thick)
        for junction in roadmap.junctions.values():
            cv2.fillPoly(self.paved, [self._px(junction.polygon)], 1)
        self.built = np.zeros_like(self.paved)

    def _px(self, pts: np.ndarray) -> np.ndarray:
        return np.round((np.asarray(pts)[:, :2] - self.origin) / self.RES).astype(np.int32)

    def _region(self, poly_px: np.ndarray, grow: int) -> tuple[slice, slice, np.ndarray] | None:
        lo = poly_px.min(axis=0) - grow
        hi = poly_px.max(axis=0) + grow + 1
        h, w = self.paved.shape
        if lo[0] < 0 or lo[1] < 0 or hi[0] > w or hi[1] > h:
            return None
        mask = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), dtype=np.uint8)
        cv2.fillPoly(mask, [poly_px - lo], 1)
        if grow:
            mask = cv2.dilate(mask, np.ones((2 * grow + 1, 2 * grow + 1), np.uint8))
        return slice(lo[1], hi[1]), slice(lo[0], hi[0]), mask

    def free_polygon(self, poly: np.ndarray, margin: float) -> bool:
        region = self._region(self._px(poly), int(math.ceil(margin / self.RES)))
        if region is None:
            return False
        rows, cols, mask = region
        return not np.any(mask & (self.paved[rows, cols] | self.built[rows, cols]))

    def claim_polygon(self, poly: np.ndarray) -> None:
        cv2.fillPoly(self.built, [self._px(poly)], 1)

    def free_disc(self, centre: np.ndarray, radius: float, margin: float) -> bool:
        return self.free_polygon(square(centre, radius), margin)

    def claim_disc(self, centre: np.ndarray, radius: float) -> None:
        self.claim_polygon(square(centre, radius))
