"""Every conversion from SUMO's conventions to the project's world frame, in one place.

- Frame: SUMO's network coordinates are metres, x east, y north, already shifted by netconvert's
  `netOffset` so the network starts near the origin. We use them as the world frame as they are;
  the offset is kept as `RoadMap.source_offset` (subtract it to get the source coordinates).
- Heading: SUMO gives compass degrees (0 = north, clockwise); the world frame uses radians
  counter-clockwise from +x (east).
- Position: SUMO places a vehicle at the centre of its front bumper; the world frame places every
  object at the centre of its footprint.
"""

from __future__ import annotations

import numpy as np

from expert.geometry import wrap_angle


def yaw_from_sumo(angle_deg):
    """SUMO compass degrees -> yaw in radians in [-pi, pi). Works on floats and arrays."""
    return wrap_angle(np.radians(90.0 - np.asarray(angle_deg, dtype=float)))


def sumo_angle(yaw) -> float:
    """Yaw in radians -> SUMO compass degrees in [0, 360)."""
    return float((90.0 - np.degrees(yaw)) % 360.0)


def centres_from_fronts(front: np.ndarray, yaw: np.ndarray, length: np.ndarray) -> np.ndarray:
    """Footprint centres (N, 2) of N objects whose front-bumper centres are `front` (N, 2), computed
    in place in `front` (a fresh array of the caller's)."""
    half = 0.5 * length
    front[:, 0] -= half * np.cos(yaw)
    front[:, 1] -= half * np.sin(yaw)
    return front


def front_from_centre(x: float, y: float, yaw: float, length: float) -> tuple[float, float]:
    half = 0.5 * length
    return x + half * float(np.cos(yaw)), y + half * float(np.sin(yaw))


# SUMO's per-link signal letters -> the world view's five (expert.world.Signal). Red-yellow ('u')
# still forbids entry; 's' (green after stopping, right turn on red) is a permissive green.
SIGNAL_LETTERS = str.maketrans({"u": "r", "s": "g", "O": "o"})
