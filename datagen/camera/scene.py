"""The static part of the camera's world, built once per RoadMap and shared by every frame.

Two kinds of geometry come out of a map:

- ground layers, flat polygons on z = 0 drawn in a fixed order (road, junctions, sidewalks,
  kerbs, centre lines, lane markings, stop lines, crosswalk stripes), each layer one batch
  filled by one cv2 call per frame. Polygons of one layer must not overlap: cv2 fills a batch
  with the even-odd rule, so an overlap would punch a hole. That is why junction areas and lane
  strips, which touch, are separate layers of the same colour.
- objects that stand up (buildings, trees, street lamps, traffic lights, stop signs), sorted by
  depth per frame and drawn over the ground with the dynamic actors. Their faces are stored as
  one padded array so a frame culls and transforms all of them in a few numpy calls; thin upright
  things (poles, trunks, tree crowns) are camera-facing billboards, built per frame from a base
  point, a height and a width.

Scenery (buildings, trees, lamps) is placed beyond the sidewalks by a random generator seeded
from the map, checked against a raster of the paved area, so the same map always looks the same
and nothing stands on a road.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, field

import numpy as np

from datagen.camera.builder import SceneBuilder, SignalHead
from datagen.camera.faces import GROUND, HALO, OBJECT_NAMES, REACH, TWO_SIDED, Faces
from datagen.camera.models import ROLE_COLOUR, K, Role
from datagen.camera.planar import bounding_circle, lift, triangulate
from datagen.camera.polygons import pad
from datagen.camera.roads import add_ground
from datagen.camera.scenery import add_scenery
from datagen.camera.signals import add_signals
from expert.world import RoadMap


@dataclass(frozen=True)
class Occluders:
    """Buildings as occluders: their item, footprint (B, 4, 2) and height. Something wholly behind a
    building, as seen from the camera, and no taller than it is hidden and need not be drawn."""

    item: np.ndarray
    foot: np.ndarray
    top: np.ndarray


@dataclass
class StaticScene:
    """Everything static the camera draws for one map (see the module docstring).

    Items are the units of culling and of the painter's sort: one per ground polygon and one per
    upright object, each with a bounding circle on the ground and a centre height. Billboard faces
    (`board_index` >= 0) get their vertices per frame: base + a * side + b * up, where side is the
    horizontal direction across the line of sight.
    """

    centre: np.ndarray  # (I, 3)
    radius: np.ndarray  # (I,)
    kind: np.ndarray  # (I,) GROUND or an object class
    faces: Faces  # sorted by item
    board_index: np.ndarray  # (F,)
    board_base: np.ndarray  # (B, 3)
    board_a: np.ndarray  # (B, K)
    board_b: np.ndarray  # (B, K)
    heads: list[SignalHead]
    top: np.ndarray  # (I,) the highest point of each item
    reach: np.ndarray  # (I,) the distance beyond which an item is not drawn (inf: the camera's far plane)
    occluders: Occluders
    counts: dict[str, int] = field(default_factory=dict)

    def subset(self, keep: np.ndarray) -> StaticScene:
        """The items `keep` (ascending indices) with their faces and occluders, renumbered in
        order, so every sort by item comes out as in the whole scene. Billboards and signal heads
        keep their tables (faces index into them); `counts` stays the whole map's."""
        number = np.full(len(self.kind), -1, dtype=np.int32)
        number[keep] = np.arange(len(keep), dtype=np.int32)
        rows = (number[self.faces.item] >= 0).nonzero()[0]
        faces = self.faces.take(rows)
        faces.i[:, 2] = number[faces.i[:, 2]]  # take copied the table
        occ = self.occluders
        blocks = (number[occ.item] >= 0).nonzero()[0]
        return StaticScene(
            centre=self.centre[keep],
            radius=self.radius[keep],
            kind=self.kind[keep],
            faces=faces,
            board_index=self.board_index[rows],
            board_base=self.board_base,
            board_a=self.board_a,
            board_b=self.board_b,
            heads=self.heads,
            top=self.top[keep],
            reach=self.reach[keep],
            occluders=Occluders(number[occ.item[blocks]], occ.foot[blocks], occ.top[blocks]),
            counts=self.counts,
        )


