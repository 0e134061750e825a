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

import math
import weakref
import zlib
from dataclasses import dataclass, field

import cv2
import numpy as np

from datagen.camera.models import ROLE_COLOUR, SIGNAL_LAMPS, K, Role
from datagen.camera.polygons import pad
from expert.world import LaneKind, RoadMap, StopLine

# Ground layers in draw order: (name, material).
GROUND_LAYERS: tuple[tuple[str, str], ...] = (
    ("road", "road"),
    ("junction", "road"),
    ("sidewalk", "sidewalk"),
    ("walkingarea", "sidewalk"),
    ("kerb", "kerb"),
    ("centre", "yellow"),
    ("marking", "white"),
    ("stopline", "white"),
    ("crosswalk", "white"),
    ("shadow", "shadow"),  # under actors; their templates carry these faces
)
LAYER = {name: i for i, (name, _) in enumerate(GROUND_LAYERS)}

MARKING_WIDTH = 0.15
CENTRE_WIDTH = 0.2
DASH, GAP = 3.0, 6.0
STOP_LINE_WIDTH = 0.45
KERB_WIDTH = 0.3

_OCT_ANGLES = np.pi / 8 + np.arange(8) * np.pi / 4
OCT_QUADS = ([0, 1, 2, 3], [0, 3, 4, 7], [4, 5, 6, 7])  # an octagon as three quads, all counter-clockwise
# Order flag of an octagon's three quads: the renderer fills such a run as one convex octagon (the
# first quad's vertices then the last's), one fill instead of three.
OCTAGON = 64
_Z = np.array([0.0, 0.0, 1.0])

# Item classes: ground polygons, then the static objects (for statistics and level of detail).
GROUND = -1
BUILDING, TREE, LAMP, SIGNAL, STOP_SIGN = range(5)
REACH = {LAMP: 70.0}  # street lamps are a pixel wide beyond this: left out
OBJECT_NAMES = ("building", "tree", "street lamp", "traffic light", "stop sign")


class Faces:
    """Polygons (F, K, 3) of many items, one row per face, packed into two arrays so that a frame
    selects or joins whole tables in two numpy calls instead of one per attribute.

    `f` (float32): 12 vertex coordinates, the unit normal (zero for two-sided billboards), the base
    colour. `i` (int32): role, order, item, flags (DETAIL, TWO_SIDED, HALO), signal head (-1 none),
    ground layer (-1 upright). Ground polygons (layer >= 0, their index in GROUND_LAYERS) are filled
    per layer; upright faces are sorted by their item's depth; `item` indexes the bounding circles
    a frame culls by.
    """

    __slots__ = ("f", "i")

    def __init__(self, f: np.ndarray, i: np.ndarray) -> None:
        self.f = f
        self.i = i

    @staticmethod
    def build(verts, normal, colour, role, order, item, flags, head, layer) -> Faces:
        n = len(verts)
        f = np.empty((n, 18), dtype=np.float32)
        f[:, :12] = np.asarray(verts).reshape(n, 12)
        f[:, 12:15] = normal
        f[:, 15:18] = colour
        i = np.empty((n, 6), dtype=np.int32)
        for col, values in enumerate((role, order, item, flags, head, layer)):
            i[:, col] = values
        return Faces(f, i)

    @staticmethod
    def empty() -> Faces:
        return Faces(np.zeros((0, 18), np.float32), np.zeros((0, 6), np.int32))

    def __len__(self) -> int:
        return len(self.i)

    def take(self, index: np.ndarray) -> Faces:
        return Faces(self.f[index], self.i[index])

    @staticmethod
    def concat(parts: list[Faces]) -> Faces:
        parts = [p for p in parts if len(p)]
        if not parts:
            return Faces.empty()
        if len(parts) == 1:
            return parts[0]
        return Faces(np.concatenate([p.f for p in parts]), np.concatenate([p.i for p in parts]))

    @property
    def verts(self) -> np.ndarray:
        return self.f[:, :12].reshape(-1, K, 3)

    @property
    def normal(self) -> np.ndarray:
        return self.f[:, 12:15]

    @property
    def colour(self) -> np.ndarray:
        return self.f[:, 15:18]

    role = property(lambda self: self.i[:, 0])
    order = property(lambda self: self.i[:, 1])
    item = property(lambda self: self.i[:, 2])
    flags = property(lambda self: self.i[:, 3])
    head = property(lambda self: self.i[:, 4])
    layer = property(lambda self: self.i[:, 5])


