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
    poses: list[CameraPose],
    spec: CameraSpec,
    margin: float = 0.0,
    reach: np.ndarray | None = None,
) -> np.ndarray:
    """Which bounding circles (ground-plane centres (N, 2), radii (N,)) can be in view of each
    camera of `spec`'s lens at `poses`: (C, N).

    A circle is kept when some of it lies within the far distance (or its own `reach`, if that is
    nearer: small things are left out sooner), in front of the camera and inside the horizontal
    field of view widened by the circle's radius; conservative by design (a circle kept that turns
    out invisible costs a little work, one dropped would be a hole).
    """
    far = spec.far if reach is None else np.minimum(reach, spec.far)
    position, facing, level = _ground_frames(poses)
    dx, dy = centre[:, 0] - position[:, 0:1], centre[:, 1] - position[:, 1:2]  # (C, N)
    fx, fy = facing[:, 0:1], facing[:, 1:2]
    ahead = dx * fx + dy * fy
    side = np.abs(dy * fx - dx * fy)
    half = math.radians(spec.fov) / 2.0
    r = radius + margin
    keep = (
        (ahead > -r)
        & (side - r / math.cos(half) < np.maximum(ahead, 0.0) * math.tan(half))
        & (dx**2 + dy**2 < (far + r) ** 2)
    )
    for k in (~level).nonzero()[0]:  # looking straight down or up: only the distance test applies
        keep[k] = np.hypot(dx[k], dy[k]) - radius < far
    return keep


def occluded(
    centre: np.ndarray,
    radius: np.ndarray,
    top: np.ndarray,
    foot: np.ndarray,
    height: np.ndarray,
    poses: list[CameraPose],
    item_camera: np.ndarray | None = None,
    foot_camera: np.ndarray | None = None,
) -> np.ndarray:
    """Which items (ground circles centre (M, 2), radius, top height) are hidden behind a building.

    Conservative: an item is hidden only when one building (footprint (B, 4, 2), height) lies
    wholly in front of the camera, covers the item's whole angular extent as seen from above,
    ends nearer than the item begins, and is at least as tall as both the item and the camera.
    Every sight line to the item then passes through the building: from the camera's height
    down to the ground in front, and up to the item's top, all below the building's roof.

    Several cameras at once: item i is seen from poses[item_camera[i]] and tested against the
    buildings whose foot_camera is the same (both all 0, the first camera, where not given).
    """
    hidden = np.zeros(len(centre), dtype=bool)
    if not len(foot) or not len(centre):
        return hidden
    item_camera = np.zeros(len(centre), dtype=int) if item_camera is None else item_camera
    foot_camera = np.zeros(len(foot), dtype=int) if foot_camera is None else foot_camera
    position, facing, level = _ground_frames(poses)
    eye = np.array([float(pose.position[2]) for pose in poses])
    cam, f = position[foot_camera], facing[foot_camera]
    bx, by = foot[..., 0] - cam[:, 0:1], foot[..., 1] - cam[:, 1:2]
    fx, fy = f[:, 0:1], f[:, 1:2]
    bz, bs = bx * fx + by * fy, bx * fy - by * fx  # ahead, to the right
    ang = np.arctan2(bs, bz)
    usable = (_min4(bz) > 0.5) & (height >= eye[foot_camera]) & level[foot_camera]
    if not np.count_nonzero(usable):
        return hidden
    lo_b, hi_b = _min4(ang)[usable], _max4(ang)[usable]
    far_b = np.sqrt(_max4(bz * bz + bs * bs))[usable]
    top_b, camera_b = height[usable], foot_camera[usable]
    cam, f = position[item_camera], facing[item_camera]
    dx, dy = centre[:, 0] - cam[:, 0], centre[:, 1] - cam[:, 1]
    fx, fy = f[:, 0], f[:, 1]
    dist = np.sqrt(dx * dx + dy * dy)
    a = np.arctan2(dx * fy - dy * fx, dx * fx + dy * fy)
    half = np.arcsin(np.clip(radius / np.maximum(dist, 1e-6), 0.0, 1.0))
    testable = dist > radius + 0.5
    occ = (
        ((a - half)[:, None] >= lo_b[None])
        & ((a + half)[:, None] <= hi_b[None])
        & ((dist - radius)[:, None] > far_b[None])
        & (top[:, None] <= top_b[None])
        & (item_camera[:, None] == camera_b[None])
    )
    return testable & occ.any(axis=1)


