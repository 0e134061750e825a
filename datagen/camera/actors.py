"""Actor instancing: the vehicles, walkers and obstacles of a frame as columns, each with its model
(its far stand-in beyond ACTOR_LOD_DISTANCE) and palette, turned into world faces by one gather
from the template table of all models, with the lamps each one lights this frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from datagen.camera.faces import DETAIL, LAYER, OBJECT_NAMES, Faces
from datagen.camera.models import (
    FAR_MODEL,
    KIND_MODEL,
    SHADOW,
    TABLE,
    Emit,
    Model,
    obstacle_model,
)
from datagen.camera.paint import actor_palette
from datagen.camera.weather import Weather
from expert.world import ActorKind, WorldView

# SUMO's vehicle signal bits (Actors.signals); another backend maps its own onto these.
BLINK_RIGHT, BLINK_LEFT, BLINK_BOTH = 1, 2, 4

# Item categories for statistics: static object classes, then the dynamic ones.
CATEGORIES = (*OBJECT_NAMES, "vehicle", "walker", "obstacle")
VEHICLE, WALKER, OBSTACLE = len(OBJECT_NAMES), len(OBJECT_NAMES) + 1, len(OBJECT_NAMES) + 2


@dataclass
class ActorBatch:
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


NONE = np.zeros(0, int)
_EMPTY = ActorBatch(NONE, np.zeros((0, 2)), np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3, 3)),
                        NONE.astype(bool), NONE, NONE, NONE)  # fmt: skip


def actor_columns(view: WorldView):
    """Every vehicle, walker and obstacle of a view as columns: yaw, centre (x, y, half height), dims,
    bounding radius, category, ids, kinds."""
    veh, walk, obs = view.vehicles, view.walkers, view.obstacles
    parts = [a for a in (veh, walk) if len(a)]
    yaw = [a.yaw for a in parts]
    dims = [np.column_stack([a.length, a.width, a.height]) for a in parts]
    xy = [a.xy for a in parts]
    cat = [np.full(len(veh), VEHICLE), np.full(len(walk), WALKER)]
    if obs:
        yaw.append(np.array([o.yaw for o in obs]))
        dims.append(np.array([[o.length, o.width, o.height] for o in obs]))
        xy.append(np.array([[o.x, o.y] for o in obs]))
        cat.append(np.full(len(obs), OBSTACLE))
    if not xy:
        z = np.zeros(0)
        return z, np.zeros((0, 3)), np.zeros((0, 3)), z, z.astype(int), (), ()
    dims_a = np.concatenate(dims)
    centre = np.column_stack([np.concatenate(xy), dims_a[:, 2] / 2])
    radius = np.sqrt(dims_a[:, 0] ** 2 + dims_a[:, 1] ** 2) / 2
    ids = veh.ids + walk.ids + tuple(o.id for o in obs)
    kinds = veh.kinds + walk.kinds + (ActorKind.CAR,) * len(obs)
    return np.concatenate(yaw), centre, dims_a, radius, np.concatenate(cat), ids, kinds


class ActorModels:
    """Each actor's model and palette row, worked out once per actor and kept for the renderer's life."""

    def __init__(self) -> None:
        self._rows: dict[tuple[str, ActorKind, str | None], tuple[int, int]] = {}
        self._palette_list: list[np.ndarray] = []
        self._palette_array = np.zeros((0, 3, 3), np.float32)

    def _row(self, actor_id: str, kind: ActorKind, obstacle: str | None) -> tuple[int, int]:
        """An actor's row in `_palette_table` and its model, worked out once per actor."""
        key = (actor_id, kind, obstacle)
        row = self._rows.get(key)
        if row is None:
            if len(self._rows) >= 50000:  # a very long run: start over rather than grow
                self._rows.clear()
                self._palette_list.clear()
                self._palette_array = np.zeros((0, 3, 3), np.float32)
            model = obstacle_model(obstacle) if obstacle is not None else KIND_MODEL.get(kind, Model.CAR)
            row = self._rows[key] = (len(self._palette_list), int(model))
            self._palette_list.append(actor_palette(actor_id, kind))
        return row

    def _palette_table(self) -> np.ndarray:
        if len(self._palette_array) != len(self._palette_list):
            self._palette_array = np.array(self._palette_list, dtype=np.float32).reshape(-1, 3, 3)
        return self._palette_array

    def select(self, view: WorldView, cols, keep: np.ndarray, far: np.ndarray) -> ActorBatch:
        """The kept rows (indices into vehicles, then walkers, then obstacles) as model columns; those
        `far` away get their model's simpler stand-in."""
        if not len(keep):
            return _EMPTY
        veh, walk, obs = view.vehicles, view.walkers, view.obstacles
        ids, kinds = cols[5], cols[6]
        n_veh, n_moving = len(veh), len(veh) + len(walk)
        found = [
            self._row(ids[i], kinds[i], obs[i - n_moving].kind if i >= n_moving else None)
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
        return ActorBatch(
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


def actor_faces(actors: ActorBatch, view: WorldView, w: Weather, item0: int):
    """World faces of the actors (one template gather for all of them, shadows included), their
    emission, each face's actor and its part's flip sign (non-zero for the two parts of a truck,
    whose drawing order depends on the camera's side: `FrameTable.order`)."""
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
    colour = np.where((slot >= 0)[:, None], actors.palette[actor, np.maximum(slot, 0)], TABLE.colour[tmpl])
    layer = np.where(TABLE.layer[tmpl] == SHADOW, LAYER["shadow"], -1)
    faces = Faces.build(verts, normal, colour, TABLE.role[tmpl], TABLE.order[tmpl],
                        actors.index[actor] + item0, TABLE.detail[tmpl] * DETAIL, -1, layer)  # fmt: skip
    emit = actor_emission(actors, view, w)[actor, TABLE.emit[tmpl]]
    return faces, emit, actor, TABLE.flip[tmpl]


def actor_emission(actors: ActorBatch, view: WorldView, w: Weather) -> np.ndarray:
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
