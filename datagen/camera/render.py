"""The synthetic camera: renders a WorldView into a BGR image with OpenCV's polygon fills.

Per frame, in this order:

1. the sky and the bare ground, a gradient image precomputed per camera and weather, copied in;
2. the ground layers of the static scene (roads, sidewalks, markings...), culled by bounding
   circle, transformed in one matrix product, clipped to the near plane and filled one layer per
   cv2 call;
3. shadows under vehicles and obstacles;
4. for fog and night, one multiply-add over the ground rows with two precomputed images: on flat
   ground the distance of a pixel is fixed by the camera, so fog (contrast falling with distance)
   and the headlight cone are per-pixel constants of the camera;
5. everything that stands up, static scenery and actors alike, sorted far to near by object
   (painter's algorithm) and drawn face by face; each object's fog, shading and headlight term
   are computed per object or per face in numpy, so no per-pixel pass is needed for them;
6. rain streaks.

Colours come out of `Weather` (weather.py); shapes out of `models.py` and `scene.py`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from datagen.camera.camera import FRONT_CAMERA, CameraPose, CameraSpec
from datagen.camera.models import (
    KIND_MODEL,
    LIT,
    PALETTE_ROLES,
    ROLE_COLOUR,
    TABLE,
    K,
    Model,
    Role,
    actor_palette,
    obstacle_model,
)
from datagen.camera.polygons import SHIFT, camera_polygons, cull_circles
from datagen.camera.scene import (
    BOARD_OCTAGON,
    GROUND_LAYERS,
    OBJECT_NAMES,
    Boards,
    Faces,
    GroundBatch,
    StaticScene,
    static_scene,
)
from datagen.camera.weather import Weather
from expert.world import ActorKind, RoadMap, Signal, WorldView

GROUND_BASE = {
    "road": (80, 80, 82),
    "sidewalk": (150, 152, 152),
    "kerb": (190, 190, 190),
    "yellow": (40, 180, 225),
    "white": (222, 222, 222),
}
WET = {"road": 0.6, "sidewalk": 0.8, "kerb": 0.85, "yellow": 0.85, "white": 0.82}
SHADOW = (34, 34, 36)
RAIN = (175, 175, 172)
DETAIL_DISTANCE = 45.0  # small parts (lamps off, tyres, windows) are left out beyond this
# SUMO's vehicle signal bits (Actors.signals); another backend maps its own onto these.
BLINK_RIGHT, BLINK_LEFT, BLINK_BOTH = 1, 2, 4

_LIT_TABLE = np.zeros((len(Role), 3))
for _role, _bgr in LIT.items():
    _LIT_TABLE[_role] = _bgr
_PALETTE_SLOT = np.full(len(Role), -1)
for _role, _slot in PALETTE_ROLES.items():
    _PALETTE_SLOT[_role] = _slot
_LAMP_STATE = {Role.LAMP_RED: "r", Role.LAMP_YELLOW: "y", Role.LAMP_GREEN: "g"}
_HALO_LAMP = {
    Role.HALO_RED: Role.LAMP_RED,
    Role.HALO_YELLOW: Role.LAMP_YELLOW,
    Role.HALO_GREEN: Role.LAMP_GREEN,
}
# Which lamp a signal letter lights: green lamp for both greens; none when off.
_SIGNAL_LAMP = {Signal.RED: 0, Signal.YELLOW: 1, Signal.GREEN: 2, Signal.GREEN_PRIORITY: 2, Signal.OFF: -1}

# Object categories for statistics: static classes first, then the dynamic ones.
CATEGORIES = (*OBJECT_NAMES, "vehicle", "walker", "obstacle")
_VEHICLE, _WALKER, _OBSTACLE = len(OBJECT_NAMES), len(OBJECT_NAMES) + 1, len(OBJECT_NAMES) + 2


@dataclass
class RenderStats:
    """What the last frame drew: objects per category (at least one face on screen), faces, fill calls."""

    objects: dict[str, int] = field(default_factory=dict)
    faces: int = 0
    calls: int = 0

    @property
    def visible(self) -> int:
        return sum(self.objects.values())

    @property
    def dynamic(self) -> int:
        return sum(self.objects.get(c, 0) for c in ("vehicle", "walker", "obstacle"))


@dataclass
class _Actors:
    """The visible actors and obstacles of one frame, as columns."""

    model: np.ndarray
    xy: np.ndarray
    yaw: np.ndarray
    dims: np.ndarray  # (N, 3) length, width, height
    palette: np.ndarray  # (N, 3, 3)
    braking: np.ndarray
    signals: np.ndarray
    category: np.ndarray

    def __len__(self) -> int:
        return len(self.model)


class Renderer:
    """Renders camera images of one map. Build once per map (the static scene is cached per map).

    `render(view, weather, camera)` draws `view` from the camera mounted on `view.ego`; `camera`
    overrides the renderer's default camera for one call (the augmented and rear views).
    """

    def __init__(
        self, roadmap: RoadMap, camera: CameraSpec = FRONT_CAMERA, *, antialias: bool = True
    ) -> None:
        self.map = roadmap
        self.scene: StaticScene = static_scene(roadmap)
        self.camera = camera
        self.line = cv2.LINE_AA if antialias else cv2.LINE_8
        self.stats = RenderStats()
        self._backgrounds: dict[tuple[CameraSpec, Weather], np.ndarray] = {}
        self._passes: dict[tuple[CameraSpec, Weather], tuple[int, np.ndarray, np.ndarray] | None] = {}
        self._palettes: dict[tuple[str, ActorKind], np.ndarray] = {}

    # --- public ---------------------------------------------------------------------------------

    def render(
        self, view: WorldView, weather: Weather | str = "clear", camera: CameraSpec | None = None
    ) -> np.ndarray:
        """The camera image (H, W, 3) BGR uint8 of `view` from the ego's camera."""
        if view.ego is None:
            raise ValueError("cannot render a camera view of a world without an ego")
        if view.map is not self.map:
            raise ValueError(f"this renderer draws map {self.map.name!r}, the view is of {view.map.name!r}")
        spec = camera or self.camera
        w = weather if isinstance(weather, Weather) else Weather.preset(weather)
        ego = view.ego
        pose = spec.pose(ego.x, ego.y, ego.yaw)
        img = self._background(spec, w, pose).copy()
        calls = self._sun(img, spec, pose, w)
        calls += self._draw_ground(img, spec, pose, w)
        actors = self._visible_actors(view, spec, pose)
        calls += self._draw_shadows(img, spec, pose, actors)
        ground_pass = self._ground_pass(spec, w)
        if ground_pass is not None:
            row0, mul, add = ground_pass
            rows = img[row0:]
            cv2.multiply(rows, mul, dst=rows, scale=1.0 / 255.0)
            cv2.add(rows, add, dst=rows)
        faces, calls_objects = self._draw_objects(img, view, spec, pose, w, actors)
        calls += calls_objects
        if w.rain > 0:
            calls += self._rain(img, spec, w, view.step)
        self.stats.faces = faces
        self.stats.calls = calls
        return img

    # --- background and ground ------------------------------------------------------------------

    def _background(self, spec: CameraSpec, w: Weather, pose: CameraPose) -> np.ndarray:
        key = (spec, w)
        img = self._backgrounds.get(key)
        if img is None:
            img = self._backgrounds[key] = _background(spec, w, pose.horizon_row(spec), self._ground_light(w))
        return img

    @staticmethod
    def _ground_light(w: Weather) -> float:
        """The light on an upward face; at night the ground pass applies it per pixel instead."""
        return 1.0 if w.night else w.ambient + w.sun_strength * max(0.0, w.sun[2]) + 0.05

    def _ground_colours(self, w: Weather) -> dict[str, tuple[float, float, float]]:
        light = self._ground_light(w)
        out = {}
        for material, base in GROUND_BASE.items():
            c = np.array(base) * np.array(w.tint) * light * (WET[material] if w.wet else 1.0)
            out[material] = tuple(float(v) for v in np.clip(c, 0, 255))
        return out

    def _draw_ground(self, img: np.ndarray, spec: CameraSpec, pose: CameraPose, w: Weather) -> int:
        colours = self._ground_colours(w)
        by_layer: list[list[np.ndarray]] = [[] for _ in GROUND_LAYERS]
        for batch in (self.scene.quads, self.scene.polys):
            _project_batch(batch, pose, spec, by_layer)
        calls = 0
        for (name, material), polys in zip(GROUND_LAYERS, by_layer, strict=True):
            if polys:
                line = self.line if material in ("white", "yellow") else cv2.LINE_8
                cv2.fillPoly(img, polys, colours[material], line, SHIFT)
                calls += 1
        return calls

    def _ground_pass(self, spec: CameraSpec, w: Weather) -> tuple[int, np.ndarray, np.ndarray] | None:
        key = (spec, w)
        if key not in self._passes:
            self._passes[key] = _ground_pass(spec, w)
        return self._passes[key]

    def _sun(self, img: np.ndarray, spec: CameraSpec, pose: CameraPose, w: Weather) -> int:
        """A glowing sun disc where the low sun of a sunset is in view."""
        if w.name != "sunset":
            return 0
        far = pose.position + np.asarray(w.sun) * 1000.0
        uv, z = pose.project(spec, far[None])
        if z[0] <= 0:
            return 0
        u, v = uv[0]
        r = spec.focal * 0.035
        if not (-4 * r < u < spec.width + 4 * r and -4 * r < v < spec.height + 4 * r):
            return 0
        centre = (int(u * 16), int(v * 16))
        for scale, colour in ((3.2, (110, 170, 245)), (2.0, (140, 205, 252)), (1.0, (215, 245, 255))):
            cv2.circle(img, centre, int(r * scale * 16), colour, -1, self.line, SHIFT)
        return 3

    # --- actors -----------------------------------------------------------------------------------

    def _palette(self, actor_id: str, kind: ActorKind) -> np.ndarray:
        key = (actor_id, kind)
        p = self._palettes.get(key)
        if p is None:
            if len(self._palettes) > 20000:
                self._palettes.clear()
            p = self._palettes[key] = actor_palette(actor_id, kind)
        return p

    def _visible_actors(self, view: WorldView, spec: CameraSpec, pose: CameraPose) -> _Actors:
        parts = []
        for actors, category in ((view.vehicles, _VEHICLE), (view.walkers, _WALKER)):
            if not len(actors):
                continue
            radius = np.hypot(actors.length, actors.width) / 2
            keep = np.flatnonzero(cull_circles(actors.xy, radius, pose, spec))
            if not len(keep):
                continue
            kinds = [actors.kinds[i] for i in keep]
            parts.append(_Actors(
                model=np.array([KIND_MODEL.get(k, Model.CAR) for k in kinds], dtype=int),
                xy=actors.xy[keep],
                yaw=actors.yaw[keep],
                dims=np.stack([actors.length[keep], actors.width[keep], actors.height[keep]], axis=1),
                palette=np.stack([self._palette(actors.ids[i], actors.kinds[i]) for i in keep]),
                braking=actors.braking[keep].astype(bool),
                signals=actors.signals[keep].astype(int),
                category=np.full(len(keep), category),
            ))  # fmt: skip
        if view.obstacles:
            obs = view.obstacles
            xy = np.array([[o.x, o.y] for o in obs])
            dims = np.array([[o.length, o.width, o.height] for o in obs])
            keep = np.flatnonzero(cull_circles(xy, np.hypot(dims[:, 0], dims[:, 1]) / 2, pose, spec))
            if len(keep):
                parts.append(_Actors(
                    model=np.array([obstacle_model(obs[i].kind) for i in keep], dtype=int),
                    xy=xy[keep],
                    yaw=np.array([obs[i].yaw for i in keep]),
                    dims=dims[keep],
                    palette=np.stack([self._palette(obs[i].id, ActorKind.CAR) for i in keep]),
                    braking=np.zeros(len(keep), dtype=bool),
                    signals=np.zeros(len(keep), dtype=int),
                    category=np.full(len(keep), _OBSTACLE),
                ))  # fmt: skip
        if not parts:
            z = np.zeros(0)
            return _Actors(z.astype(int), np.zeros((0, 2)), z, np.zeros((0, 3)), np.zeros((0, 3, 3)),
                           z.astype(bool), z.astype(int), z.astype(int))  # fmt: skip
        if len(parts) == 1:
            return parts[0]
        return _Actors(*(np.concatenate([getattr(p, f) for p in parts]) for f in _ACTOR_FIELDS))

    def _draw_shadows(self, img: np.ndarray, spec: CameraSpec, pose: CameraPose, actors: _Actors) -> int:
        """A dark footprint under every vehicle and obstacle: it grounds them on the road."""
        solid = (actors.category != _WALKER) & (actors.model != Model.CONE)
        if not solid.any():
            return 0
        xy, yaw, dims = actors.xy[solid], actors.yaw[solid], actors.dims[solid]
        c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        ux = np.array([0.52, -0.52, -0.52, 0.52])[None] * dims[:, :1]
        uy = np.array([0.54, 0.54, -0.54, -0.54])[None] * dims[:, 1:2]
        verts = np.zeros((len(xy), 4, 3))
        verts[..., 0] = xy[:, :1] + ux * c - uy * s
        verts[..., 1] = xy[:, 1:] + ux * s + uy * c
        polys, _ = camera_polygons(verts, pose, spec)
        if not polys:
            return 0
        cv2.fillPoly(img, polys, SHADOW, cv2.LINE_8, SHIFT)
        return 1

    def _actor_faces(self, actors: _Actors, pose: CameraPose, view: WorldView, w: Weather, obj0: int):
        """World faces of the visible actors (one template gather for all) and their emission."""
        model = actors.model
        counts = TABLE.count[model]
        total = int(counts.sum())
        if total == 0:
            return Faces.empty(), np.zeros(0)
        actor = np.repeat(np.arange(len(actors)), counts)
        first = np.cumsum(counts) - counts
        tmpl = TABLE.start[model][actor] + (np.arange(total) - first[actor])
        local = TABLE.verts[tmpl] * actors.dims[actor][:, None, :]
        c, s = np.cos(actors.yaw)[actor][:, None], np.sin(actors.yaw)[actor][:, None]
        verts = np.empty_like(local)
        verts[..., 0] = local[..., 0] * c - local[..., 1] * s + actors.xy[actor, 0][:, None]
        verts[..., 1] = local[..., 0] * s + local[..., 1] * c + actors.xy[actor, 1][:, None]
        verts[..., 2] = local[..., 2]
        normal = np.cross(verts[:, 1] - verts[:, 0], verts[:, 2] - verts[:, 0])
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
        role = TABLE.role[tmpl].astype(int)
        slot = _PALETTE_SLOT[role]
        colour = np.where(slot[:, None] >= 0, actors.palette[actor, np.maximum(slot, 0)], ROLE_COLOUR[role])
        # A part on the camera's side of a two-part actor (a truck's cab or box) is drawn last.
        order = TABLE.order[tmpl].astype(int)
        flip = TABLE.flip[tmpl]
        if flip.any():
            to_cam = pose.position[:2] - actors.xy
            side = np.sign(to_cam[:, 0] * np.cos(actors.yaw) + to_cam[:, 1] * np.sin(actors.yaw))
            order = order + 20 * (flip * side[actor] > 0)
        emit = np.zeros(total)
        phase = int(view.time * 3.0) % 2  # indicators and light bars at 1.5 Hz
        emit[role == Role.TAIL] = np.where(
            actors.braking[actor[role == Role.TAIL]], 1.0, 0.55 if w.night else 0.0
        )
        if w.night:
            emit[role == Role.HEADLAMP] = 1.0
        sig = actors.signals[actor]
        left = ((sig & BLINK_LEFT) > 0) | ((sig & BLINK_BOTH) > 0)
        right = ((sig & BLINK_RIGHT) > 0) | ((sig & BLINK_BOTH) > 0)
        emit[(role == Role.IND_LEFT) & left & (phase == 0)] = 1.0
        emit[(role == Role.IND_RIGHT) & right & (phase == 0)] = 1.0
        emit[role == Role.BAR_RED] = 1.0 if phase == 0 else 0.35
        emit[role == Role.BAR_BLUE] = 0.35 if phase == 0 else 1.0
        faces = Faces(
            verts, normal, colour, role, order, actor + obj0, TABLE.detail[tmpl], np.full(total, -1)
        )
        return faces, emit

    def _cone_boards(self, actors: _Actors, obj0: int) -> Boards | None:
        cones = np.flatnonzero(actors.model == Model.CONE)
        if not len(cones):
            return None
        n = len(cones)
        base = np.concatenate([actors.xy[cones], np.zeros((n, 1))], axis=1)
        wdt, hgt = actors.dims[cones, 1], actors.dims[cones, 2]
        band = base.copy()
        band[:, 2] = hgt * 0.45
        return Boards(
            base=np.concatenate([base, band]),
            height=np.concatenate([hgt, hgt * 0.2]),
            w0=np.concatenate([wdt, wdt * 0.6]),
            w1=np.concatenate([wdt * 0.12, wdt * 0.42]),
            shape=np.zeros(2 * n, dtype=int),
            colour=np.concatenate(
                [np.tile(ROLE_COLOUR[Role.ORANGE], (n, 1)), np.tile(ROLE_COLOUR[Role.WHITE], (n, 1))]
            ),
            role=np.full(2 * n, int(Role.FIXED)),
            order=np.repeat([0, 1], n),
            obj=np.tile(cones + obj0, 2),
            detail=np.zeros(2 * n, dtype=bool),
        )

    # --- objects -----------------------------------------------------------------------------------

    def _draw_objects(self, img, view, spec: CameraSpec, pose: CameraPose, w: Weather, actors: _Actors):
        scene = self.scene
        cam = pose.position
        n_static = len(scene.radius)
        keep_obj = cull_circles(scene.centre[:, :2], scene.radius, pose, spec)
        # Per-object depth (for the painter's sort, fog, headlights), static objects then actors.
        centres = np.concatenate([scene.centre, np.concatenate([actors.xy, actors.dims[:, 2:] / 2], axis=1)])
        dist = np.linalg.norm(centres - cam, axis=1)
        detail_ok = dist < DETAIL_DISTANCE
        detail_ok[:n_static] |= (scene.kind == 0) & (dist[:n_static] < DETAIL_DISTANCE * 1.6)

        static = scene.faces.take(np.flatnonzero(keep_obj[scene.faces.obj]))
        static_emit = self._static_emission(static, view, w)
        boards = scene.boards.take(np.flatnonzero(keep_obj[scene.boards.obj]))
        board_emit = np.where(boards.role == Role.STREETLAMP, 1.0 if w.night else 0.0, 0.0)
        dyn, dyn_emit = self._actor_faces(actors, pose, view, w, n_static)
        cone_boards = self._cone_boards(actors, n_static)
        parts, emits = [static, _board_faces(boards, cam)], [static_emit, board_emit]
        parts.append(dyn)
        emits.append(dyn_emit)
        if cone_boards is not None:
            parts.append(_board_faces(cone_boards, cam))
            emits.append(np.zeros(len(cone_boards)))
        faces = Faces.concat(parts)
        emit = np.concatenate(emits)
        if not len(faces):
            self.stats.objects = {}
            return 0, 0

        # Back faces, far small parts and unlit halos go before any projection work.
        facing = np.einsum("fd,fd->f", faces.normal, cam - faces.verts[:, 0]) > 0
        two_sided = ~faces.normal.any(axis=1)
        halo = (faces.role >= Role.HALO_RED) & (faces.role <= Role.HALO_GREEN)
        keep = (
            (facing | two_sided) & (~faces.detail | detail_ok[faces.obj] | (emit > 0)) & (~halo | (emit > 0))
        )
        idx = np.flatnonzero(keep)
        polys, on = camera_polygons(faces.verts[idx], pose, spec)
        if not polys:
            self.stats.objects = {}
            return 0, 0
        sel = idx[on]
        obj = faces.obj[sel]
        colours = self._face_colours(faces, sel, emit[sel], obj, dist, centres, view, w)
        order = np.lexsort((faces.order[sel], obj, -dist[obj]))
        obj_s, ord_s, col_s = obj[order], faces.order[sel][order], colours[order]
        same = (obj_s[1:] == obj_s[:-1]) & (ord_s[1:] == ord_s[:-1]) & np.all(col_s[1:] == col_s[:-1], axis=1)
        starts = np.flatnonzero(np.concatenate([[True], ~same]))
        ends = np.append(starts[1:], len(order))
        col_list = col_s.tolist()
        line = self.line
        for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
            if b - a == 1:
                cv2.fillConvexPoly(img, polys[order[a]], col_list[a], line, SHIFT)
            else:
                cv2.fillPoly(img, [polys[i] for i in order[a:b]], col_list[a], line, SHIFT)
        self._count(obj, n_static, actors.category)
        return len(sel), len(starts)

    def _count(self, obj: np.ndarray, n_static: int, actor_category: np.ndarray) -> None:
        seen = np.unique(obj)
        static = seen[seen < n_static]
        cats = np.concatenate([self.scene.kind[static], actor_category[seen[seen >= n_static] - n_static]])
        counts = np.bincount(cats, minlength=len(CATEGORIES))
        self.stats.objects = {name: int(n) for name, n in zip(CATEGORIES, counts, strict=True) if n}

    def _static_emission(self, faces: Faces, view: WorldView, w: Weather) -> np.ndarray:
        """Signal lamps light by their head's state; windows and street lamps at night."""
        emit = np.zeros(len(faces))
        lamp = faces.head >= 0
        if lamp.any():
            heads = np.unique(faces.head[lamp])
            lit = np.full(len(self.scene.heads), -1)
            for h in heads.tolist():
                state = view.lane_signal(self.scene.heads[h].lane)
                lit[h] = _SIGNAL_LAMP[state] if state is not None else -1
            role = faces.role
            for k, (lamp_role, halo_role) in enumerate(
                ((Role.LAMP_RED, Role.HALO_RED), (Role.LAMP_YELLOW, Role.HALO_YELLOW),
                 (Role.LAMP_GREEN, Role.HALO_GREEN))
            ):  # fmt: skip
                on = lamp & (lit[np.maximum(faces.head, 0)] == k)
                emit[on & ((role == lamp_role) | (role == halo_role))] = 1.0
        if w.night:
            emit[faces.role == Role.WINDOW_LIT] = 0.85
        return emit

    def _face_colours(self, faces, sel, emit, obj, dist, centres, view, w: Weather) -> np.ndarray:
        """Final BGR per face: shaded by the sun and sky, lit by the headlights at night, lamps glowing,
        then faded into the fog by the object's distance."""
        n = faces.normal[sel]
        sun = np.asarray(w.sun) / np.linalg.norm(w.sun)
        two_sided = ~n.any(axis=1)
        shade = w.ambient + w.sun_strength * np.maximum(n @ sun, 0.0) + 0.08 * n[:, 2]
        shade = np.where(two_sided, w.ambient + 0.45 * w.sun_strength, shade)
        if w.night:
            ego = view.ego
            fwd = np.array([math.cos(ego.yaw), math.sin(ego.yaw), 0.0])
            rel = centres[obj, :2] - (ego.x, ego.y)
            local = np.stack([rel @ fwd[:2], rel[:, 0] * -fwd[1] + rel[:, 1] * fwd[0]], axis=1)
            toward = np.where(two_sided, 0.7, np.maximum(-(n @ fwd), 0.0))
            shade = shade + 1.1 * headlight(local) * (0.3 + 0.7 * toward)
        base = faces.colour[sel] * np.asarray(w.tint)
        lit = base * shade[:, None]
        e = emit[:, None]
        col = lit * (1 - e) + _LIT_TABLE[faces.role[sel]] * e
        if w.fog_distance:
            alpha = 1.0 - np.exp(-3.0 * dist[obj] / w.fog_distance)
            alpha = np.where(emit > 0, alpha * 0.6, alpha)[:, None]
            col = col * (1 - alpha) + np.asarray(w.fog_colour) * alpha
        return np.clip(col, 0, 255).astype(np.uint8)

    def _rain(self, img: np.ndarray, spec: CameraSpec, w: Weather, step: int) -> int:
        """Streaks: short slanted light lines, fresh every frame."""
        rng = np.random.default_rng(step)
        n = int(w.rain * spec.width * spec.height / 420)
        length = rng.uniform(0.03, 0.08, n) * spec.height
        x0 = rng.uniform(0, spec.width, n)
        y0 = rng.uniform(-0.1 * spec.height, spec.height, n)
        seg = np.stack([np.stack([x0, y0], 1), np.stack([x0 + 0.18 * length, y0 + length], 1)], axis=1)
        cv2.polylines(img, list(np.rint(seg * 16).astype(np.int32)), False, RAIN, 1, cv2.LINE_AA, SHIFT)
        return 1