def _ground_frames(poses: list[CameraPose]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per camera: its ground position (C, 2), its unit heading on the ground (C, 2), and whether it
    has one (False for a camera looking straight down or up; its heading is then +x)."""
    position = np.array([pose.position[:2] for pose in poses])
    facing, level = np.zeros((len(poses), 2)), np.zeros(len(poses), dtype=bool)
    for k, pose in enumerate(poses):
        fwd = pose.forward[:2]
        norm = math.hypot(float(fwd[0]), float(fwd[1]))
        level[k] = norm >= 1e-6
        facing[k] = fwd / norm if level[k] else (1.0, 0.0)
    return position, facing, level


def clip_near(cam: np.ndarray, near: float) -> np.ndarray:
    """Clip camera-frame polygons to z >= near. Vertex-major: (K, 3, N) in, (2K, 3, N) out, padded
    with repeated vertices.

    Per input vertex i two output slots: the vertex itself where it is in front of the plane, and
    the crossing of edge i -> i+1 where that edge crosses it; empty slots repeat the last filled
    one (cyclically), so the output is the exact clipped polygon with zero-length edges.
    """
    k, _, n = cam.shape
    nxt = cam[(np.arange(k) + 1) % k]
    z0, z1 = cam[:, 2], nxt[:, 2]
    in0, in1 = z0 >= near, z1 >= near
    dz = z1 - z0
    t = (near - z0) / np.where(np.abs(dz) > 1e-9, dz, 1.0)
    out = np.empty((2 * k, 3, n), dtype=cam.dtype)
    out[0::2] = cam
    out[1::2] = cam + (nxt - cam) * t[:, None]
    valid = np.empty((2 * k, n), dtype=bool)
    valid[0::2] = in0
    valid[1::2] = in0 ^ in1
    last = np.maximum.accumulate(np.where(valid, np.arange(2 * k)[:, None], -1), axis=0)
    # Leading empty slots take the polygon's last filled slot: the polygon is cyclic.
    tail = (2 * k - 1) - np.argmax(valid[::-1], axis=0)
    last = np.where(last < 0, tail, last)
    out = out[last, :, np.arange(n)].transpose(0, 2, 1)  # advanced indices first: (2K, N, 3)
    out[:, 2] = np.maximum(out[:, 2], near)  # rounding must not put a vertex behind the plane
    return out


def project(cam: np.ndarray, spec: CameraSpec) -> tuple[np.ndarray, np.ndarray]:
    """Vertex-major camera-frame points (K, 3, N): fixed-point pixel columns u, v (K, N).

    Depths are taken as at least the near plane (points behind it give meaningless pixels, and
    only polygons wholly in front are used unclipped) and pixels clamped to +-_LIMIT, which a
    polygon within a kilometre never reaches but keeps cv2's fixed-point arithmetic safe.
    """
    inv = (spec.focal * _SCALE) / np.maximum(cam[:, 2], spec.near)
    u = cam[:, 0] * inv
    u += spec.cx * _SCALE + 0.5
    v = cam[:, 1] * inv
    v += spec.cy * _SCALE + 0.5
    np.clip(u, -_LIMIT, _LIMIT, out=u)
    np.clip(v, -_LIMIT, _LIMIT, out=v)
    return u, v


def _pixels(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Vertex-major pixel columns (K, N) as N polygons (N, K, 2) int32 for cv2."""
    px = np.empty((u.shape[1], u.shape[0], 2), dtype=np.int32)
    px[..., 0] = u.T
    px[..., 1] = v.T
    return px


def camera_polygons(
    worlds: list[np.ndarray], poses: list[CameraPose], spec: CameraSpec
) -> list[tuple[list[np.ndarray], np.ndarray, np.ndarray, int]]:
    """Project world quads (N, 4, 3), one array per camera of `spec`'s lens: per camera, fixed-point
    pixel polygons, the input index of each, its farthest depth, and how many of them (the first
    ones) are unclipped quads.

    Quads wholly behind the near plane or wholly off one side of the image are dropped; those
    crossing the near plane are clipped (up to 8 vertices). The arithmetic runs vertex-major,
    (vertex, coordinate, quad), so that every per-quad minimum or maximum is a reduction over
    the first axis: numpy's reductions over a short last axis cost ten times more. The cameras'
    quads go through it together, side by side (a frame's front and augmented views are a few
    hundred quads each, and the cost is the number of numpy calls, not their length).
    """
    blocks = []
    for world, pose in zip(worlds, poses, strict=True):
        n = len(world)
        rot = pose.rotation.astype(np.float32)
        shift = (-pose.rotation @ pose.position).astype(np.float32)
        cam = rot @ world.reshape(n, 12).T.reshape(4, 3, n)
        cam += shift[:, None]
        blocks.append(cam)
    cam = blocks[0] if len(blocks) == 1 else np.concatenate(blocks, axis=2)
    z = cam[:, 2]  # (4, N)
    near = spec.near
    all_in = z.min(axis=0) >= near
    zmax = z.max(axis=0)
    some = ~all_in & (zmax >= near)
    u, v = project(cam, spec)
    w, h = spec.width * _SCALE, spec.height * _SCALE
    idx = (all_in & _on_screen(u, v, w, h)).nonzero()[0]
    px = _pixels(u[:, idx], v[:, idx])
    clipped = some.nonzero()[0]
    if len(clipped):
        cu, cv = project(clip_near(cam[:, :, clipped], near), spec)
        con = _on_screen(cu, cv, w, h)
        clipped, clipped_px = clipped[con], _pixels(cu[:, con], cv[:, con])
    else:
        clipped_px = np.zeros((0, 2 * 4, 2), dtype=np.int32)
    ends = np.cumsum([len(world) for world in worlds])
    cuts, clipped_cuts = np.searchsorted(idx, ends).tolist(), np.searchsorted(clipped, ends).tolist()
    out = []
    a = ca = start = 0
    for b, cb, end in zip(cuts, clipped_cuts, ends.tolist(), strict=True):
        index = np.concatenate([idx[a:b], clipped[ca:cb]])
        out.append(([*px[a:b], *clipped_px[ca:cb]], index - start, zmax[index], b - a))
        a, ca, start = b, cb, end
    return out


def _on_screen(u: np.ndarray, v: np.ndarray, w: float, h: float) -> np.ndarray:
    """Polygons (vertex-major pixel columns) not wholly beyond one edge of the image."""
    return (u.max(axis=0) >= 0) & (u.min(axis=0) < w) & (v.max(axis=0) >= 0) & (v.min(axis=0) < h)


def _min4(a: np.ndarray) -> np.ndarray:
    return np.minimum(np.minimum(a[:, 0], a[:, 1]), np.minimum(a[:, 2], a[:, 3]))


def _max4(a: np.ndarray) -> np.ndarray:
    return np.maximum(np.maximum(a[:, 0], a[:, 1]), np.maximum(a[:, 2], a[:, 3]))
