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

import functools
import math
from collections import OrderedDict
from dataclasses import dataclass, replace

import cv2
import numpy as np

from datagen.camera.camera import FRONT_CAMERA, CameraPose, CameraSpec
from datagen.camera.models import (
    ACTOR_LOD_DISTANCE,
    FAR_MODEL,
    KIND_MODEL,
    LIT,
    SHADOW,
    SIGNAL_LAMPS,
    TABLE,
    Emit,
    K,
    Model,
    Role,
    actor_palette,
    obstacle_model,
)
from datagen.camera.polygons import SHIFT, camera_polygons, cull_circles, occluded
from datagen.camera.scene import (
    BUILDING,
    DETAIL,
    GROUND,
    GROUND_LAYERS,
    HALO,
    LAYER,
    NEAR,
    OBJECT_NAMES,
    OCTAGON,
    TWO_SIDED,
    Faces,
    StaticScene,
    static_scene,
)
from datagen.camera.weather import Weather
from expert.geometry import world_to_frame
from expert.world import ActorKind, RoadMap, Signal, WorldView

GROUND_BASE = {
    "road": (80, 80, 82),
    "sidewalk": (150, 152, 152),
    "kerb": (190, 190, 190),
    "yellow": (40, 180, 225),
    "white": (222, 222, 222),
    "shadow": (34, 34, 36),
}
WET = {"road": 0.6, "sidewalk": 0.8, "kerb": 0.85, "yellow": 0.85, "white": 0.82, "shadow": 1.0}
RAIN = (200, 200, 198)
DETAIL_DISTANCE = 30.0  # small unlit parts (lamps, tyres, tree tops) are left out beyond this
NEAR_DISTANCE = 45.0  # a signal's lamps, lit or not, beyond this (its halo shows the colour)
WINDOW_DISTANCE = 60.0  # building windows beyond this
MARKING_PIXELS = 2.5  # markings wider than this on screen are filled without anti-aliasing
# A frame draws from the static items near its cameras (`Renderer._local`): those some camera within
# LOCAL_SPREAD of the first camera's cell of a LOCAL_CELL grid could keep. The most recently used
# LOCAL_SCENES of them are kept.
LOCAL_CELL = 50.0
LOCAL_SPREAD = 10.0
LOCAL_SCENES = 128
# SUMO's vehicle signal bits (Actors.signals); another backend maps its own onto these.
BLINK_RIGHT, BLINK_LEFT, BLINK_BOTH = 1, 2, 4
_LAYER_MATERIALS = [material for _, material in GROUND_LAYERS]

_LIT_TABLE = np.zeros((len(Role), 3))
for _role, _bgr in LIT.items():
    _LIT_TABLE[_role] = _bgr
# The lamp (0 red, 1 yellow, 2 green) a lamp or halo face belongs to; -3 for other faces.
_ROLE_LAMP = np.full(len(Role), -3)
for _k, _roles in enumerate(SIGNAL_LAMPS):
    _ROLE_LAMP[list(_roles)] = _k
_LIT_FAR = _LIT_TABLE.copy()  # far away, where a signal's lamp is left out, its halo takes the lamp's colour
for _lamp, _halo in SIGNAL_LAMPS:
    _LIT_FAR[_halo] = LIT[_lamp]
# Which lamp (0 red, 1 yellow, 2 green) a signal lights; none when off.
_SIGNAL_LAMP = {Signal.RED: 0, Signal.YELLOW: 1, Signal.GREEN: 2, Signal.GREEN_PRIORITY: 2, Signal.OFF: -1}