_ACTOR_FIELDS = ("model", "xy", "yaw", "dims", "palette", "braking", "signals", "category")


def _project_batch(batch: GroundBatch, pose: CameraPose, spec: CameraSpec, by_layer: list[list]) -> None:
    """Cull, clip and project a ground batch; append each polygon to its layer's list."""
    if not len(batch.layer):
        return
    keep = np.flatnonzero(cull_circles(batch.centre, batch.radius, pose, spec))
    polys, on = camera_polygons(batch.verts[keep], pose, spec)
    if not polys:
        return
    layers = batch.layer[keep[on]].tolist()
    for layer, poly in zip(layers, polys, strict=True):
        by_layer[layer].append(poly)


def _board_faces(boards: Boards, cam: np.ndarray) -> Faces:
    """Billboards as two-sided faces turned towards the camera."""
    n = len(boards)
    if n == 0:
        return Faces.empty()
    d = boards.base[:, :2] - cam[:2]
    norm = np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-6)
    side = np.concatenate([np.stack([d[:, 1], -d[:, 0]], axis=1) / norm, np.zeros((n, 1))], axis=1)
    up = np.array([0.0, 0.0, 1.0])
    verts = np.empty((n, K, 3))
    b, h = boards.base, boards.height[:, None]
    w0, w1 = boards.w0[:, None] / 2, boards.w1[:, None] / 2
    verts[:, 0] = b - side * w0
    verts[:, 1] = b + side * w0
    verts[:, 2] = b + side * w1 + up * h
    verts[:, 3:] = (b - side * w1 + up * h)[:, None]
    octagon = boards.shape == BOARD_OCTAGON
    if octagon.any():
        ang = np.pi / 8 + np.arange(K) * np.pi / 4
        r = boards.w0[octagon][:, None, None]
        verts[octagon] = b[octagon][:, None] + r * (
            np.cos(ang)[None, :, None] * side[octagon][:, None] + np.sin(ang)[None, :, None] * up
        )
    return Faces(verts, np.zeros((n, 3)), boards.colour, boards.role, boards.order, boards.obj, boards.detail,
                 np.full(n, -1))  # fmt: skip


