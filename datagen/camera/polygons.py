"""Batched polygon work for the renderer: culling, near-plane clipping, projection to fixed point.

Every polygon batch is an array (N, K, 3): N polygons of K vertices, shorter ones padded by
repeating their last vertex (a zero-length edge changes neither a fill nor a clip). Working on
whole batches keeps the per-frame cost in a handful of numpy calls instead of a Python loop per
polygon, which is what makes a 2 ms frame possible.

A polygon crossing the camera's near plane is clipped against it (Sutherland-Hodgman, all
polygons of the batch at once), never dropped or projected through the camera, which would flip
it across the image. The clipped polygon has up to 2K vertices; slots the clip leaves empty are
filled with a neighbouring output vertex, again a zero-length edge.
"""

from __future__ import annotations

import math

import numpy as np

from datagen.camera.camera import CameraPose, CameraSpec

SHIFT = 4  # bits of sub-pixel precision handed to cv2's fill functions
_SCALE = float(1 << SHIFT)
_LIMIT = float(1 << 26)  # fixed-point coordinates are clamped here (well inside int32)


def pad(polygons: list[np.ndarray], k: int | None = None) -> np.ndarray:
    """Stack polygons of up to k vertices (each (m, d)) into (N, k, d), padding with the last vertex."""
    k = k or max(len(p) for p in polygons)
    out = np.empty((len(polygons), k, polygons[0].shape[1]))
    for i, p in enumerate(polygons):
        m = len(p)
        out[i, :m] = p
        out[i, m:] = p[-1]
    return out


def cull_circles(
    centre: np.ndarray, radius: np.ndarray, pose: CameraPose, spec: CameraSpec, margin: float = 0.0
) -> np.ndarray:
    """Which bounding circles (ground-plane centres (N, 2), radii (N,)) can be in view.

    A circle is kept when some of it lies within the far distance, in front of the camera and
    inside the horizontal field of view widened by the circle's radius; conservative by design
    (a circle kept that turns out invisible costs a little work, one dropped would be a hole).
    """
    d = centre - pose.position[:2]
    fwd = pose.forward[:2]
    norm = math.hypot(float(fwd[0]), float(fwd[1]))
    if norm < 1e-6:  # looking straight down or up: only the distance test applies
        return np.hypot(d[:, 0], d[:, 1]) - radius < spec.far
    fx, fy = fwd / norm
    ahead = d[:, 0] * fx + d[:, 1] * fy
    side = np.abs(d[:, 1] * fx - d[:, 0] * fy)
    half = math.radians(spec.fov) / 2.0
    r = radius + margin
    return (
        (ahead > -r)
        & (side - r / math.cos(half) < np.maximum(ahead, 0.0) * math.tan(half))
        & (d[:, 0] ** 2 + d[:, 1] ** 2 < (spec.far + r) ** 2)
    )


def clip_near(cam: np.ndarray, near: float) -> np.ndarray:
    """Clip camera-frame polygons (N, K, 3) to z >= near: (N, 2K, 3), padded with repeated vertices.

    Per input vertex i two output slots: the vertex itself where it is in front of the plane, and
    the crossing of edge i -> i+1 where that edge crosses it; empty slots repeat the last filled
    one (cyclically), so the output is the exact clipped polygon with zero-length edges.
    """
    n, k, _ = cam.shape
    nxt = np.roll(cam, -1, axis=1)
    z0, z1 = cam[..., 2], nxt[..., 2]
    in0, in1 = z0 >= near, z1 >= near
    dz = z1 - z0
    t = (near - z0) / np.where(np.abs(dz) > 1e-12, dz, 1.0)
    crossing = cam + (nxt - cam) * t[..., None]
    out = np.empty((n, 2 * k, 3))
    out[:, 0::2] = cam
    out[:, 1::2] = crossing
    valid = np.empty((n, 2 * k), dtype=bool)
    valid[:, 0::2] = in0
    valid[:, 1::2] = in0 ^ in1
    slots = np.arange(2 * k)
    last = np.maximum.accumulate(np.where(valid, slots, -1), axis=1)
    # Leading empty slots take the row's last filled slot: the polygon is cyclic.
    tail = (2 * k - 1) - np.argmax(valid[:, ::-1], axis=1)
    last = np.where(last < 0, tail[:, None], last)
    out = np.take_along_axis(out, last[..., None], axis=1)
    out[..., 2] = np.maximum(out[..., 2], near)  # rounding must not put a vertex behind the plane
    return out


def project(cam: np.ndarray, spec: CameraSpec) -> np.ndarray:
    """Camera-frame points (..., 3) with z > 0 to fixed-point pixels (..., 2) int32 (SHIFT bits)."""
    f = spec.focal * _SCALE
    inv = 1.0 / cam[..., 2]
    uv = np.empty(cam.shape[:-1] + (2,))
    uv[..., 0] = cam[..., 0] * inv * f + spec.cx * _SCALE
    uv[..., 1] = cam[..., 1] * inv * f + spec.cy * _SCALE
    np.clip(uv, -_LIMIT, _LIMIT, out=uv)
    return np.rint(uv).astype(np.int32)


def camera_polygons(
    world: np.ndarray, pose: CameraPose, spec: CameraSpec
) -> tuple[list[np.ndarray], np.ndarray]:
    """Project world polygons (N, K, 3): fixed-point pixel polygons and the input index of each.

    Polygons wholly behind the near plane or wholly off one side of the image are dropped; those
    crossing the near plane are clipped. The result lists the unclipped ones first.
    """
    if len(world) == 0:
        return [], np.zeros(0, dtype=np.intp)
    cam = (world - pose.position) @ pose.rotation.T
    front = cam[..., 2] >= spec.near
    all_in = front.all(axis=1)
    some = front.any(axis=1) & ~all_in
    idx_in = np.flatnonzero(all_in)
    idx_some = np.flatnonzero(some)
    polys: list[np.ndarray] = []
    kept: list[np.ndarray] = []
    for idx, pts in (
        (idx_in, cam[idx_in]),
        (idx_some, clip_near(cam[idx_some], spec.near) if len(idx_some) else None),
    ):
        if not len(idx):
            continue
        px = project(pts, spec)
        on = _on_screen(px, spec)
        polys.extend(px[on])
        kept.append(idx[on])
    return polys, (np.concatenate(kept) if kept else np.zeros(0, dtype=np.intp))


def _on_screen(px: np.ndarray, spec: CameraSpec) -> np.ndarray:
    """Polygons (N, K, 2) not wholly beyond one edge of the image."""
    u, v = px[..., 0], px[..., 1]
    w, h = spec.width * _SCALE, spec.height * _SCALE
    return ~((u.max(axis=1) < 0) | (u.min(axis=1) >= w) | (v.max(axis=1) < 0) | (v.min(axis=1) >= h))