# Item categories for statistics: static object classes, then the dynamic ones.
CATEGORIES = (*OBJECT_NAMES, "vehicle", "walker", "obstacle")
_VEHICLE, _WALKER, _OBSTACLE = len(OBJECT_NAMES), len(OBJECT_NAMES) + 1, len(OBJECT_NAMES) + 2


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
class _FrameTable:
    """The faces of one frame that some camera of it may see, and what each camera sees.

    Built once per frame: an augmented or rear view of the same frame then costs its projection,
    shading and fills, not another cull, gather and actor build. Per-camera details stay exact:
    `seen` keeps each camera's own cull and occlusion result, billboards are turned to each camera
    and a two-part actor's near part is found per camera (`flip_*`). An actor's level of detail is
    chosen by its distance from the first camera.
    """

    scene: StaticScene  # the static items near the frame's cameras (their items come first)
    faces: Faces
    emit: np.ndarray  # (F,) how brightly each face glows
    centres: np.ndarray  # (I, 3) per item (static items, then every actor of the view)
    category: np.ndarray  # (I,)
    seen: np.ndarray  # (C, I) per camera, per item: in its view and not hidden behind a building
    boards: np.ndarray  # (F,) each face's billboard, -1 for none
    flip_rows: np.ndarray  # faces of two-part actors whose drawing order depends on the camera's side
    flip_sign: np.ndarray
    flip_xy: np.ndarray  # (R, 2) those faces' actor centres
    flip_dir: np.ndarray  # (R, 2) and headings

    def order(self, pose: CameraPose) -> np.ndarray:
        """The faces' drawing order within their item, seen from `pose`: the part of a truck (cab
        or box) on the camera's side is drawn last."""
        order = self.faces.order
        if not len(self.flip_rows):
            return order
        to_cam = pose.position[:2] - self.flip_xy
        side = np.sign(to_cam[:, 0] * self.flip_dir[:, 0] + to_cam[:, 1] * self.flip_dir[:, 1])
        order = order.copy()
        order[self.flip_rows] += 20 * (self.flip_sign * side > 0)
        return order


@dataclass(frozen=True)
class _Local:
    """The static items near one place (a `StaticScene.subset`), with the per-item columns every
    frame there uses."""

    scene: StaticScene
    category: np.ndarray  # (I,) each item's class for statistics (ground 0: never counted)
    standing: np.ndarray  # (I,) upright: may be hidden behind a building

    @staticmethod
    def of(scene: StaticScene) -> _Local:
        return _Local(scene, np.where(scene.kind == GROUND, 0, scene.kind), scene.kind != GROUND)


