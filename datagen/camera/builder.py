"""The scene builder: the rows of faces, items, billboards, signal heads and occluders that the
ground, the signals and the scenery add to (roads.py, signals.py, scenery.py), and the shapes they
add them with (faces, camera-facing billboards, prisms, octagons)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from datagen.camera.faces import OCTAGON
from datagen.camera.models import K, Role
from datagen.camera.planar import cross3, unit
from expert.world import RoadMap

_OCT_ANGLES = np.pi / 8 + np.arange(8) * np.pi / 4
OCT_QUADS = ([0, 1, 2, 3], [0, 3, 4, 7], [4, 5, 6, 7])  # an octagon as three quads, all counter-clockwise
_Z = np.array([0.0, 0.0, 1.0])
POLE = (70, 72, 75)


@dataclass(frozen=True)
class SignalHead:
    """One traffic-light head: it shows the signal of `lane` (of light `light`); its lamps are faces
    with `head` = the head's index."""

    lane: str
    item: int
    light: str


class SceneBuilder:
    """What a StaticScene is packed from; the builders of each kind of thing add to it."""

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

    def item(self, centre, radius: float, kind: int) -> int:
        self.items.append((np.asarray(centre, dtype=float), float(radius), kind))
        return len(self.items) - 1

    def face(self, verts, colour, role: Role, order: int, obj: int, *, two_sided=False, detail=False,
              head=-1) -> None:  # fmt: skip
        v = np.asarray(verts, dtype=float)
        n = np.zeros(3) if two_sided else unit(cross3(v[1] - v[0], v[2] - v[0]))
        self.rows.append((v, n, colour, int(role), order, obj, detail, head, -1))

    def board(self, base, height, w0, w1, colour, obj, order=0, *, octagon=None, role=Role.FIXED,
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

    def box(self, footprint: np.ndarray, z0: float, z1: float, colour, obj: int, order: int,
             roof=None, role=Role.FIXED, detail=False) -> None:  # fmt: skip
        """A prism over a counter-clockwise footprint (4, 2): its walls and its roof."""
        lo = np.concatenate([footprint, np.full((4, 1), z0)], axis=1)
        hi = np.concatenate([footprint, np.full((4, 1), z1)], axis=1)
        for i in range(4):
            j = (i + 1) % 4
            self.face([lo[i], lo[j], hi[j], hi[i]], colour, role, order, obj, detail=detail)
        self.face(hi, roof if roof is not None else colour, role, order, obj, detail=detail)

    def octagon(self, centre, normal, radius: float, colour, role, order, obj, head=-1, detail=0) -> None:
        """A flat octagon facing `normal` (horizontal), e.g. a lamp or a stop sign: three quads."""
        n = unit(normal)
        side = np.array([-n[1], n[0], 0.0])
        pts = centre + radius * (np.cos(_OCT_ANGLES)[:, None] * side + np.sin(_OCT_ANGLES)[:, None] * _Z)
        if cross3(pts[1] - pts[0], pts[2] - pts[0]) @ n < 0:
            pts = pts[::-1]
        for quad in OCT_QUADS:
            self.face(pts[quad], colour, role, order | OCTAGON, obj, head=head, detail=detail)

    def lane_end_direction(self, lane_id: str) -> np.ndarray:
        c = self.map.lanes[lane_id].centre
        return unit(c[-1] - c[-2])
