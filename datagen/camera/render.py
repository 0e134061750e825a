"""The synthetic camera: renders a WorldView into a BGR image with OpenCV's polygon fills.

Per frame, in this order:

1. the sky and the bare ground, a gradient image precomputed per camera and weather, copied in;
2. one face table for the whole frame, shared by every camera of the frame (front, augmented,
   rear): the static scene's faces whose item survives a bounding-circle cull against some camera
   (roads, markings, buildings, trees, poles, lights...; culled from the items near the cameras,
   a subset of the map kept per 50 m cell) and the visible actors' faces (one template gather
   for all of them), their shadows and cones;
3. per camera, the faces it sees (its cull and occlusion test passed, back faces and far-away
   small parts dropped, billboards turned to it), projected: a matrix product, near-plane
   clipping of the faces that cross it (clipped, never dropped or flipped), fixed-point pixels;
   the cameras of one lens (the front and augmented views) go through this and the shading of
   step 6 side by side, in one pass of the arithmetic;
4. the ground faces, one cv2 fill per layer (roads, sidewalks, markings, shadows...);
5. for fog and night, one multiply-add over the ground rows with two precomputed images: on flat
   ground the distance of a pixel is fixed by the camera, so fog (contrast falling with distance)
   and the headlight cone are per-pixel constants of the camera;
6. the upright faces sorted far to near by item (painter's algorithm), each coloured in numpy by
   the sun, the headlights and the item's fog; runs of faces of one item, order and colour filled
   in one call;
7. rain streaks.

Doing the per-frame work in a few dozen numpy calls over whole tables, never a Python loop per
polygon except the fills themselves, is what keeps a frame around a millisecond.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from datagen.camera.actors import CATEGORIES
from datagen.camera.camera import FRONT_CAMERA, CameraPose, CameraSpec
from datagen.camera.faces import BUILDING, DETAIL, HALO, NEAR, TWO_SIDED
from datagen.camera.fills import draw_ground, draw_rain, draw_sun, draw_upright
from datagen.camera.frame import FrameTable, FrameTables
from datagen.camera.lighting import background, face_colours, ground_pass
from datagen.camera.models import K
from datagen.camera.polygons import camera_polygons
from datagen.camera.scene import static_scene
from datagen.camera.weather import Weather
from expert.world import RoadMap, WorldView

DETAIL_DISTANCE = 30.0  # small unlit parts (lamps, tyres, tree tops) are left out beyond this
NEAR_DISTANCE = 45.0  # a signal's lamps, lit or not, beyond this (its halo shows the colour)
WINDOW_DISTANCE = 60.0  # building windows beyond this


class RenderStats:
    """What the last frame drew: faces on screen, cv2 fill calls, and (computed on demand) the items
    per category with at least one face drawn, hidden behind others or not."""

    def __init__(self, faces: int = 0, calls: int = 0, items=None, category=None) -> None:
        self.faces = faces
        self.calls = calls
        self._items = items
        self._category = category

    @property
    def objects(self) -> dict[str, int]:
        if self._items is None or not len(self._items):
            return {}
        counts = np.bincount(self._category[np.unique(self._items)], minlength=len(CATEGORIES))
        return {c: int(k) for c, k in zip(CATEGORIES, counts, strict=True) if k}

    @property
    def visible(self) -> int:
        return sum(self.objects.values())

    @property
    def dynamic(self) -> int:
        return sum(self.objects.get(c, 0) for c in ("vehicle", "walker", "obstacle"))

    def __repr__(self) -> str:
        return f"RenderStats(faces={self.faces}, calls={self.calls}, objects={self.objects})"


@dataclass
class _Shot:
    """What one camera sees of a frame, ready to fill: its projected faces and, of the upright ones,
    item, drawing order and colour."""

    polys: list[np.ndarray]  # fixed-point pixel polygons, the unclipped quads first
    layer: np.ndarray  # (P,) each polygon's ground layer, -1 for upright faces
    depth: np.ndarray  # (P,) its farthest depth
    unclipped: int
    upright: np.ndarray  # (U,) the upright polygons' positions in `polys`
    item: np.ndarray  # (U,) and their items, orders within the item and colours
    order: np.ndarray
    colours: np.ndarray
    dist: np.ndarray  # (I,) each item's distance from the camera
    faces: int  # faces on screen


class Renderer:
    """Renders camera images of one map. Build once per map (the static scene is cached per map).

    `render(view, weather, camera)` draws `view` from the camera mounted on `view.ego`; `camera`
    overrides the renderer's default camera for one call. `render_views(view, weather, cameras)`
    draws several cameras of one frame (the front, augmented and rear views) and shares the frame's
    face table between them.
    """

    def __init__(
        self, roadmap: RoadMap, camera: CameraSpec = FRONT_CAMERA, *, antialias: bool = True
    ) -> None:
        self.map = roadmap
        self.scene = static_scene(roadmap)
        self.camera = camera
        self.line = cv2.LINE_AA if antialias else cv2.LINE_8
        self.stats = RenderStats()
        self.tables = FrameTables(self.scene)

    def render(
        self, view: WorldView, weather: Weather | str = "clear", camera: CameraSpec | None = None
    ) -> np.ndarray:
        """The camera image (H, W, 3) BGR uint8 of `view` from the ego's camera."""
        return self.render_views(view, weather, (camera or self.camera,))[0]

    def render_views(
        self, view: WorldView, weather: Weather | str, cameras: tuple[CameraSpec, ...]
    ) -> list[np.ndarray]:
        """The images of several cameras of the same frame, each as `render` would draw it (but for
        an actor's level of detail, chosen by its distance from the first camera). `stats` then
        describes the first camera's image."""
        w = weather if isinstance(weather, Weather) else Weather.preset(weather)
        return self._render(view, w, cameras, ids=False)

    def visible_objects(
        self, view: WorldView, camera: CameraSpec | None = None, min_pixels: int = 4
    ) -> dict[str, int]:
        """Objects per category that show at least `min_pixels` pixels in the image, occlusion counted.

        Renders the frame once more with each item's index as its colour (no shading, no ground);
        for statistics (the benchmark's object count), not for every frame.
        """
        ids = self._render(view, Weather.preset("clear"), (camera or self.camera,), ids=True)[0]
        code = (
            ids[..., 0].astype(np.int64)
            | ids[..., 1].astype(np.int64) << 8
            | ids[..., 2].astype(np.int64) << 16
        )
        found, pixels = np.unique(code[code > 0], return_counts=True)
        found = found[pixels >= min_pixels] - 1
        counts = np.bincount(self._category[found], minlength=len(CATEGORIES)) if len(found) else []
        return {c: int(k) for c, k in zip(CATEGORIES, counts, strict=False) if k}

    def _render(
        self, view: WorldView, w: Weather, specs: tuple[CameraSpec, ...], ids: bool
    ) -> list[np.ndarray]:
        if view.ego is None:
            raise ValueError("cannot render a camera view of a world without an ego")
        if view.map is not self.map:
            raise ValueError(f"this renderer draws map {self.map.name!r}, the view is of {view.map.name!r}")
        ego = view.ego
        poses = [spec.pose(ego.x, ego.y, ego.yaw) for spec in specs]
        lenses = _lenses(specs)
        table = self.tables.build(view, specs, poses, lenses, w)
        self._category = table.category
        shots: list[_Shot | None] = [None] * len(specs)
        for group in lenses:
            # One camera: the table is what it sees. Several: each keeps its own cull's result.
            seen = table.seen[group] if len(specs) > 1 else None
            taken = self._shoot(view, w, specs[group[0]], [poses[k] for k in group], table, seen, ids)
            for k, shot in zip(group, taken, strict=True):
                shots[k] = shot
        images = []
        for k, (spec, pose, shot) in enumerate(zip(specs, poses, shots, strict=True)):
            img, stats = self._draw(view, w, spec, pose, shot, table, ids)
            if k == 0:
                self.stats = stats
            images.append(img)
        return images

    def _shoot(
        self, view: WorldView, w: Weather, spec: CameraSpec, poses: list[CameraPose], table: FrameTable,
        seen: np.ndarray | None, ids: bool,
    ) -> list[_Shot]:  # fmt: skip
        """What each camera of one lens (`_lenses`: the front and augmented views) sees of the frame's
        table: its faces picked, projected and shaded, for all of them in one pass of the
        arithmetic (the cost is the number of numpy calls, not their length)."""
        faces, emit, centres, scene = table.faces, table.emit, table.centres, table.scene
        cams = np.array([pose.position for pose in poses])  # (C, 3)
        rel = centres[None] - cams[:, None]
        dist = np.sqrt(rel[..., 0] ** 2 + rel[..., 1] ** 2 + rel[..., 2] ** 2)  # (C, I)
        item = faces.item
        n_static = len(scene.kind)
        detail_ok = dist < DETAIL_DISTANCE
        detail_ok[:, :n_static] |= (scene.kind == BUILDING) & (dist[:, :n_static] < WINDOW_DISTANCE)
        f = faces.f
        x, y, z = cams[:, 0:1], cams[:, 1:2], cams[:, 2:3]
        facing = (f[:, 12] * (x - f[:, 0]) + f[:, 13] * (y - f[:, 1]) + f[:, 14] * (z - f[:, 2])) > 0
        flags = faces.flags
        lit = emit > 0
        keep = (facing | ((flags & TWO_SIDED) > 0)) & (((flags & DETAIL) == 0) | detail_ok[:, item] | lit)
        near_ok = dist < NEAR_DISTANCE
        keep &= (((flags & HALO) == 0) | lit) & (((flags & NEAR) == 0) | near_ok[:, item])
        if seen is not None:
            keep &= seen[:, item]
        cam_of, idx = keep.nonzero()  # camera by camera
        verts = f[idx, :12]
        board = table.boards[idx]
        turned = (board >= 0).nonzero()[0]
        if len(turned):
            b = board[turned]
            base, side, up = scene.board_base[b], scene.board_a[b], scene.board_b[b]
            verts[turned] = _billboards(base, side, up, cams[cam_of[turned]]).reshape(-1, 12)
        ends = np.cumsum(np.bincount(cam_of, minlength=len(poses))).tolist()
        starts = [0, *ends[:-1]]
        blocks = [verts[a:b].reshape(-1, K, 3) for a, b in zip(starts, ends, strict=True)]
        projected = camera_polygons(blocks, poses, spec)
        sels = [idx[start + on] for start, (_, on, _, _) in zip(starts, projected, strict=True)]
        layers = [faces.layer[sel] for sel in sels]
        uprights = [(layer < 0).nonzero()[0] for layer in layers]
        up_sels = [sel[up] for sel, up in zip(sels, uprights, strict=True)]
        counts = [len(up) for up in uprights]
        up_sel = np.concatenate(up_sels)
        up_cam = np.repeat(np.arange(len(poses)), counts)
        up_item = item[up_sel]
        if ids:
            code = up_item + 1
            colours = np.stack([code & 255, (code >> 8) & 255, (code >> 16) & 255], axis=1).astype(np.uint8)
        else:
            colours = face_colours(faces, up_sel, emit[up_sel], up_item, near_ok[up_cam, up_item],
                                    dist[up_cam, up_item], centres, view, w)  # fmt: skip
        shots, a = [], 0
        for k, (polys, _, depth, unclipped) in enumerate(projected):
            b = a + counts[k]
            order = table.order(poses[k])[up_sels[k]]
            shots.append(_Shot(polys, layers[k], depth, unclipped, uprights[k], up_item[a:b], order,
                               colours[a:b], dist[k], len(sels[k])))  # fmt: skip
            a = b
        return shots

    def _draw(
        self, view: WorldView, w: Weather, spec: CameraSpec, pose: CameraPose, shot: _Shot,
        table: FrameTable, ids: bool,
    ) -> tuple[np.ndarray, RenderStats]:  # fmt: skip
        """One camera's image: the sky and ground, then its shot's faces filled."""
        if ids:
            img = np.zeros((spec.height, spec.width, 3), np.uint8)
            calls = 0
        else:
            # The background depends on the lens and pitch alone: one cache entry for every shift
            # of the augmented camera (its pose changes every segment of a route).
            img = background(replace(spec, x=0.0, y=0.0, yaw=0.0), w).copy()
            calls = draw_sun(img, spec, pose, w, self.line)
            calls += draw_ground(img, shot.polys, shot.layer, shot.depth, spec, w, self.line)
            on_ground = ground_pass(spec, w)
            if on_ground is not None:
                row0, mul, add = on_ground
                rows = img[row0:]
                cv2.multiply(rows, mul, dst=rows, scale=1.0 / 255.0)
                cv2.add(rows, add, dst=rows)
        line = cv2.LINE_8 if ids else self.line
        calls += draw_upright(img, shot.polys, shot.upright, shot.unclipped, shot.item, shot.order,
                                    shot.colours, shot.dist, line)  # fmt: skip
        if w.rain > 0 and not ids:
            calls += draw_rain(img, spec, w, view.step)
        return img, RenderStats(shot.faces, calls, shot.item, table.category)


def _lenses(specs: tuple[CameraSpec, ...]) -> list[list[int]]:
    """The cameras grouped by lens (size, field of view, near and far planes), by index: a group's
    cameras differ in pose alone, so their culls and projections run side by side."""
    groups: dict[tuple, list[int]] = {}
    for k, spec in enumerate(specs):
        groups.setdefault((spec.width, spec.height, spec.fov, spec.near, spec.far), []).append(k)
    return list(groups.values())


def _billboards(base: np.ndarray, a: np.ndarray, b: np.ndarray, cam: np.ndarray) -> np.ndarray:
    """Vertices (B, K, 3) base + a * side + b * up, side horizontal and across the line of sight
    from each one's camera position (B, 3)."""
    d = base[:, :2] - cam[:, :2]
    norm = np.maximum(np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2), 1e-6)
    verts = np.empty((len(base), K, 3), dtype=np.float32)
    verts[..., 0] = base[:, 0:1] + a * (d[:, 1] / norm)[:, None]
    verts[..., 1] = base[:, 1:2] - a * (d[:, 0] / norm)[:, None]
    verts[..., 2] = base[:, 2:3] + b
    return verts