def headlight(points: np.ndarray) -> np.ndarray:
    """The ego's headlight on ground points (N, 2) in the ego frame: 1 in the beam close ahead,
    falling off with distance and outside a cone of about 25 degrees either side."""
    dx = points[..., 0] - 2.0
    dy = points[..., 1]
    ang = np.abs(np.arctan2(dy, np.maximum(dx, 1e-6)))
    cone = np.clip((0.55 - ang) / 0.2, 0.0, 1.0)
    dist = np.hypot(dx, dy)
    fall = 1.0 / (1.0 + (dist / 24.0) ** 2)
    return np.where(dx > 0, cone * fall, 0.0)


def _background(spec: CameraSpec, w: Weather, horizon: float, ground_light: float) -> np.ndarray:
    """The sky gradient above the horizon and the bare ground below it."""
    h, width = spec.height, spec.width
    rows = np.arange(h, dtype=float)
    t = np.clip(rows / max(horizon, 1.0), 0.0, 1.0)[:, None] ** 0.7
    sky = np.asarray(w.sky_top) * (1 - t) + np.asarray(w.sky_horizon) * t
    ground = np.clip(np.asarray(w.ground) * np.asarray(w.tint) * ground_light, 0, 255)
    col = np.where((rows >= horizon)[:, None], ground, sky)
    img = np.repeat(col[:, None, :], width, axis=1).astype(np.uint8)
    if w.night:  # a few stars
        rng = np.random.default_rng(spec.width * 7 + spec.height)
        n = spec.width * spec.height // 900
        ys = rng.integers(0, max(1, int(horizon * 0.8)), n)
        xs = rng.integers(0, width, n)
        img[ys, xs] = rng.integers(90, 200, (n, 1))
    return img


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
    t = np.where(down, -pose.position[2] / np.where(down, rays[..., 2], -1.0), np.inf)
    hit = pose.position[:2] + rays[..., :2] * np.where(down, t, 0.0)[..., None]
    dist = np.where(down, t * np.linalg.norm(rays, axis=-1), np.inf)
    mul = np.ones(u.shape)
    if w.night:
        light = w.ambient + w.sun_strength * max(0.0, w.sun[2]) + 1.1 * np.where(down, headlight(hit), 0.0)
        mul = np.clip(light, 0.0, 1.0)
    if w.fog_distance:
        alpha = np.where(down, 1.0 - np.exp(-3.0 * dist / w.fog_distance), 1.0)
    else:
        alpha = np.zeros(u.shape)
    m = np.clip(255.0 * (mul * (1 - alpha))[..., None] * np.ones(3), 0, 255).astype(np.uint8)
    a = np.clip(alpha[..., None] * np.asarray(w.fog_colour), 0, 255).astype(np.uint8)
    return row0, m, a