@dataclass
class _Actors:
    """The actors and obstacles of one frame that may be in view, as columns."""

    model: np.ndarray
    xy: np.ndarray
    yaw: np.ndarray
    dims: np.ndarray  # (N, 3) length, width, height
    palette: np.ndarray  # (N, 3, 3)
    braking: np.ndarray
    signals: np.ndarray
    category: np.ndarray
    index: np.ndarray  # each actor's row in the frame's item table, less the static items

    def __len__(self) -> int:
        return len(self.model)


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
        self._actor_rows: dict[tuple[str, ActorKind, str | None], tuple[int, int]] = {}
        self._palette_list: list[np.ndarray] = []
        self._palette_array = np.zeros((0, 3, 3), np.float32)
        self._lamp_cache: dict[tuple[int, str], int] = {}
        self._columns: tuple[WorldView | None, tuple] = (None, ())
        self._locals: OrderedDict[tuple | None, _Local] = OrderedDict()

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
        table = self._frame_faces(view, specs, poses, lenses, w)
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
        self, view: WorldView, w: Weather, spec: CameraSpec, poses: list[CameraPose], table: _FrameTable,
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
            colours = _face_colours(faces, up_sel, emit[up_sel], up_item, near_ok[up_cam, up_item],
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
        table: _FrameTable, ids: bool,
    ) -> tuple[np.ndarray, RenderStats]:  # fmt: skip
        """One camera's image: the sky and ground, then its shot's faces filled."""
        if ids:
            img = np.zeros((spec.height, spec.width, 3), np.uint8)
            calls = 0
        else:
            # The background depends on the lens and pitch alone: one cache entry for every shift
            # of the augmented camera (its pose changes every segment of a route).
            img = _background(replace(spec, x=0.0, y=0.0, yaw=0.0), w).copy()
            calls = self._sun(img, spec, pose, w)
            calls += self._draw_ground(img, shot.polys, shot.layer, shot.depth, spec, w)
            ground_pass = _ground_pass(spec, w)
            if ground_pass is not None:
                row0, mul, add = ground_pass
                rows = img[row0:]
                cv2.multiply(rows, mul, dst=rows, scale=1.0 / 255.0)
                cv2.add(rows, add, dst=rows)
        line = cv2.LINE_8 if ids else self.line
        calls += self._draw_upright(img, shot.polys, shot.upright, shot.unclipped, shot.item, shot.order,
                                    shot.colours, shot.dist, line)  # fmt: skip
        if w.rain > 0 and not ids:
            calls += self._rain(img, spec, w, view.step)
        return img, RenderStats(shot.faces, calls, shot.item, table.category)

    # --- the frame's face table --------------------------------------------------------------------

    def _frame_faces(
        self, view: WorldView, specs: tuple[CameraSpec, ...], poses: list[CameraPose],
        lenses: list[list[int]], w: Weather,
    ) -> _FrameTable:  # fmt: skip
        """All faces that some camera may see, their emission, and per item a centre and a category.

        Static items and actors are culled together, per camera: one bounding-circle test against
        its view (the cameras of each of `lenses` side by side), then one occlusion test of
        everything upright against the buildings in view (every camera's at once).
        """
        local = self._local(specs, poses)
        scene = local.scene
        n_static = len(scene.kind)
        if self._columns[0] is not view:  # every render of a frame shares them
            self._columns = (view, _actor_columns(view))
        cols = self._columns[1]
        n_act = len(cols[0])
        centre = np.concatenate([scene.centre, cols[1]]) if n_act else scene.centre
        radius = np.concatenate([scene.radius, cols[3]]) if n_act else scene.radius
        top = np.concatenate([scene.top, cols[1][:, 2] * 2]) if n_act else scene.top
        reach = np.concatenate([scene.reach, np.full(n_act, np.inf)]) if n_act else scene.reach
        occ = scene.occluders
        stands = np.concatenate([local.standing, np.ones(n_act, dtype=bool)]) if n_act else local.standing
        seen = np.empty((len(specs), len(centre)), dtype=bool)
        for group in lenses:
            seen[group] = cull_circles(centre[:, :2], radius, [poses[k] for k in group], specs[group[0]],
                                       reach=reach)  # fmt: skip
        foot_camera, blocker = seen[:, occ.item].nonzero()
        up_camera, upright = (seen & stands).nonzero()
        hidden = occluded(centre[upright, :2], radius[upright], top[upright], occ.foot[blocker],
                          occ.top[blocker], poses, up_camera, foot_camera)  # fmt: skip
        seen[up_camera[hidden], upright[hidden]] = False
        keep = seen[0] if len(specs) == 1 else seen.any(axis=0)

        sel = keep[:n_static][scene.faces.item].nonzero()[0]
        static = scene.faces.take(sel)
        parts, emits = [static], [self._static_emission(static, view, w)]
        boards = [scene.board_index[sel]]
        category = local.category
        flip = (_NONE, _NONE, np.zeros((0, 2)), np.zeros((0, 2)))
        if n_act:
            kept = keep[n_static:].nonzero()[0]
            rel = cols[1][kept, :2] - poses[0].position[:2]
            far = rel[:, 0] ** 2 + rel[:, 1] ** 2 > ACTOR_LOD_DISTANCE**2
            actors = self._actors(view, cols, kept, far)
            if len(actors):
                faces, actor_emit, actor, sign = self._actor_faces(actors, view, w, n_static)
                parts.append(faces)
                emits.append(actor_emit)
                boards.append(np.full(len(faces), -1))
                rows = sign.nonzero()[0]
                if len(rows):
                    yaw = actors.yaw[actor[rows]]
                    flip = (len(static) + rows, sign[rows], actors.xy[actor[rows]],
                            np.column_stack([np.cos(yaw), np.sin(yaw)]))  # fmt: skip
            category = np.concatenate([category, cols[4]])
        boards = boards[0] if len(boards) == 1 else np.concatenate(boards)
        return _FrameTable(
            scene, Faces.concat(parts), np.concatenate(emits), centre, category, seen, boards, *flip
        )

    def _local(self, specs: tuple[CameraSpec, ...], poses: list[CameraPose]) -> _Local:
        """The static items near the frame's cameras: those that some camera within LOCAL_SPREAD of
        the first camera's grid cell could keep (nearer than its far plane, or the item's reach,
        plus the item's radius). The frame's cull, gather and per-item arithmetic then scale with
        what is around the ego, not with the size of the map, and the images stay the same: every
        item left out is one the cull would drop. Cameras spread wider than that see the whole map.
        """
        first = poses[0].position[:2]
        far = max(spec.far for spec in specs)
        spread = max((math.dist(p.position[:2], first) for p in poses[1:]), default=0.0)
        key = None
        if spread <= LOCAL_SPREAD:
            key = (math.floor(first[0] / LOCAL_CELL), math.floor(first[1] / LOCAL_CELL), far)
        local = self._locals.get(key)
        if local is not None:
            self._locals.move_to_end(key)
            return local
        scene = self.scene
        if key is not None:
            lo = np.array(key[:2], dtype=float) * LOCAL_CELL
            gap = np.maximum(
                np.maximum(lo - scene.centre[:, :2], scene.centre[:, :2] - (lo + LOCAL_CELL)), 0.0
            )
            # 1 m of slack: the cull's own arithmetic must never keep an item this test left out.
            keep = (
                np.hypot(gap[:, 0], gap[:, 1])
                < np.minimum(scene.reach, far) + scene.radius + LOCAL_SPREAD + 1.0
            )
            scene = scene.subset(keep.nonzero()[0])
        local = self._locals[key] = _Local.of(scene)
        if len(self._locals) > LOCAL_SCENES:
            self._locals.popitem(last=False)
        return local

    def _static_emission(self, faces: Faces, view: WorldView, w: Weather) -> np.ndarray:
        """Signal lamps and their halos light by their head's state; windows and street lamps at night."""
        emit = np.zeros(len(faces))
        lamp = faces.head >= 0
        if lamp.any():
            heads = np.unique(faces.head[lamp]).tolist()
            shows = np.full(len(self.scene.heads), -2)
            shows[heads] = self._head_lamps(view, heads)
            emit[lamp & (shows[faces.head] == _ROLE_LAMP[faces.role])] = 1.0
        if w.night:
            emit[faces.role == Role.WINDOW_LIT] = 0.85
            emit[faces.role == Role.STREETLAMP] = 1.0
        return emit

    def _head_lamps(self, view: WorldView, heads: list[int]) -> list[int]:
        """Which lamp each signal head lights (0 red, 1 yellow, 2 green, -1 none). A head's lamp
        depends only on its light's state string, so it is worked out once per head and state."""
        out = []
        cache = self._lamp_cache
        for h in heads:
            head = self.scene.heads[h]
            key = (h, view.signals[head.light])
            lamp = cache.get(key)
            if lamp is None:
                state = view.lane_signal(head.lane)
                lamp = cache[key] = _SIGNAL_LAMP[state] if state is not None else -1
            out.append(lamp)
        return out

    def _actor_row(self, actor_id: str, kind: ActorKind, obstacle: str | None) -> tuple[int, int]:
        """An actor's row in `_palette_table` and its model, worked out once per actor."""
        key = (actor_id, kind, obstacle)
        row = self._actor_rows.get(key)
        if row is None:
            if len(self._actor_rows) >= 50000:  # a very long run: start over rather than grow
                self._actor_rows.clear()
                self._palette_list.clear()
                self._palette_array = np.zeros((0, 3, 3), np.float32)
            model = obstacle_model(obstacle) if obstacle is not None else KIND_MODEL.get(kind, Model.CAR)
            row = self._actor_rows[key] = (len(self._palette_list), int(model))
            self._palette_list.append(actor_palette(actor_id, kind))
        return row

    def _palette_table(self) -> np.ndarray:
        if len(self._palette_array) != len(self._palette_list):
            self._palette_array = np.array(self._palette_list, dtype=np.float32).reshape(-1, 3, 3)
        return self._palette_array

    def _actors(self, view: WorldView, cols, keep: np.ndarray, far: np.ndarray) -> _Actors:
        """The kept rows (indices into vehicles, then walkers, then obstacles) as model columns; those
        `far` away get their model's simpler stand-in."""
        if not len(keep):
            return _EMPTY_ACTORS
        veh, walk, obs = view.vehicles, view.walkers, view.obstacles
        ids, kinds = cols[5], cols[6]
        n_veh, n_moving = len(veh), len(veh) + len(walk)
        found = [
            self._actor_row(ids[i], kinds[i], obs[i - n_moving].kind if i >= n_moving else None)
            for i in keep.tolist()
        ]
        rows = [f[0] for f in found]
        model = [f[1] for f in found]
        braking = np.zeros(len(keep), dtype=bool)
        signals = np.zeros(len(keep), dtype=int)
        vk = keep < n_veh
        if vk.any():
            braking[vk] = veh.braking[keep[vk]]
            signals[vk] = veh.signals[keep[vk]]
        model = np.array(model, dtype=int)
        return _Actors(
            model=np.where(far, FAR_MODEL[model], model),
            xy=cols[1][keep, :2],
            yaw=cols[0][keep],
            dims=cols[2][keep],
            palette=self._palette_table()[rows],
            braking=braking,
            signals=signals,
            category=cols[4][keep],
            index=keep,
        )

    def _actor_faces(self, actors: _Actors, view: WorldView, w: Weather, item0: int):
        """World faces of the actors (one template gather for all of them, shadows included), their
        emission, each face's actor and its part's flip sign (non-zero for the two parts of a truck,
        whose drawing order depends on the camera's side: `_FrameTable.order`)."""
        n = len(actors)
        model = actors.model
        counts = TABLE.count[model]
        total = int(counts.sum())
        actor = np.repeat(np.arange(n), counts)
        tmpl = np.repeat(TABLE.start[model] - (np.cumsum(counts) - counts), counts) + np.arange(total)
        dims = np.maximum(actors.dims, 1e-3).astype(np.float32)[actor]
        local = TABLE.verts[tmpl] * dims[:, None, :]
        yaw = actors.yaw.astype(np.float32)
        c, s = np.cos(yaw)[actor], np.sin(yaw)[actor]
        xy = actors.xy.astype(np.float32)[actor]
        verts = np.empty_like(local)
        verts[..., 0] = local[..., 0] * c[:, None] - local[..., 1] * s[:, None] + xy[:, 0:1]
        verts[..., 1] = local[..., 0] * s[:, None] + local[..., 1] * c[:, None] + xy[:, 1:2]
        verts[..., 2] = local[..., 2]
        nl = TABLE.normal[tmpl] / dims  # normals take the inverse of the scale
        normal = np.empty_like(nl)
        normal[:, 0] = nl[:, 0] * c - nl[:, 1] * s
        normal[:, 1] = nl[:, 0] * s + nl[:, 1] * c
        normal[:, 2] = nl[:, 2]
        normal /= np.sqrt(normal[:, 0] ** 2 + normal[:, 1] ** 2 + normal[:, 2] ** 2)[:, None]
        slot = TABLE.slot[tmpl]
        colour = np.where(
            (slot >= 0)[:, None], actors.palette[actor, np.maximum(slot, 0)], TABLE.colour[tmpl]
        )
        layer = np.where(TABLE.layer[tmpl] == SHADOW, LAYER["shadow"], -1)
        faces = Faces.build(verts, normal, colour, TABLE.role[tmpl], TABLE.order[tmpl],
                            actors.index[actor] + item0, TABLE.detail[tmpl] * DETAIL, -1, layer)  # fmt: skip
        emit = self._actor_emission(actors, view, w)[actor, TABLE.emit[tmpl]]
        return faces, emit, actor, TABLE.flip[tmpl]

    @staticmethod
    def _actor_emission(actors: _Actors, view: WorldView, w: Weather) -> np.ndarray:
        """Per actor, how brightly each kind of lamp (Emit) glows this frame."""
        state = np.zeros((len(actors), len(Emit)))
        state[:, Emit.TAIL] = np.where(actors.braking, 1.0, 0.55 if w.night else 0.0)
        state[:, Emit.HEADLAMP] = 1.0 if w.night else 0.0
        if int(view.time * 3.0) % 2 == 0:  # indicators and light bars at 1.5 Hz
            sig = actors.signals
            state[:, Emit.IND_LEFT] = (sig & (BLINK_LEFT | BLINK_BOTH)) > 0
            state[:, Emit.IND_RIGHT] = (sig & (BLINK_RIGHT | BLINK_BOTH)) > 0
            state[:, Emit.BAR_RED], state[:, Emit.BAR_BLUE] = 1.0, 0.35
        else:
            state[:, Emit.BAR_RED], state[:, Emit.BAR_BLUE] = 0.35, 1.0
        return state

    # --- drawing -----------------------------------------------------------------------------------

    def _draw_ground(self, img, polys, layer, depth, spec: CameraSpec, w: Weather) -> int:
        """Ground faces (those of a layer), one fill per layer in the layers' order (two for markings)."""
        colours = _ground_colours(w)
        g = (layer >= 0).nonzero()[0]
        if not len(g):
            return 0
        g = g[np.argsort(layer[g], kind="stable")]
        layers = layer[g]
        cuts = [0, *((layers[1:] != layers[:-1]).nonzero()[0] + 1).tolist(), len(g)]
        order = g.tolist()
        lays = layers.tolist()
        # A marking 0.15 m wide is at least MARKING_PIXELS wide on screen up to this depth.
        near_of = (depth < spec.focal * 0.15 / MARKING_PIXELS).tolist()
        calls = 0
        for a, b in zip(cuts[:-1], cuts[1:], strict=True):
            lay = lays[a]
            if self.line == cv2.LINE_AA and _LAYER_MATERIALS[lay] in ("white", "yellow"):
                # Markings: anti-aliased, except those wholly near the camera, wide on screen, where
                # anti-aliasing would cost time and show nothing.
                near = [i for i in order[a:b] if near_of[i]]
                far = [i for i in order[a:b] if not near_of[i]]
                for chunk, line in ((near, cv2.LINE_8), (far, cv2.LINE_AA)):
                    if chunk:
                        cv2.fillPoly(img, [polys[i] for i in chunk], colours[lay], line, SHIFT)
                        calls += 1
            else:
                cv2.fillPoly(img, [polys[i] for i in order[a:b]], colours[lay], cv2.LINE_8, SHIFT)
                calls += 1
        return calls

    def _draw_upright(self, img, polys, pos, unclipped: int, item, face_order, colours, dist, line) -> int:
        """Upright faces (their items and orders) far to near by item, then by order within an item;
        an octagon's three quads filled as one polygon (`polys` up to `unclipped` are unclipped quads)."""
        if not len(pos):
            return 0
        order = np.lexsort((face_order, item, -dist[item]))
        it, od, col = item[order], face_order[order], colours[order]
        at = pos[order]
        # Octagon triples: three sorted faces of one item and order, flagged, of one colour, unclipped
        # (then the octagon is convex: the first quad's corners then the last's).
        octo = (od & OCTAGON) > 0
        first = np.zeros(0, dtype=int)
        if octo.any():
            same = (it[1:] == it[:-1]) & (od[1:] == od[:-1]) & octo[1:] & octo[:-1]
            for ch in range(3):
                same &= col[1:, ch] == col[:-1, ch]
            first = (octo[:-2] & same[:-1] & same[1:] & ~np.concatenate([[False], same[:-2]])).nonzero()[0]
            first = first[(at[first] < unclipped) & (at[first + 2] < unclipped)]
        if len(first):
            drop = np.zeros(len(at), dtype=bool)
            drop[first + 1] = drop[first + 2] = True
            kept = (~drop).nonzero()[0]
            plist = [polys[i] for i in at[kept].tolist()]
            col_list = col[kept].tolist()
            for k, a in zip(np.searchsorted(kept, first).tolist(), first.tolist(), strict=True):
                plist[k] = np.concatenate([polys[at[a]], polys[at[a + 2]]])
        else:
            plist = [polys[i] for i in at.tolist()]
            col_list = col.tolist()
        fill = cv2.fillConvexPoly
        for p, c in zip(plist, col_list, strict=True):
            fill(img, p, c, line, SHIFT)
        return len(plist)

    def _sun(self, img: np.ndarray, spec: CameraSpec, pose: CameraPose, w: Weather) -> int:
        """A glowing sun disc where the low sun of a sunset is in view."""
        if w.name != "sunset":
            return 0
        uv, z = pose.project(spec, (pose.position + np.asarray(w.sun) * 1000.0)[None])
        r = spec.focal * 0.035
        u, v = uv[0]
        if z[0] <= 0 or not (-4 * r < u < spec.width + 4 * r and -4 * r < v < spec.height + 4 * r):
            return 0
        centre = (int(u * 16), int(v * 16))
        for scale, colour in ((3.2, (110, 170, 245)), (2.0, (140, 205, 252)), (1.0, (215, 245, 255))):
            cv2.circle(img, centre, int(r * scale * 16), colour, -1, self.line, SHIFT)
        return 3

    def _rain(self, img: np.ndarray, spec: CameraSpec, w: Weather, step: int) -> int:
        """Streaks: short, thin, slanted light lines, fresh every frame (anti-aliased, so a one-pixel
        streak shows as a faint one)."""
        rng = np.random.default_rng(step)
        n = int(w.rain * spec.width * spec.height / 700)
        length = rng.uniform(0.015, 0.04, n) * spec.height
        x0 = rng.uniform(0, spec.width, n)
        y0 = rng.uniform(-0.05 * spec.height, spec.height, n)
        seg = np.stack([np.stack([x0, y0], 1), np.stack([x0 + 0.12 * length, y0 + length], 1)], axis=1)
        cv2.polylines(img, list(np.rint(seg * 16).astype(np.int32)), False, RAIN, 1, cv2.LINE_AA, SHIFT)
        return 1