_SCENES: weakref.WeakKeyDictionary[RoadMap, StaticScene] = weakref.WeakKeyDictionary()


def static_scene(roadmap: RoadMap) -> StaticScene:
    """The static scene of a map, built on first use and cached for as long as the map lives."""
    scene = _SCENES.get(roadmap)
    if scene is None:
        scene = _SCENES[roadmap] = build_static_scene(roadmap)
    return scene


def build_static_scene(roadmap: RoadMap) -> StaticScene:
    """The static scene of a map, built afresh (about a second for a 5x5 town): the same map gives
    the same scene, scenery included."""
    builder = SceneBuilder(roadmap)
    add_ground(builder)
    add_signals(builder)
    add_scenery(builder)
    _ground_rows(builder)
    return _pack(builder)


def _ground_rows(builder: SceneBuilder) -> None:
    """Every ground quad its own item; polygons with more than K vertices cut into triangles."""
    up = np.array([0.0, 0.0, 1.0])
    for layer, quads in builder.quads:
        for quad in quads:
            item = builder.item(*bounding_circle(quad), GROUND)
            builder.rows.append((lift(quad), up, None, int(Role.FIXED), 0, item, False, -1, layer))
    for layer, poly in builder.polys:
        item = builder.item(*bounding_circle(poly), GROUND)
        pieces = [poly] if len(poly) <= K else [poly[list(t)] for t in triangulate(poly)]
        for piece in pieces:
            builder.rows.append((lift(piece), up, None, int(Role.FIXED), 0, item, False, -1, layer))


def _pack(builder: SceneBuilder) -> StaticScene:
    cols = list(zip(*builder.rows, strict=True))
    role = np.array(cols[3], dtype=int)
    # A face without a colour of its own wears its role's (glass, lamps, a signal's housing).
    colour = np.array([ROLE_COLOUR[r] if c is None else c for c, r in zip(cols[2], role, strict=True)])
    normal = np.array(cols[1], dtype=np.float32)
    flags = (np.array(cols[6], dtype=int)
             + (~normal.any(axis=1)) * TWO_SIDED
             + np.isin(role, [Role.HALO_RED, Role.HALO_YELLOW, Role.HALO_GREEN]) * HALO)  # fmt: skip
    verts = pad(list(cols[0]), K).astype(np.float32)
    faces = Faces.build(verts, normal, colour, role, cols[4], cols[5], flags, cols[7], cols[8])
    rows = sorted(builder.boards)
    board_index = np.full(len(role), -1)
    board_index[rows] = np.arange(len(rows))
    order = np.argsort(faces.item, kind="stable")
    kind = np.array([it[2] for it in builder.items], dtype=int)
    top = np.zeros(len(builder.items))
    row_top = verts[..., 2].max(axis=1).astype(float)
    for r, (_base, _a, b) in builder.boards.items():
        row_top[r] += float(np.max(b))
    np.maximum.at(top, np.array(cols[5]), row_top)
    occ = builder.occluders
    return StaticScene(
        centre=np.array([it[0] for it in builder.items], dtype=float),
        radius=np.array([it[1] for it in builder.items], dtype=float),
        kind=kind,
        faces=faces.take(order),
        board_index=board_index[order],
        board_base=np.array([builder.boards[r][0] for r in rows], dtype=np.float32).reshape(-1, 3),
        board_a=np.array([builder.boards[r][1] for r in rows], dtype=np.float32).reshape(-1, K),
        board_b=np.array([builder.boards[r][2] for r in rows], dtype=np.float32).reshape(-1, K),
        heads=builder.heads,
        top=top,
        reach=np.array([REACH.get(k, np.inf) for k in kind]),
        occluders=Occluders(
            item=np.array([o[0] for o in occ], dtype=int),
            foot=np.array([o[1] for o in occ], dtype=float).reshape(-1, 4, 2),
            top=np.array([o[2] for o in occ], dtype=float),
        ),
        counts={name: int(np.sum(kind == i)) for i, name in enumerate(OBJECT_NAMES)},
    )
