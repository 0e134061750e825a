"""Planar geometry in the world frame: oriented boxes, separating-axis overlap, segment crossing.

One implementation serves both the simulator's event checks (did the ego hit something) and the
expert's forecasts (will it), so that what the expert avoids is exactly what the scorer counts.
"""

from __future__ import annotations

import math

import numpy as np

# Corner order of a box in its own frame: front-left, rear-left, rear-right, front-right (CCW).
_UNIT_CORNERS = np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]])


def box_corners(x: float, y: float, yaw: float, length: float, width: float) -> np.ndarray:
    """Corners (4, 2) of a box centred at (x, y), its length along `yaw`, in `_UNIT_CORNERS`' order.

    In plain floats: for one box, numpy's per-call overhead would be most of the cost, and the
    simulator and the expert ask for several boxes every tick.
    """
    c, s = math.cos(yaw), math.sin(yaw)
    hl, hw = 0.5 * length, 0.5 * width
    ax, ay = hl * c, hl * s  # half the length along the heading
    bx, by = hw * s, hw * c  # half the width to the left is (-bx, by)
    return np.array([[x + ax - bx, y + ay + by], [x - ax - bx, y - ay + by],
                     [x - ax + bx, y - ay - by], [x + ax + bx, y + ay - by]])  # fmt: skip


def boxes_corners(xy: np.ndarray, yaw: np.ndarray, length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Corners (N, 4, 2) of N boxes, vectorised."""
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    lx = _UNIT_CORNERS[None, :, 0] * np.asarray(length)[:, None]
    ly = _UNIT_CORNERS[None, :, 1] * np.asarray(width)[:, None]
    return np.stack([xy[:, 0:1] + lx * c - ly * s, xy[:, 1:2] + lx * s + ly * c], axis=2)


def boxes_overlap(box: np.ndarray, others: np.ndarray) -> np.ndarray:
    """Whether the convex box `box` (4, 2) overlaps each of `others` (N, 4, 2), by separating axes.

    Two rectangles are disjoint exactly when one of their four edge normals separates their
    projections; touching counts as overlap.
    """
    others = np.asarray(others, dtype=float).reshape(-1, 4, 2)
    if len(others) == 0:
        return np.zeros(0, dtype=bool)
    own_axes = _edge_normals(box[None])  # (1, 2, 2)
    other_axes = _edge_normals(others)  # (N, 2, 2)
    axes = np.concatenate([np.broadcast_to(own_axes, other_axes.shape), other_axes], axis=1)  # (N, 4, 2)
    pa = np.einsum("kd,nad->nak", box, axes)  # (N, 4 axes, 4 corners)
    pb = np.einsum("nkd,nad->nak", others, axes)
    separated = (pa.max(axis=2) < pb.min(axis=2)) | (pb.max(axis=2) < pa.min(axis=2))
    return ~separated.any(axis=1)


def pairwise_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether box a[k] overlaps box b[k] for each k; a and b are (K, 4, 2). Separating axes, as
    `boxes_overlap`, but pairing boxes one to one (the ego at time t with an actor at time t)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if len(a) == 0:
        return np.zeros(0, dtype=bool)
    axes = np.concatenate([_edge_normals(a), _edge_normals(b)], axis=1)  # (K, 4, 2)
    pa = np.einsum("kcd,kad->kac", a, axes)
    pb = np.einsum("kcd,kad->kac", b, axes)
    separated = (pa.max(axis=2) < pb.min(axis=2)) | (pb.max(axis=2) < pa.min(axis=2))
    return ~separated.any(axis=1)


def _edge_normals(boxes: np.ndarray) -> np.ndarray:
    """Two unit edge normals per rectangle (N, 2, 2); the other two are their opposites."""
    edges = boxes[:, 1:3] - boxes[:, 0:2]  # edges 0->1 and 1->2
    normals = np.stack([-edges[..., 1], edges[..., 0]], axis=-1)
    norm = np.linalg.norm(normals, axis=-1, keepdims=True)
    return normals / np.where(norm > 0, norm, 1.0)


def cross2(u, v):
    """z of the cross product of 2-D vectors (broadcasting): positive when v is left of u."""
    u, v = np.asarray(u), np.asarray(v)
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def crosses_left_to_right(p0, p1, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether the move p0 -> p1 crosses each directed segment a[k] -> b[k] from its left side (or
    from on it) to strictly its right side. Vectorised over k.

    Half-open on purpose: a point that stops exactly on a line crosses it once, on the tick it
    leaves, not twice.
    """
    a, b = np.asarray(a, dtype=float).reshape(-1, 2), np.asarray(b, dtype=float).reshape(-1, 2)
    p0, p1 = np.asarray(p0, dtype=float), np.asarray(p1, dtype=float)
    side0, side1 = _orient(a, b, p0), _orient(a, b, p1)
    ends_a, ends_b = _orient(p0, p1, a), _orient(p0, p1, b)
    return (side0 >= 0) & (side1 < 0) & (ends_a * ends_b <= 0)


def _orient(o, u, v):
    """Twice the signed area of triangle (o, u, v): positive when v lies left of o -> u."""
    return cross2(u - o, v - o)


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Angle wrapped to [-pi, pi)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


def world_to_frame(points, x: float, y: float, yaw: float) -> np.ndarray:
    """World points (N, 2) in the frame of a pose at (x, y, yaw): x forward, y left (REP-103). With
    the ego's pose this is the ego frame every label, the expert's path and the headlights use."""
    c, s = math.cos(yaw), math.sin(yaw)
    rel = np.asarray(points, dtype=float) - (x, y)
    return np.stack([rel[:, 0] * c + rel[:, 1] * s, -rel[:, 0] * s + rel[:, 1] * c], axis=1)


def frame_to_world(points, x: float, y: float, yaw: float) -> np.ndarray:
    """The inverse of `world_to_frame`: points (N, 2) of the frame of a pose at (x, y, yaw) in the
    world frame."""
    c, s = math.cos(yaw), math.sin(yaw)
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    return np.stack([x + p[:, 0] * c - p[:, 1] * s, y + p[:, 0] * s + p[:, 1] * c], axis=1)


def point_along(points: np.ndarray, s: float) -> tuple[np.ndarray, float]:
    """The point at arc length `s` along a polyline (clamped to its ends) and the heading there."""
    seg = np.diff(points, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    s = min(max(float(s), 0.0), float(cum[-1]))
    i = min(max(int(np.searchsorted(cum, s, side="right")) - 1, 0), len(seg) - 1)
    t = (s - cum[i]) / lengths[i] if lengths[i] > 0 else 0.0
    return points[i] + t * seg[i], float(np.arctan2(seg[i, 1], seg[i, 0]))
