"""The face table: the faces of many items as two packed arrays (`Faces`), the flags a face carries,
the ground layers in draw order, and the classes of the items the faces belong to."""

from __future__ import annotations

import numpy as np

from datagen.camera.models import K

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
# Order flag of an octagon's three quads: the renderer fills such a run as one convex octagon (the
# first quad's vertices then the last's), one fill instead of three.
OCTAGON = 64
