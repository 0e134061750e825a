"""Footprints of the static scenery the camera draws (buildings, tree trunks, street-lamp, signal and
stop-sign poles), so hitting one is a layout collision, as hitting a static object is in CARLA.

Built once per map from the camera's StaticScene (the same map gives the same scenery), and bucketed
on a grid: the per-tick test looks up the one cell under the ego and tests the few footprints there.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from expert.geometry import boxes_overlap
from expert.world import RoadMap

CELL_M = 4.0
# A footprint is filed in every cell its bounding circle, grown by this much, touches: more than the
# ego's half diagonal (2.5 m), so the cell under the ego's centre holds all it can touch.
EGO_REACH_M = 3.0


@dataclass(frozen=True)
class Scenery:
    """Footprints (N, 4, 2) of solid static things, their names, bounding circles, and the grid cells
    that list them."""

    corners: np.ndarray
    names: tuple[str, ...]
    centre: np.ndarray  # (N, 2)
    reach: np.ndarray  # (N,) bounding radius plus EGO_REACH_M
    cells: dict[tuple[int, int], np.ndarray]

    def touching(self, box: np.ndarray, x: float, y: float) -> list[int]:
        """Indices of the footprints the ego's box (4, 2), centred at (x, y), overlaps. Most ticks
        the cell is empty or its footprints are out of reach: the box test runs only near them."""
        near = self.cells.get((math.floor(x / CELL_M), math.floor(y / CELL_M)))
        if near is None:
            return []
        d = self.centre[near] - (x, y)
        near = near[d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] <= self.reach[near] ** 2]
        if not len(near):
            return []
        return near[boxes_overlap(box, self.corners[near])].tolist()


@functools.lru_cache(maxsize=4)
def scenery(roadmap: RoadMap) -> Scenery:
    """The scenery footprints of a map (cached per map, like the drivable area)."""
    from datagen.camera.faces import BUILDING, OBJECT_NAMES
    from datagen.camera.scene import static_scene

    scene = static_scene(roadmap)
    corners, names = [], []
    for k, foot in enumerate(scene.occluders.foot):  # the buildings
        corners.append(foot)
        names.append(f"scenery.building.{k}")
    # Poles and trunks: the upright billboards standing on the ground (not the octagons of crowns
    # and signs); a square as wide as the board's foot.
    item = scene.faces.item
    for row, board in enumerate(scene.board_index.tolist()):
        if board < 0:
            continue
        base, a, b = scene.board_base[board], scene.board_a[board], scene.board_b[board]
        kind = int(scene.kind[item[row]])
        if base[2] != 0.0 or b[2] <= 0.0 or kind == BUILDING:
            continue
        half = max(float(a[1]), 0.05)
        x, y = float(base[0]), float(base[1])
        square = [[x - half, y - half], [x + half, y - half], [x + half, y + half], [x - half, y + half]]
        corners.append(np.array(square))
        names.append(f"scenery.{OBJECT_NAMES[kind].replace(' ', '_')}.{row}")
    table = np.array(corners, dtype=float).reshape(-1, 4, 2)
    # A footprint on a lane or in a junction is a drawing slip (a mast's far pole placed on the
    # kerb line of the approach extended lands in a wider exit road): not solid, or every agent,
    # the expert too, would hit poles standing in the road.
    from datagen.worlds.events import drivable_area

    road = drivable_area(roadmap)
    keep = [k for k, foot in enumerate(table) if not any(road.covers_point(x, y) for x, y in foot.tolist())]
    table, names = table[keep], [names[k] for k in keep]
    centre = table.mean(axis=1)
    reach = np.hypot(*(table - centre[:, None]).transpose(2, 0, 1)).max(axis=1, initial=0.0) + EGO_REACH_M
    return Scenery(table, tuple(names), centre, reach, _grid(centre, reach))


def _grid(centre: np.ndarray, reach: np.ndarray) -> dict[tuple[int, int], np.ndarray]:
    cells: dict[tuple[int, int], list[int]] = {}
    for k, ((cx, cy), r) in enumerate(zip(centre.tolist(), reach.tolist(), strict=True)):
        for i in range(math.floor((cx - r) / CELL_M), math.floor((cx + r) / CELL_M) + 1):
            for j in range(math.floor((cy - r) / CELL_M), math.floor((cy + r) / CELL_M) + 1):
                cells.setdefault((i, j), []).append(k)
    return {cell: np.array(ks) for cell, ks in cells.items()}
