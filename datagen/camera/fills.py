"""The fills: a camera's projected faces drawn into its image with OpenCV, the ground one fill per
layer, the upright faces far to near (painter's algorithm), plus the sun disc and rain streaks."""

from __future__ import annotations

import cv2
import numpy as np

from datagen.camera.camera import CameraPose, CameraSpec
from datagen.camera.faces import OCTAGON
from datagen.camera.lighting import LAYER_MATERIALS, ground_colours
from datagen.camera.polygons import SHIFT
from datagen.camera.weather import Weather

RAIN = (200, 200, 198)
MARKING_PIXELS = 2.5  # markings wider than this on screen are filled without anti-aliasing


def draw_ground(img, polys, layer, depth, spec: CameraSpec, w: Weather, line: int) -> int:
    """Ground faces (those of a layer), one fill per layer in the layers' order (two for markings)."""
    colours = ground_colours(w)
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
        if line == cv2.LINE_AA and LAYER_MATERIALS[lay] in ("white", "yellow"):
            # Markings: anti-aliased, except those wholly near the camera, wide on screen, where
            # anti-aliasing would cost time and show nothing.
            near = [i for i in order[a:b] if near_of[i]]
            far = [i for i in order[a:b] if not near_of[i]]
            for chunk, chunk_line in ((near, cv2.LINE_8), (far, cv2.LINE_AA)):
                if chunk:
                    cv2.fillPoly(img, [polys[i] for i in chunk], colours[lay], chunk_line, SHIFT)
                    calls += 1
        else:
            cv2.fillPoly(img, [polys[i] for i in order[a:b]], colours[lay], cv2.LINE_8, SHIFT)
            calls += 1
    return calls


def draw_upright(img, polys, pos, unclipped: int, item, face_order, colours, dist, line) -> int:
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


def draw_sun(img: np.ndarray, spec: CameraSpec, pose: CameraPose, w: Weather, line: int) -> int:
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
        cv2.circle(img, centre, int(r * scale * 16), colour, -1, line, SHIFT)
    return 3


def draw_rain(img: np.ndarray, spec: CameraSpec, w: Weather, step: int) -> int:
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