# Face flags.
DETAIL = 1  # drawn only near the camera, unless lit
TWO_SIDED = 2  # a billboard or a thin panel: never back-face culled
HALO = 4  # the glow around a signal lamp: drawn only while lit
NEAR = 8  # drawn only within NEAR_DISTANCE, lit or not (a signal's lamp; beyond, its halo shows the colour)


@dataclass(frozen=True)
class SignalHead:
    """One traffic-light head: it shows the signal of `lane` (of light `light`); its lamps are faces
    with `head` = the head's index."""

    lane: str
    item: int
    light: str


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
    return _SceneBuilder(roadmap).build()


# ---------------------------------------------------------------------------------------------
# Plane geometry helpers


def offset_polyline(points: np.ndarray, d: float) -> np.ndarray:
    """The polyline shifted `d` metres to its left (negative: right), with mitred joints."""
    p = np.asarray(points, dtype=float)
    seg = np.diff(p, axis=0)
    length = np.linalg.norm(seg, axis=1, keepdims=True)
    t = seg / np.where(length > 1e-9, length, 1.0)
    n = np.stack([-t[:, 1], t[:, 0]], axis=1)
    vn = np.empty_like(p)
    vn[0], vn[-1] = n[0], n[-1]
    if len(p) > 2:
        m = n[:-1] + n[1:]
        m /= np.maximum(np.linalg.norm(m, axis=1, keepdims=True), 1e-9)
        cos = np.maximum(np.sum(m * n[1:], axis=1, keepdims=True), 0.35)  # limit long mitres
        vn[1:-1] = m / cos
    return p + vn * d


def strip(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Quads (M-1, 4, 2) between two polylines of M points, counter-clockwise."""
    return np.stack([right[:-1], right[1:], left[1:], left[:-1]], axis=1)


def line_quads(points: np.ndarray, width: float) -> np.ndarray:
    return strip(offset_polyline(points, width / 2), offset_polyline(points, -width / 2))


def dash_quads(points: np.ndarray, width: float, dash: float = DASH, gap: float = GAP) -> np.ndarray:
    """Dashes (D, 4, 2) along a polyline, centred so both ends have the same margin."""
    p = np.asarray(points, dtype=float)
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    total = cum[-1]
    period = dash + gap
    n = int((total + gap) // period)
    if n <= 0:
        return np.zeros((0, 4, 2))
    start = (total - (n * period - gap)) / 2 + np.arange(n) * period
    a = np.stack([np.interp(start, cum, p[:, 0]), np.interp(start, cum, p[:, 1])], axis=1)
    b = np.stack([np.interp(start + dash, cum, p[:, 0]), np.interp(start + dash, cum, p[:, 1])], axis=1)
    t = (b - a) / np.maximum(np.linalg.norm(b - a, axis=1, keepdims=True), 1e-9)
    nrm = np.stack([-t[:, 1], t[:, 0]], axis=1) * width / 2
    return np.stack([a - nrm, b - nrm, b + nrm, a + nrm], axis=1)


def _lift(points: np.ndarray) -> np.ndarray:
    """Ground points (m, 2) on z = 0: (m, 3)."""
    return np.concatenate([points, np.zeros((len(points), 1))], axis=1)


def _circle(points: np.ndarray) -> tuple[list[float], float]:
    """A bounding circle (centre on the ground, radius) of ground points (m, 2)."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    return [*((lo + hi) / 2), 0.0], float(np.linalg.norm(hi - lo)) / 2


def triangulate(poly: np.ndarray) -> list[tuple[int, int, int]]:
    """Ear-clipping triangulation of a simple polygon (m, 2), either orientation.

    Junction and walking-area outlines have up to a few dozen vertices and some are not convex;
    cut into triangles they fit the renderer's fixed K-vertex rows. A degenerate outline that
    has no ear left is finished as a fan, which at worst overdraws a sliver of the same colour.
    """
    pts = np.asarray(poly, dtype=float)
    idx = list(range(len(pts)))
    if _area(pts) < 0:
        idx.reverse()
    out: list[tuple[int, int, int]] = []
    guard = 0
    while len(idx) > 3 and guard < 4 * len(pts) ** 2:
        guard += 1
        m = len(idx)
        for k in range(m):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % m]
            a, b, c = pts[i0], pts[i1], pts[i2]
            if (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]) <= 1e-12:
                continue  # reflex or flat corner
            if any(_inside(pts[j], a, b, c) for j in idx if j not in (i0, i1, i2)):
                continue
            out.append((i0, i1, i2))
            del idx[k]
            break
        else:
            break
    out.extend((idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1))
    return out