_NONE = np.zeros(0, int)
_EMPTY_ACTORS = _Actors(_NONE, np.zeros((0, 2)), np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3, 3)),
                        _NONE.astype(bool), _NONE, _NONE, _NONE)  # fmt: skip


def _lenses(specs: tuple[CameraSpec, ...]) -> list[list[int]]:
    """The cameras grouped by lens (size, field of view, near and far planes), by index: a group's
    cameras differ in pose alone, so their culls and projections run side by side."""
    groups: dict[tuple, list[int]] = {}
    for k, spec in enumerate(specs):
        groups.setdefault((spec.width, spec.height, spec.fov, spec.near, spec.far), []).append(k)
    return list(groups.values())


def _actor_columns(view: WorldView):
    """Every vehicle, walker and obstacle of a view as columns: yaw, centre (x, y, half height), dims,
    bounding radius, category, ids, kinds."""
    veh, walk, obs = view.vehicles, view.walkers, view.obstacles
    parts = [a for a in (veh, walk) if len(a)]
    yaw = [a.yaw for a in parts]
    dims = [np.column_stack([a.length, a.width, a.height]) for a in parts]
    xy = [a.xy for a in parts]
    cat = [np.full(len(veh), _VEHICLE), np.full(len(walk), _WALKER)]
    if obs:
        yaw.append(np.array([o.yaw for o in obs]))
        dims.append(np.array([[o.length, o.width, o.height] for o in obs]))
        xy.append(np.array([[o.x, o.y] for o in obs]))
        cat.append(np.full(len(obs), _OBSTACLE))
    if not xy:
        z = np.zeros(0)
        return z, np.zeros((0, 3)), np.zeros((0, 3)), z, z.astype(int), (), ()
    dims_a = np.concatenate(dims)
    centre = np.column_stack([np.concatenate(xy), dims_a[:, 2] / 2])
    radius = np.sqrt(dims_a[:, 0] ** 2 + dims_a[:, 1] ** 2) / 2
    ids = veh.ids + walk.ids + tuple(o.id for o in obs)
    kinds = veh.kinds + walk.kinds + (ActorKind.CAR,) * len(obs)
    return np.concatenate(yaw), centre, dims_a, radius, np.concatenate(cat), ids, kinds


