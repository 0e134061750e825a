"""Culling and the frame's face table: of the static items near the frame's cameras (a subset of the
map kept per LOCAL_CELL grid cell) and the actors, those some camera may see (a bounding-circle
cull per camera, then occlusion by the buildings in view), with their faces, emission, centres
and categories, built once per frame for every camera of it."""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from datagen.camera.actors import NONE, ActorModels, actor_columns, actor_faces
from datagen.camera.camera import CameraPose, CameraSpec
from datagen.camera.faces import GROUND, Faces
from datagen.camera.models import ACTOR_LOD_DISTANCE, SIGNAL_LAMPS, Role
from datagen.camera.polygons import cull_circles, occluded
from datagen.camera.scene import StaticScene
from datagen.camera.weather import Weather
from expert.world import Signal, WorldView

# A frame draws from the static items near its cameras (`Renderer._local`): those some camera within
# LOCAL_SPREAD of the first camera's cell of a LOCAL_CELL grid could keep. The most recently used
# LOCAL_SCENES of them are kept.
LOCAL_CELL = 50.0
LOCAL_SPREAD = 10.0
LOCAL_SCENES = 128
# Which lamp (0 red, 1 yellow, 2 green) a signal lights; none when off.
_SIGNAL_LAMP = {Signal.RED: 0, Signal.YELLOW: 1, Signal.GREEN: 2, Signal.GREEN_PRIORITY: 2, Signal.OFF: -1}
# The lamp (0 red, 1 yellow, 2 green) a lamp or halo face belongs to; -3 for other faces.
_ROLE_LAMP = np.full(len(Role), -3)
for _k, _roles in enumerate(SIGNAL_LAMPS):
    _ROLE_LAMP[list(_roles)] = _k


@dataclass
class FrameTable:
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
class Local:
    """The static items near one place (a `StaticScene.subset`), with the per-item columns every
    frame there uses."""

    scene: StaticScene
    category: np.ndarray  # (I,) each item's class for statistics (ground 0: never counted)
    standing: np.ndarray  # (I,) upright: may be hidden behind a building

    @staticmethod
    def of(scene: StaticScene) -> Local:
        return Local(scene, np.where(scene.kind == GROUND, 0, scene.kind), scene.kind != GROUND)


class FrameTables:
    """Builds each frame's table for one map's static scene, keeping what frames share: the static
    items near each place (the most recent LOCAL_SCENES of them), the view's actor columns, each
    actor's model and each signal head's lamp per light state."""

    def __init__(self, scene: StaticScene) -> None:
        self.scene = scene
        self.actors = ActorModels()
        self._lamp_cache: dict[tuple[int, str], int] = {}
        self._columns: tuple[WorldView | None, tuple] = (None, ())
        self._locals: OrderedDict[tuple | None, Local] = OrderedDict()

    def build(
        self, view: WorldView, specs: tuple[CameraSpec, ...], poses: list[CameraPose],
        lenses: list[list[int]], w: Weather,
    ) -> FrameTable:  # fmt: skip
        """All faces that some camera may see, their emission, and per item a centre and a category.

        Static items and actors are culled together, per camera: one bounding-circle test against
        its view (the cameras of each of `lenses` side by side), then one occlusion test of
        everything upright against the buildings in view (every camera's at once).
        """
        local = self.near(specs, poses)
        scene = local.scene
        n_static = len(scene.kind)
        if self._columns[0] is not view:  # every render of a frame shares them
            self._columns = (view, actor_columns(view))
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
        flip = (NONE, NONE, np.zeros((0, 2)), np.zeros((0, 2)))
        if n_act:
            kept = keep[n_static:].nonzero()[0]
            rel = cols[1][kept, :2] - poses[0].position[:2]
            far = rel[:, 0] ** 2 + rel[:, 1] ** 2 > ACTOR_LOD_DISTANCE**2
            actors = self.actors.select(view, cols, kept, far)
            if len(actors):
                faces, actor_emit, actor, sign = actor_faces(actors, view, w, n_static)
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
        return FrameTable(
            scene, Faces.concat(parts), np.concatenate(emits), centre, category, seen, boards, *flip
        )

    def near(self, specs: tuple[CameraSpec, ...], poses: list[CameraPose]) -> Local:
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
        local = self._locals[key] = Local.of(scene)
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
