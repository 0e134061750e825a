"""Bench2Drive's own metrics (tools/efficiency_smoothness_benchmark.py of Bench2Drive 0.0.4):
driving efficiency from its 20 min-speed checkpoints, and comfort ("smoothness") from the ego's
motion, as that script computes them from the frames it records at 10 Hz.

Comfort: the ego's frames cut into chunks of 20 (2 s; a last, shorter chunk dropped; a drive of at
most 20 frames is one chunk); a chunk is comfortable when every smoothed quantity stays strictly
within nuPlan's bounds. Smoothing is Savitzky-Golay (window 7, order 2), jerks its first derivative.
Longitudinal and lateral acceleration are the acceleration vector's parts along the car and across
it. Yaw rate is taken in rad/s (Bench2Drive feeds CARLA's deg/s against the rad/s bounds; we do not
copy that slip), and its "yaw acceleration" is, as in that script, the smoothed yaw rate.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
from scipy.signal import savgol_filter

FRAME_DT = 0.1  # Bench2Drive records (and runs) at 10 Hz
CHUNK = 20
WINDOW, ORDER = 7, 2
BOUNDS = {
    "lon_accel": (-4.05, 2.40),
    "lat_accel": (-4.89, 4.89),
    "jerk": (-8.37, 8.37),
    "lon_jerk": (-4.13, 4.13),
    "yaw_accel": (-1.93, 1.93),
    "yaw_rate": (-0.95, 0.95),
}
EFFICIENCY_CAP = 1000.0  # checkpoint values above this percentage are dropped


@dataclass
class MotionLog:
    """The ego's velocity vector, heading and yaw rate, one row per recorded frame."""

    rows: list[tuple[float, float, float, float]] = field(default_factory=list)

    def add(self, vx: float, vy: float, yaw: float, yaw_rate: float) -> None:
        self.rows.append((vx, vy, yaw, yaw_rate))


def comfort(log: MotionLog, upto: int | None = None) -> float:
    """Share of comfortable 20-frame chunks among the first `upto` frames (all by default)."""
    rows = np.array(log.rows[:upto], dtype=float).reshape(-1, 4)
    if len(rows) < 2:
        return 1.0
    if len(rows) <= CHUNK:
        return 1.0 if _comfortable(rows) else 0.0
    chunks = [rows[i : i + CHUNK] for i in range(0, len(rows) - CHUNK + 1, CHUNK)]
    return float(np.mean([_comfortable(c) for c in chunks]))


def _comfortable(rows: np.ndarray) -> bool:
    velocity, yaw, yaw_rate = rows[:, :2], rows[:, 2], rows[:, 3]
    accel = np.gradient(velocity, FRAME_DT, axis=0)  # CARLA's acceleration vector per frame
    forward = np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
    right = np.stack([np.sin(yaw), -np.cos(yaw)], axis=1)
    window = min(WINDOW, len(rows))
    if window <= ORDER:
        return True

    def smooth(x: np.ndarray, deriv: int = 0) -> np.ndarray:
        return _savgol(len(x), window, deriv) @ x

    lon = smooth(np.einsum("ij,ij->i", accel, forward))
    magnitude = smooth(np.hypot(accel[:, 0], accel[:, 1]))
    values = {
        "lon_accel": lon,
        "lat_accel": smooth(np.einsum("ij,ij->i", accel, right)),
        "jerk": smooth(magnitude, 1),
        "lon_jerk": smooth(lon, 1),
        "yaw_accel": smooth(yaw_rate),
        "yaw_rate": smooth(yaw_rate),
    }
    return all(bool(np.all((v > BOUNDS[k][0]) & (v < BOUNDS[k][1]))) for k, v in values.items())


@functools.lru_cache(maxsize=64)
def _savgol(n: int, window: int, deriv: int) -> np.ndarray:
    """Savitzky-Golay smoothing (scipy's, edges fitted: mode 'interp') of n samples as the (n, n)
    matrix it is: scipy applied to the identity once, so a chunk is smoothed by one product."""
    return savgol_filter(np.eye(n), window, ORDER, deriv=deriv, delta=FRAME_DT, axis=0)


def efficiency(checkpoint_values: list[float]) -> float | None:
    """The mean of a route's min-speed checkpoint values (the ego's mean speed over the background
    traffic's, percent), values over 1000 % dropped; None where none is left."""
    kept = [v for v in checkpoint_values if v <= EFFICIENCY_CAP]
    return float(np.mean(kept)) if kept else None