def _normals(verts: np.ndarray) -> np.ndarray:
    """Unit normals of faces (F, K, 3) from their first three vertices (counter-clockwise outside)."""
    e1 = verts[:, 1] - verts[:, 0]
    e2 = verts[:, 2] - verts[:, 0]
    n = np.empty((len(verts), 3), dtype=np.float32)
    n[:, 0] = e1[:, 1] * e2[:, 2] - e1[:, 2] * e2[:, 1]
    n[:, 1] = e1[:, 2] * e2[:, 0] - e1[:, 0] * e2[:, 2]
    n[:, 2] = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    n /= np.maximum(np.sqrt(n[:, 0] ** 2 + n[:, 1] ** 2 + n[:, 2] ** 2), 1e-12)[:, None]
    return n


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


def _ground_light(w: Weather) -> float:
    """The light on an upward face; at night the ground pass applies it per pixel instead."""
    return 1.0 if w.night else w.ambient + w.sun_strength * max(0.0, w.sun[2]) + 0.05


# The per-camera and per-weather images and colours below are pure functions of their arguments,
# worked out once per process (every renderer, every route) and shared read-only.
@functools.lru_cache(maxsize=64)
def _ground_colours(w: Weather) -> tuple[tuple[float, float, float], ...]:
    """One BGR colour per ground layer (GROUND_LAYERS, then shadows) in this weather."""
    light = _ground_light(w)
    out = []
    for material in _LAYER_MATERIALS:
        c = np.array(GROUND_BASE[material]) * np.array(w.tint) * light * (WET[material] if w.wet else 1.0)
        out.append(tuple(float(v) for v in np.clip(c, 0, 255)))
    return tuple(out)  # shared by every caller: immutable


