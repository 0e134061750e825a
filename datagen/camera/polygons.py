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
    centre: np.ndarray,
    radius: np.ndarray,
    pose: CameraPose,
    spec: CameraSpec,
    margin: float = 0.0,
    reach: np.ndarray | None = None,
) -> np.ndarray:
    """Which bounding circles (ground-plane centres (N, 2), radii (N,)) can be in view.

    A circle is kept when some of it lies within the far distance (or its own `reach`, if that is
    nearer: small things are left out sooner), in front of the camera and inside the horizontal
    field of view widened by the circle's radius; conservative by design (a circle kept that turns
    out invisible costs a little work, one dropped would be a hole).
    """
    far = spec.far if reach is None else np.minimum(reach, spec.far)
    d = centre - pose.position[:2]
    fwd = pose.forward[:2]
    norm = math.hypot(float(fwd[0]), float(fwd[1]))
    if norm < 1e-6:  # looking straight down or up: only the distance test applies
        return np.hypot(d[:, 0], d[:, 1]) - radius < far
    fx, fy = fwd / norm
    ahead = d[:, 0] * fx + d[:, 1] * fy
    side = np.abs(d[:, 1] * fx - d[:, 0] * fy)
    half = math.radians(spec.fov) / 2.0
    r = radius + margin
    return (
        (ahead > -r)
        & (side - r / math.cos(half) < np.maximum(ahead, 0.0) * math.tan(half))
        & (d[:, 0] ** 2 + d[:, 1] ** 2 < (far + r) ** 2)
    )


def occluded(
    centre: np.ndarray,
    radius: np.ndarray,
    top: np.ndarray,
    foot: np.ndarray,
    height: np.ndarray,
    pose: CameraPose,
) -> np.ndarray:
    """Which items (ground circles centre (M, 2), radius, top height) are hidden behind a building.

    Conservative: an item is hidden only when one building (footprint (B, 4, 2), height) lies
    wholly in front of the camera, covers the item's whole angular extent as seen from above,
    ends nearer than the item begins, and is at least as tall as both the item and the camera.
    Every sight line to the item then passes through the building: from the camera's height
    down to the ground in front, and up to the item's top, all below the building's roof.
    """
    hidden = np.zeros(len(centre), dtype=bool)
    if not len(foot) or not len(centre):
        return hidden
    fwd = pose.forward[:2]
    norm = math.hypot(float(fwd[0]), float(fwd[1]))
    if norm < 1e-6:
        return hidden
    fx, fy = fwd / norm
    cam = pose.position[:2]
    eye = float(pose.position[2])
    bx, by = foot[..., 0] - cam[0], foot[..., 1] - cam[1]
    bz, bs = bx * fx + by * fy, bx * fy - by * fx  # ahead, to the right
    ang = np.arctan2(bs, bz)
    usable = (_min4(bz) > 0.5) & (height >= eye)
    if not usable.any():
        return hidden
    lo_b, hi_b = _min4(ang)[usable], _max4(ang)[usable]
    far_b = np.sqrt(_max4(bz * bz + bs * bs))[usable]
    top_b = height[usable]
    dx, dy = centre[:, 0] - cam[0], centre[:, 1] - cam[1]
    dist = np.sqrt(dx * dx + dy * dy)
    a = np.arctan2(dx * fy - dy * fx, dx * fx + dy * fy)
    half = np.arcsin(np.clip(radius / np.maximum(dist, 1e-6), 0.0, 1.0))
    testable = dist > radius + 0.5
    occ = (
        ((a - half)[:, None] >= lo_b[None])
        & ((a + half)[:, None] <= hi_b[None])
        & ((dist - radius)[:, None] > far_b[None])
        & (top[:, None] <= top_b[None])
    )
    return testable & occ.any(axis=1)


