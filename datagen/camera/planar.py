"""Plane geometry for building the static scene: offset polylines, strips and dashes of quads,
triangulation, bounding circles and a few vector helpers."""

from __future__ import annotations

import numpy as np

DASH, GAP = 3.0, 6.0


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


def lift(points: np.ndarray) -> np.ndarray:
    """Ground points (m, 2) on z = 0: (m, 3)."""
    return np.concatenate([points, np.zeros((len(points), 1))], axis=1)


def bounding_circle(points: np.ndarray) -> tuple[list[float], float]:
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
    if polygon_area(pts) < 0:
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


def unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / max(float(np.linalg.norm(v)), 1e-9)


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.cross of two 3-vectors with the same arithmetic (the same bits), without its general-case
    overhead: a scene build takes tens of thousands of face normals, and np.cross was a third of it."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def polygon_area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def midpoint(line: np.ndarray) -> np.ndarray:
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
    half = cum[-1] / 2
    return np.array([np.interp(half, cum, line[:, 0]), np.interp(half, cum, line[:, 1])])


def square(centre: np.ndarray, half: float) -> np.ndarray:
    return np.asarray(centre) + np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