def _face_colours(
    faces: Faces, sel, emit, item, near, dist, centres, view: WorldView, w: Weather
) -> np.ndarray:
    """Final BGR per upright face: shaded by the sun and the sky, lit by the headlights at night,
    glowing where it is a lit lamp (far away, where a signal's lamp is left out, its halo takes
    the lamp's colour), and faded into the fog by its item's distance (`dist`, per face) from the
    face's camera."""
    rows = faces.f[sel]
    n = rows[:, 12:15]
    sun = np.asarray(w.sun) / math.sqrt(sum(c * c for c in w.sun))
    two_sided = (faces.flags[sel] & TWO_SIDED) > 0
    shade = w.ambient + w.sun_strength * np.maximum(n @ sun, 0.0) + 0.08 * n[:, 2]
    shade[two_sided] = w.ambient + 0.45 * w.sun_strength
    if w.night:
        ego = view.ego
        fx, fy = math.cos(ego.yaw), math.sin(ego.yaw)
        local = world_to_frame(centres[item, :2], ego.x, ego.y, ego.yaw)
        toward = np.where(two_sided, 0.7, np.maximum(-(n[:, 0] * fx + n[:, 1] * fy), 0.0))
        shade = shade + 0.85 * headlight(local) * (0.3 + 0.7 * toward)
    col = rows[:, 15:18] * (np.asarray(w.tint) * shade[:, None])
    if emit.any():
        e = emit[:, None]
        role = faces.role[sel]
        glow = np.where(near[:, None], _LIT_TABLE[role], _LIT_FAR[role])
        col = col * (1 - e) + glow * e
    if w.fog_distance:
        alpha = 1.0 - np.exp(-3.0 * dist / w.fog_distance)
        alpha = np.where(emit > 0, alpha * 0.6, alpha)[:, None]
        col = col * (1 - alpha) + np.asarray(w.fog_colour) * alpha
    return np.clip(col, 0, 255).astype(np.uint8)