def clip_near(cam: np.ndarray, near: float) -> np.ndarray:
    """Clip camera-frame polygons (N, K, 3) to z >= near: (N, 2K, 3), padded with repeated vertices.

    Only the few polygons that cross the plane come here, so clarity wins over speed.

    Per input vertex i two output slots: the vertex itself where it is in front of the plane, and
    the crossing of edge i -> i+1 where that edge crosses it; empty slots repeat the last filled
    one (cyclically), so the output is the exact clipped polygon with zero-length edges.
    """
    n, k, _ = cam.shape
    nxt = cam[:, (np.arange(k) + 1) % k]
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
    out = out[np.arange(n)[:, None], last]
    out[..., 2] = np.maximum(out[..., 2], near)  # rounding must not put a vertex behind the plane
    return out


def project(cam: np.ndarray, spec: CameraSpec) -> np.ndarray:
    """Camera-frame points (..., 3) with z > 0 to fixed-point pixels (..., 2) int32 (SHIFT bits)."""
    f = spec.focal * _SCALE
    inv = f / cam[..., 2]
    uv = np.empty(cam.shape[:-1] + (2,))
    uv[..., 0] = cam[..., 0] * inv + (spec.cx * _SCALE + 0.5)
    uv[..., 1] = cam[..., 1] * inv + (spec.cy * _SCALE + 0.5)
    np.clip(uv, -_LIMIT, _LIMIT, out=uv)
    return np.floor(uv).astype(np.int32)


def camera_polygons(
    world: np.ndarray, pose: CameraPose, spec: CameraSpec
) -> tuple[list[np.ndarray], np.ndarray, np.ndarray, int]:
    """Project world quads (N, 4, 3): fixed-point pixel polygons, the input index of each, its
    farthest depth, and how many of them (the first ones) are unclipped quads.

    Quads wholly behind the near plane or wholly off one side of the image are dropped; those
    crossing the near plane are clipped (up to 8 vertices). Unclipped ones come first. Written
    with explicit per-vertex column operations: numpy's reductions over a 4-long axis cost ten
    times more than the arithmetic here.
    """
    n = len(world)
    if n == 0:
        return [], np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.float32), 0
    rot = pose.rotation.astype(np.float32)
    shift = (-pose.rotation @ pose.position).astype(np.float32)
    cam = (world.reshape(-1, 3) @ rot.T + shift).reshape(n, 4, 3)
    z = cam[..., 2]
    near = spec.near
    zmin = _min4(z)
    all_in = zmin >= near
    some = ~all_in & (_max4(z) >= near)
    f = spec.focal * _SCALE
    inv = f / np.maximum(z, near)
    u = cam[..., 0] * inv
    u += spec.cx * _SCALE + 0.5
    v = cam[..., 1] * inv
    v += spec.cy * _SCALE + 0.5
    w, h = spec.width * _SCALE, spec.height * _SCALE
    on = all_in & (_max4(u) >= 0) & (_min4(u) < w) & (_max4(v) >= 0) & (_min4(v) < h)
    idx = np.flatnonzero(on)
    px = np.empty((len(idx), 4, 2), dtype=np.int32)
    np.clip(u[idx], -_LIMIT, _LIMIT, out=px[..., 0], casting="unsafe")
    np.clip(v[idx], -_LIMIT, _LIMIT, out=px[..., 1], casting="unsafe")
    polys = list(px)
    unclipped = len(polys)
    clipped = np.flatnonzero(some)
    if len(clipped):
        cpx = project(clip_near(cam[clipped].astype(np.float64), near), spec)
        cu, cv = cpx[..., 0], cpx[..., 1]
        con = (cu.max(axis=1) >= 0) & (cu.min(axis=1) < w) & (cv.max(axis=1) >= 0) & (cv.min(axis=1) < h)
        polys.extend(cpx[con])
        idx = np.concatenate([idx, clipped[con]])
    return polys, idx, _max4(z)[idx], unclipped


def _min4(a: np.ndarray) -> np.ndarray:
    return np.minimum(np.minimum(a[:, 0], a[:, 1]), np.minimum(a[:, 2], a[:, 3]))


def _max4(a: np.ndarray) -> np.ndarray:
    return np.maximum(np.maximum(a[:, 0], a[:, 1]), np.maximum(a[:, 2], a[:, 3]))