def _inside(p, a, b, c) -> bool:
    d1 = (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
    d2 = (c[0] - b[0]) * (p[1] - b[1]) - (c[1] - b[1]) * (p[0] - b[0])
    d3 = (a[0] - c[0]) * (p[1] - c[1]) - (a[1] - c[1]) * (p[0] - c[0])
    return d1 >= 0 and d2 >= 0 and d3 >= 0


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / max(float(np.linalg.norm(v)), 1e-9)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.cross of two 3-vectors with the same arithmetic (the same bits), without its general-case
    overhead: a scene build takes tens of thousands of face normals, and np.cross was a third of it."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def _rng(roadmap: RoadMap, what: str) -> np.random.Generator:
    """A generator seeded from the map's content, not its object identity or path."""
    key = f"{what}|{len(roadmap.lanes)}|{roadmap.bounds}|" + "|".join(sorted(roadmap.lanes)[:50])
    return np.random.default_rng(zlib.crc32(key.encode()))


# ---------------------------------------------------------------------------------------------


FACADES = np.array([
    (165, 190, 210), (70, 85, 150), (150, 150, 148), (212, 214, 210), (95, 95, 100), (185, 160, 125),
    (90, 150, 200), (165, 185, 165), (120, 130, 160), (200, 200, 185),
], dtype=float)  # fmt: skip
ROOF = (80, 80, 84)
TRUNK = (40, 60, 85)
LEAVES = np.array([(50, 110, 60), (40, 95, 50), (60, 125, 80), (45, 120, 95), (35, 85, 60)], dtype=float)
POLE = (70, 72, 75)
SIGN_RED = (40, 35, 190)
SIGN_BACK = (150, 150, 150)


class _SceneBuilder:
    """Builds a StaticScene; one method per kind of thing."""

    def __init__(self, roadmap: RoadMap) -> None:
        self.map = roadmap
        self.quads: list[tuple[int, np.ndarray]] = []  # (layer, (N, 4, 2)) ground quads
        self.polys: list[tuple[int, np.ndarray]] = []  # (layer, (M, 2)) ground polygons
        self.items: list[tuple[np.ndarray, float, int]] = []  # (centre (3,), radius, kind)
        self.rows: list[tuple] = []  # (verts (m, 3), normal, colour, role, order, item, detail, head, layer)
        self.boards: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}  # row -> (base, a, b)
        self.heads: list[SignalHead] = []
        self.occluders: list[tuple[int, np.ndarray, float]] = []  # (item, footprint, height)
        self.lanes = {lid: ln for lid, ln in roadmap.lanes.items() if ln.junction is None}

    def build(self) -> StaticScene:
        self._road_surface()
        self._markings()
        self._stop_lines()
        self._crosswalks()
        self._traffic_lights()
        self._stop_signs()
        self._scenery()
        self._ground_rows()
        return self._pack()

    def _ground_rows(self) -> None:
        """Every ground quad its own item; polygons with more than K vertices cut into triangles."""
        up = np.array([0.0, 0.0, 1.0])
        for layer, quads in self.quads:
            for quad in quads:
                item = self._item(*_circle(quad), GROUND)
                self.rows.append((_lift(quad), up, None, int(Role.FIXED), 0, item, False, -1, layer))
        for layer, poly in self.polys:
            item = self._item(*_circle(poly), GROUND)
            pieces = [poly] if len(poly) <= K else [poly[list(t)] for t in triangulate(poly)]
            for piece in pieces:
                self.rows.append((_lift(piece), up, None, int(Role.FIXED), 0, item, False, -1, layer))

    def _pack(self) -> StaticScene:
        cols = list(zip(*self.rows, strict=True))
        role = np.array(cols[3], dtype=int)
        # A face without a colour of its own wears its role's (glass, lamps, a signal's housing).
        colour = np.array([ROLE_COLOUR[r] if c is None else c for c, r in zip(cols[2], role, strict=True)])
        normal = np.array(cols[1], dtype=np.float32)
        flags = (np.array(cols[6], dtype=int)
                 + (~normal.any(axis=1)) * TWO_SIDED
                 + np.isin(role, [Role.HALO_RED, Role.HALO_YELLOW, Role.HALO_GREEN]) * HALO)  # fmt: skip
        verts = pad(list(cols[0]), K).astype(np.float32)
        faces = Faces.build(verts, normal, colour, role, cols[4], cols[5], flags, cols[7], cols[8])
        rows = sorted(self.boards)
        board_index = np.full(len(role), -1)
        board_index[rows] = np.arange(len(rows))
        order = np.argsort(faces.item, kind="stable")
        kind = np.array([it[2] for it in self.items], dtype=int)
        top = np.zeros(len(self.items))
        row_top = verts[..., 2].max(axis=1).astype(float)
        for r, (_base, _a, b) in self.boards.items():
            row_top[r] += float(np.max(b))
        np.maximum.at(top, np.array(cols[5]), row_top)
        occ = self.occluders
        return StaticScene(
            centre=np.array([it[0] for it in self.items], dtype=float),
            radius=np.array([it[1] for it in self.items], dtype=float),
            kind=kind,
            faces=faces.take(order),
            board_index=board_index[order],
            board_base=np.array([self.boards[r][0] for r in rows], dtype=np.float32).reshape(-1, 3),
            board_a=np.array([self.boards[r][1] for r in rows], dtype=np.float32).reshape(-1, K),
            board_b=np.array([self.boards[r][2] for r in rows], dtype=np.float32).reshape(-1, K),
            heads=self.heads,
            top=top,
            reach=np.array([REACH.get(k, np.inf) for k in kind]),
            occluders=Occluders(
                item=np.array([o[0] for o in occ], dtype=int),
                foot=np.array([o[1] for o in occ], dtype=float).reshape(-1, 4, 2),
                top=np.array([o[2] for o in occ], dtype=float),
            ),
            counts={name: int(np.sum(kind == i)) for i, name in enumerate(OBJECT_NAMES)},
        )

    # --- ground ------------------------------------------------------------------------------

    def _road_surface(self) -> None:
        for lane in self.lanes.values():
            left = offset_polyline(lane.centre, lane.width / 2)
            right = offset_polyline(lane.centre, -lane.width / 2)
            if lane.kind is LaneKind.DRIVING:
                self.quads.append((LAYER["road"], strip(left, right)))
            elif lane.kind is LaneKind.SIDEWALK:
                self.quads.append((LAYER["sidewalk"], strip(left, right)))
                road_side = self._road_side(lane)
                inner = offset_polyline(lane.centre, road_side * (lane.width / 2 - KERB_WIDTH))
                edge = left if road_side > 0 else right
                self.quads.append(
                    (LAYER["kerb"], strip(edge, inner) if road_side > 0 else strip(inner, edge))
                )
        for junction in self.map.junctions.values():
            self.polys.append((LAYER["junction"], junction.polygon))
        for lane in self.map.lanes.values():
            if lane.kind is LaneKind.WALKINGAREA and len(lane.centre) >= 3:
                self.polys.append((LAYER["walkingarea"], lane.centre))

    def _road_side(self, sidewalk) -> int:
        """+1 when the road lies to the sidewalk's left (the usual index-0 sidewalk), else -1."""
        for lane in self.lanes.values():
            if lane.road == sidewalk.road and lane.kind is LaneKind.DRIVING:
                return 1 if lane.index > sidewalk.index else -1
        return 1

    def _markings(self) -> None:
        driving = [ln for ln in self.lanes.values() if ln.kind is LaneKind.DRIVING]
        leftmost = [ln for ln in driving if ln.left is None]
        mids, dirs = [], []
        for lane in leftmost:
            edge = offset_polyline(lane.centre, lane.width / 2)
            mids.append(_midpoint(edge))
            dirs.append(_unit(lane.centre[-1] - lane.centre[0]))
        mids, dirs = np.array(mids).reshape(-1, 2), np.array(dirs).reshape(-1, 2)
        for lane in driving:
            w = lane.width
            if lane.right is None:  # the outer edge of the road
                self.quads.append((LAYER["marking"], line_quads(offset_polyline(lane.centre, -w / 2 + 0.3),
                                                                MARKING_WIDTH)))  # fmt: skip
            if lane.left is not None:  # between lanes of one direction
                self.quads.append((LAYER["marking"], dash_quads(offset_polyline(lane.centre, w / 2),
                                                                MARKING_WIDTH)))  # fmt: skip
                continue
            edge = offset_polyline(lane.centre, w / 2)
            i = leftmost.index(lane)
            near = np.hypot(*(mids - mids[i]).T) < 0.6
            opposite = near & (dirs @ dirs[i] < -0.9)
            if opposite.any():  # the centre line between the two directions: solid yellow, drawn once
                if min(leftmost[j].id for j in np.flatnonzero(opposite)) > lane.id:
                    self.quads.append((LAYER["centre"], line_quads(edge, CENTRE_WIDTH)))
            else:  # a one-way road's left edge
                self.quads.append((LAYER["marking"], line_quads(offset_polyline(lane.centre, w / 2 - 0.3),
                                                                MARKING_WIDTH)))  # fmt: skip

    def _stop_lines(self) -> None:
        lines = [s for tl in self.map.traffic_lights.values() for s in tl.stop_lines]
        lines += [sign.stop_line for sign in self.map.stop_signs.values()]
        for line in lines:
            d = self._lane_end_direction(line.lane)
            a, b = np.array(line.a), np.array(line.b)
            back = d * STOP_LINE_WIDTH
            self.quads.append((LAYER["stopline"], np.array([[a - back, a, b, b - back]])))

    def _crosswalks(self) -> None:
        for lane in self.map.lanes.values():
            if lane.kind is not LaneKind.CROSSING or len(lane.centre) < 2:
                continue
            p0, p1 = lane.centre[0], lane.centre[-1]
            length = float(np.linalg.norm(p1 - p0))
            t = _unit(p1 - p0)
            n = np.array([-t[1], t[0]]) * lane.width * 0.42
            bars = []
            for s in np.arange(0.5, length - 0.4, 1.0):
                a, b = p0 + t * s, p0 + t * (s + 0.5)
                bars.append([a - n, b - n, b + n, a + n])
            if bars:
                self.quads.append((LAYER["crosswalk"], np.array(bars)))

    def _lane_end_direction(self, lane_id: str) -> np.ndarray:
        c = self.map.lanes[lane_id].centre
        return _unit(c[-1] - c[-2])

    # --- upright objects -----------------------------------------------------------------------

    def _item(self, centre, radius: float, kind: int) -> int:
        self.items.append((np.asarray(centre, dtype=float), float(radius), kind))
        return len(self.items) - 1

    def _object(self, centre, radius: float, kind: int) -> int:
        return self._item(centre, radius, kind)

    def _face(self, verts, colour, role: Role, order: int, obj: int, *, two_sided=False, detail=False,
              head=-1) -> None:  # fmt: skip
        v = np.asarray(verts, dtype=float)
        n = np.zeros(3) if two_sided else _unit(_cross(v[1] - v[0], v[2] - v[0]))
        self.rows.append((v, n, colour, int(role), order, obj, detail, head, -1))

    def _board(self, base, height, w0, w1, colour, obj, order=0, *, octagon=None, role=Role.FIXED,
               detail=False) -> None:  # fmt: skip
        """A camera-facing billboard: a quad from `base` up `height`, w0 wide at its foot and w1 at its
        top; or, with `octagon` (8 radii), a disc centred at `base` cut into three quads."""
        base = np.asarray(base, dtype=float)
        if octagon is not None:
            a_all, b_all = (
                np.asarray(octagon) * np.cos(_OCT_ANGLES),
                np.asarray(octagon) * np.sin(_OCT_ANGLES),
            )
            pieces = [(a_all[q], b_all[q]) for q in OCT_QUADS]
        else:
            pieces = [(np.array([-w0 / 2, w0 / 2, w1 / 2, -w1 / 2]), np.array([0.0, 0.0, height, height]))]
        if octagon is not None:
            order |= OCTAGON
        for a, b in pieces:
            self.boards[len(self.rows)] = (base, a, b)
            verts = np.repeat(base[None], K, axis=0)
            self.rows.append((verts, np.zeros(3), colour, int(role), order, obj, detail, -1, -1))

    def _box(self, footprint: np.ndarray, z0: float, z1: float, colour, obj: int, order: int,
             roof=None, role=Role.FIXED, detail=False) -> None:  # fmt: skip
        """A prism over a counter-clockwise footprint (4, 2): its walls and its roof."""
        lo = np.concatenate([footprint, np.full((4, 1), z0)], axis=1)
        hi = np.concatenate([footprint, np.full((4, 1), z1)], axis=1)
        for i in range(4):
            j = (i + 1) % 4
            self._face([lo[i], lo[j], hi[j], hi[i]], colour, role, order, obj, detail=detail)
        self._face(hi, roof if roof is not None else colour, role, order, obj, detail=detail)

    def _octagon(self, centre, normal, radius: float, colour, role, order, obj, head=-1, detail=0) -> None:
        """A flat octagon facing `normal` (horizontal), e.g. a lamp or a stop sign: three quads."""
        n = _unit(normal)
        side = np.array([-n[1], n[0], 0.0])
        pts = centre + radius * (np.cos(_OCT_ANGLES)[:, None] * side + np.sin(_OCT_ANGLES)[:, None] * _Z)
        if _cross(pts[1] - pts[0], pts[2] - pts[0]) @ n < 0:
            pts = pts[::-1]
        for quad in OCT_QUADS:
            self._face(pts[quad], colour, role, order | OCTAGON, obj, head=head, detail=detail)

    def _approaches(self, lines: list[StopLine]) -> list[list[StopLine]]:
        """Stop lines grouped by road, each group from the right-most lane to the left-most."""
        by_road: dict[str, list[StopLine]] = {}
        for line in lines:
            by_road.setdefault(self.map.lanes[line.lane].road, []).append(line)
        return [sorted(g, key=lambda s: self.map.lanes[s.lane].index) for _, g in sorted(by_road.items())]

    def _kerb_pole(self, group: list[StopLine]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """For an approach's stop lines (right-most first): the driving direction at the line, the
        line's right end, the unit vector to the right, and a pole's foot 0.9 m beyond the kerb."""
        d = self._lane_end_direction(group[0].lane)
        a = np.array(group[0].a)
        right = _unit(a - np.array(group[0].b))
        return d, a, right, a + right * 0.9

    def _traffic_lights(self) -> None:
        """A pole at the right end of each approach's stop line with a low head for its right lane, and
        a mast arm on the far side of the junction with one head over each lane: so the light facing a
        lane stays in the camera's view right up to the line, whichever lane the ego is in."""
        for tl in self.map.traffic_lights.values():
            junction = self.map.junctions.get(tl.junction)
            for group in self._approaches(list(tl.stop_lines)):
                d, a, right, pole = self._kerb_pole(group)
                d3 = np.array([d[0], d[1], 0.0])
                obj = self._object([*pole, 2.0], 1.5, SIGNAL)
                self._board([*pole, 0.0], 3.5, 0.16, 0.16, POLE, obj)
                self._head(np.array([*(pole - right * 0.35), 2.35]), d3, group[0].lane, obj)
                if junction is None:
                    continue
                far = float(np.max((junction.polygon - a) @ d)) + 1.5
                if far <= 2.0:
                    continue
                fpole = pole + d * far
                lefts = [np.add(s.a, s.b) / 2 + d * far for s in group]
                span = float(np.linalg.norm(lefts[-1] - fpole)) + 0.6
                fobj = self._object([*(fpole + lefts[-1]) / 2, 4.0], span / 2 + 1.0, SIGNAL)
                self._board([*fpole, 0.0], 5.9, 0.2, 0.16, POLE, fobj)
                tip = fpole - right * span
                arm = [[*fpole, 5.55], [*tip, 5.55], [*tip, 5.75], [*fpole, 5.75]]
                self._face(arm, POLE, Role.FIXED, 1, fobj, two_sided=True)
                for line, centre in zip(group, lefts, strict=True):
                    self._head(np.array([*centre, 4.4]), d3, line.lane, fobj)

    def _head(self, bottom: np.ndarray, d3: np.ndarray, lane: str, obj: int) -> None:
        """A head 1.1 m tall from `bottom`, its lamps facing traffic that drives along d3."""
        head = len(self.heads)
        self.heads.append(SignalHead(lane, obj, self.map.lane_signals[lane][0]))
        side = np.array([-d3[1], d3[0], 0.0]) * 0.22
        back = d3 * 0.3
        foot = np.array([bottom - side, bottom - side + back, bottom + side + back, bottom + side])
        foot2 = foot[:, :2]
        if _area(foot2) < 0:
            foot2 = foot2[::-1]
        self._box(foot2, bottom[2], bottom[2] + 1.1, None, obj, 2, role=Role.HOUSING)
        front = bottom - d3 * 0.012
        for k, (lamp, halo) in enumerate(SIGNAL_LAMPS):
            centre = front + np.array([0, 0, 0.82 - 0.29 * k])
            self._octagon(centre - d3 * 0.004, -d3, 0.26, None, halo, 3, obj, head)
            self._octagon(centre - d3 * 0.008, -d3, 0.13, None, lamp, 4, obj, head, detail=NEAR | DETAIL)

    def _stop_signs(self) -> None:
        lines = [sign.stop_line for sign in self.map.stop_signs.values()]
        for group in self._approaches(lines):
            d, _a, _right, pole = self._kerb_pole(group)
            d3 = np.array([d[0], d[1], 0.0])
            obj = self._object([*pole, 1.5], 1.0, STOP_SIGN)
            self._board([*pole, 0.0], 2.2, 0.08, 0.08, POLE, obj)
            centre = np.array([*pole, 2.3])
            self._octagon(centre + d3 * 0.02, d3, 0.4, SIGN_BACK, Role.FIXED, 1, obj)
            self._octagon(centre, -d3, 0.4, (235, 235, 235), Role.FIXED, 1, obj)
            self._octagon(centre - d3 * 0.005, -d3, 0.35, SIGN_RED, Role.FIXED, 2, obj)

    # --- scenery -----------------------------------------------------------------------------------

    def _scenery(self) -> None:
        """Buildings, trees and street lamps along the outer side of every road, beyond the sidewalk."""
        grid = _PavedGrid(self.map)
        rng = _rng(self.map, "scenery")
        for road in sorted({ln.road for ln in self.lanes.values() if ln.kind is not LaneKind.CROSSING}):
            lanes = sorted((ln for ln in self.lanes.values() if ln.road == road), key=lambda ln: ln.index)
            outer = lanes[0]
            if outer.kind not in (LaneKind.DRIVING, LaneKind.SIDEWALK) or len(outer.centre) < 2:
                continue
            edge = offset_polyline(outer.centre, -outer.width / 2)
            fast = max(ln.speed_limit for ln in lanes) > 22.0
            if outer.kind is LaneKind.SIDEWALK:
                self._lamps(edge, rng, grid)
            self._trees(edge, rng, grid, spacing=9.0 if fast else 13.0)
            if not fast:
                self._buildings(edge, rng, grid)

    def _walk(self, edge: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Point, tangent and outward (right-hand) normal at arc length s along a road's outer edge."""
        seg = np.diff(edge, axis=0)
        lengths = np.linalg.norm(seg, axis=1)
        cum = np.concatenate([[0.0], np.cumsum(lengths)])
        i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1))
        t = seg[i] / max(lengths[i], 1e-9)
        p = edge[i] + t * (s - cum[i])
        return p, t, np.array([t[1], -t[0]])

    def _lamps(self, edge: np.ndarray, rng: np.random.Generator, grid: _PavedGrid) -> None:
        total = float(np.sum(np.linalg.norm(np.diff(edge, axis=0), axis=1)))
        for s in np.arange(12.0 + rng.uniform(0, 8), total - 10.0, 34.0):
            p, _t, out = self._walk(edge, s)
            base = p - out * 0.4  # on the sidewalk, near its outer edge
            head = base - out * 1.4
            obj = self._object([*((base + head) / 2), 3.5], 2.0, LAMP)
            self._board([*base, 0.0], 6.2, 0.14, 0.1, POLE, obj)
            self._face([[*base, 6.05], [*head, 6.05], [*head, 6.2], [*base, 6.2]], POLE, Role.FIXED, 1, obj,
                       two_sided=True, detail=True)  # fmt: skip
            self._board([*head, 5.82], 0.22, 0.34, 0.3, ROLE_COLOUR[Role.STREETLAMP], obj, 2,
                        role=Role.STREETLAMP, detail=True)  # fmt: skip

    def _trees(self, edge: np.ndarray, rng: np.random.Generator, grid: _PavedGrid, spacing: float) -> None:
        total = float(np.sum(np.linalg.norm(np.diff(edge, axis=0), axis=1)))
        for s in np.arange(rng.uniform(3, spacing), total - 2.0, spacing):
            if rng.random() < 0.3:
                continue
            p, _t, out = self._walk(edge, s + rng.uniform(-2, 2))
            crown = rng.uniform(1.6, 2.8)
            centre = p + out * (crown * 0.6 + rng.uniform(0.8, 2.0))
            if not grid.free_disc(centre, 0.6, margin=0.6):
                continue
            grid.claim_disc(centre, crown * 0.8)
            trunk = rng.uniform(2.2, 3.6)
            colour = LEAVES[rng.integers(len(LEAVES))] * rng.uniform(0.85, 1.1)
            obj = self._object([*centre, trunk + crown * 0.6], crown + 0.5, TREE)
            self._board([*centre, 0.0], trunk + crown * 0.3, 0.34, 0.26, TRUNK, obj)
            radii = crown * rng.uniform(0.85, 1.12, 8)  # a little irregular, like foliage
            self._board([*centre, trunk + crown * 0.8], 0.0, 0.0, 0.0, colour, obj, 1, octagon=radii)
            top = np.array([*centre, trunk + crown * 1.25])
            self._board(top, 0.0, 0.0, 0.0, np.minimum(colour * 1.15, 255), obj, 2, octagon=radii * 0.62,
                        detail=True)  # fmt: skip

    def _buildings(self, edge: np.ndarray, rng: np.random.Generator, grid: _PavedGrid) -> None:
        total = float(np.sum(np.linalg.norm(np.diff(edge, axis=0), axis=1)))
        s = rng.uniform(0, 6)
        while s < total:
            front = rng.uniform(10, 24)
            depth = rng.uniform(10, 20)
            p, t, out = self._walk(edge, s + front / 2)
            s += front + rng.uniform(1.5, 8)
            if rng.random() < 0.12:  # a gap: a yard or a park
                continue
            setback = rng.uniform(4.5, 8.0)
            c = p + out * (setback + depth / 2)
            along, across = t * front / 2, out * depth / 2
            foot = np.array([c - along - across, c + along - across, c + along + across, c - along + across])
            if _area(foot) < 0:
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
            obj = self._object([*c, height / 2], float(np.hypot(front, depth)) / 2, BUILDING)
            self._box(foot, 0.0, height, colour, obj, 0, roof=ROOF)
            self.occluders.append((obj, foot, height))
            self._windows(foot, floors, obj, rng)

    def _windows(self, foot: np.ndarray, floors: int, obj: int, rng: np.random.Generator) -> None:
        """A window band per floor and wall (one face each, to keep the face count low); a third of
        them lit at night (WINDOW_LIT)."""
        centre = foot.mean(axis=0)
        for i in range(4):
            a, b = foot[i], foot[(i + 1) % 4]
            wall = float(np.linalg.norm(b - a))
            if wall < 3.0:
                continue
            t = (b - a) / wall
            lift = _unit((a + b) / 2 - centre) * 0.03
            p0, p1 = a + t * 0.9 + lift, b - t * 0.9 + lift
            for f in range(floors):
                z0 = 1.0 + f * 3.2
                role = Role.WINDOW_LIT if rng.random() < 0.35 else Role.WINDOW
                self._face([[*p0, z0], [*p1, z0], [*p1, z0 + 1.5], [*p0, z0 + 1.5]], None, role, 1, obj,
                           detail=True)  # fmt: skip


def _area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _midpoint(line: np.ndarray) -> np.ndarray:
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
    half = cum[-1] / 2
    return np.array([np.interp(half, cum, line[:, 0]), np.interp(half, cum, line[:, 1])])


class _PavedGrid:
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
        return self.free_polygon(_square(centre, radius), margin)

    def claim_disc(self, centre: np.ndarray, radius: float) -> None:
        self.claim_polygon(_square(centre, radius))


def _square(centre: np.ndarray, half: float) -> np.ndarray:
    return np.asarray(centre) + np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