def headlight(points: np.ndarray) -> np.ndarray:
    """The ego's low beams on ground points (N, 2) in the ego frame, in [0, 1]: a beam from the
    front bumper, about 2.6 m wide there and widening ahead, with soft edges, fading with distance."""
    x, y = points[..., 0], points[..., 1]
    d = np.maximum(x - 2.2, 0.0)
    half = 1.3 + 0.34 * d
    edge = np.clip((1.6 * half - np.abs(y)) / (0.6 * half), 0.0, 1.0)
    start = np.clip((x - 0.2) / 2.5, 0.0, 1.0)
    return edge * start / (1.0 + (d / 18.0) ** 2)


@functools.lru_cache(maxsize=64)
def _background(spec: CameraSpec, w: Weather) -> np.ndarray:
    """The sky gradient above the horizon and the bare ground below it (stars at night); the
    horizon row depends on the camera's pitch alone, never on where the ego is or faces."""
    horizon, ground_light = spec.ego_pose().horizon_row(spec), _ground_light(w)
    h, width = spec.height, spec.width
    rows = np.arange(h, dtype=float)
    t = np.clip(rows / max(horizon, 1.0), 0.0, 1.0)[:, None] ** 0.7
    sky = np.asarray(w.sky_top) * (1 - t) + np.asarray(w.sky_horizon) * t
    ground = np.clip(np.asarray(w.ground) * np.asarray(w.tint) * ground_light, 0, 255)
    col = np.where((rows >= horizon)[:, None], ground, sky)
    img = np.repeat(col[:, None, :], width, axis=1).astype(np.uint8)
    if w.night:
        rng = np.random.default_rng(spec.width * 7 + spec.height)
        n = spec.width * spec.height // 900
        ys = rng.integers(0, max(1, int(horizon * 0.8)), n)
        img[ys, rng.integers(0, width, n)] = rng.integers(90, 200, (n, 1))
    img.flags.writeable = False
    return img


@functools.lru_cache(maxsize=64)
def _ground_pass(spec: CameraSpec, w: Weather) -> tuple[int, np.ndarray, np.ndarray] | None:
    """The per-pixel multiply and add images that put fog and headlights on the flat ground.

    Only the rows below the horizon are covered; above it the sky already wears the weather.
    """
    if not w.fog_distance and not w.night:
        return None
    pose = spec.ego_pose()
    row0 = int(max(0, min(spec.height - 1, math.floor(pose.horizon_row(spec)))))
    v, u = np.mgrid[row0 : spec.height, 0 : spec.width].astype(float)
    f = spec.focal
    rays = np.stack([(u - spec.cx) / f, (v - spec.cy) / f, np.ones_like(u)], axis=-1) @ pose.rotation
    down = rays[..., 2] < -1e-6
    t = np.where(down, -pose.position[2] / np.where(down, rays[..., 2], -1.0), 0.0)
    hit = pose.position[:2] + rays[..., :2] * t[..., None]
    mul = np.ones(u.shape)
    if w.night:
        light = w.ambient + w.sun_strength * max(0.0, w.sun[2]) + 0.85 * np.where(down, headlight(hit), 0.0)
        mul = np.clip(light, 0.0, 1.0)
    alpha = np.zeros(u.shape)
    if w.fog_distance:
        dist = t * np.linalg.norm(rays, axis=-1)
        alpha = np.where(down, 1.0 - np.exp(-3.0 * dist / w.fog_distance), 1.0)
    m = np.clip(255.0 * (mul * (1 - alpha))[..., None] * np.ones(3), 0, 255).astype(np.uint8)
    a = np.clip(alpha[..., None] * np.asarray(w.fog_colour), 0, 255).astype(np.uint8)
    m.flags.writeable = a.flags.writeable = False
    return row0, m, a
