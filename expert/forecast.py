"""Tracking and forecasting other road users from their observed positions.

Each actor is tracked by a Kalman filter on its position (constant-velocity state [x, y, vx, vy])
and one on its heading ([yaw, yaw rate]), so the forecast works from positions alone and survives
observation noise. The filters' matrices are fixed, so every track's covariance converges to the
same steady state: filterpy computes that steady-state gain once, and all tracks are then updated
together as arrays, which keeps a 150-car town well inside the expert's per-tick budget.

Forecasts: vehicles with constant speed and turn rate (the kinematic bicycle at its current
controls, seen from outside), walkers at constant velocity and at least 0.5 m/s along their heading.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from expert.geometry import wrap_angle
from expert.world import Actors

MIN_WALKER_SPEED = 0.5


@functools.cache
def steady_state_gain(dt: float, accel_noise: float, obs_noise: float, dim: int = 2) -> np.ndarray:
    """The steady-state Kalman gain of a constant-velocity filter in `dim` dimensions (state
    [positions..., velocities...]), found by running filterpy's filter until it converges."""
    kf = KalmanFilter(dim_x=2 * dim, dim_z=dim)
    kf.F = np.eye(2 * dim)
    kf.F[:dim, dim:] = np.eye(dim) * dt
    kf.H = np.hstack([np.eye(dim), np.zeros((dim, dim))])
    kf.Q = Q_discrete_white_noise(dim=2, dt=dt, var=accel_noise**2, block_size=dim, order_by_dim=False)
    kf.R = np.eye(dim) * obs_noise**2
    kf.P *= 10.0
    for _ in range(500):
        kf.predict()
        kf.update(np.zeros(dim))
    return kf.K.copy()


@dataclass
class Tracks:
    """Filtered state of the actors seen in the last view, row i for ids[i]."""

    ids: tuple[str, ...]
    xy: np.ndarray  # (N, 2)
    velocity: np.ndarray  # (N, 2)
    yaw: np.ndarray  # (N,)
    yaw_rate: np.ndarray  # (N,)

    @functools.cached_property
    def speed(self) -> np.ndarray:
        """Speeds (N,), worked out on first use (a tick reads them in several tests)."""
        return np.hypot(self.velocity[:, 0], self.velocity[:, 1])

    def near(self, x: float, y: float, radius: float) -> np.ndarray:
        """Rows of the tracks within `radius` of (x, y)."""
        if len(self.ids) == 0:
            return np.zeros(0, dtype=int)
        return (np.hypot(*(self.xy - np.array([x, y])).T) < radius).nonzero()[0]


class Tracker:
    """Steady-state Kalman filters for one class of actors (vehicles or walkers)."""

    def __init__(self, dt: float, accel_noise: float, obs_noise: float, yaw_noise: float) -> None:
        self.dt = dt
        self.k_pos = steady_state_gain(dt, accel_noise, obs_noise, 2)  # (4, 2)
        self.k_yaw = steady_state_gain(dt, 1.0, yaw_noise, 1)  # (2, 1)
        z = np.zeros(0)
        self.last = Tracks((), z.reshape(0, 2), z.reshape(0, 2), z, z)  # the state the next tick updates

    def update(self, actors: Actors, xy: np.ndarray, yaw: np.ndarray) -> Tracks:
        """Fold in one observation (positions and headings, possibly noisy) of `actors`."""
        n = len(actors)
        last = self.last
        fresh = None  # rows of actors seen for the first time
        if actors.ids == last.ids:  # the usual tick: the same actors in the same order (read only)
            p_xy, p_vel, p_yaw, p_rate = last.xy, last.velocity, last.yaw, last.yaw_rate
        else:
            rows = np.column_stack([last.xy, last.velocity, last.yaw, last.yaw_rate])
            where = {vid: k for k, vid in enumerate(last.ids)}
            prev = np.array([rows[where[i]] if i in where else _NEW for i in actors.ids]).reshape(n, 6)
            fresh = np.isnan(prev[:, 0])
            # New tracks start at the observation, moving as observed.
            v0, yaw0 = actors.speed[fresh], yaw[fresh]
            prev[fresh] = np.column_stack(
                [xy[fresh], v0 * np.cos(yaw0), v0 * np.sin(yaw0), yaw0, np.zeros(fresh.sum())]
            )
            p_xy, p_vel, p_yaw, p_rate = prev[:, 0:2], prev[:, 2:4], prev[:, 4], prev[:, 5]
        dt = self.dt
        pos = p_xy + p_vel * dt  # predict
        innov = xy - pos
        pos = pos + innov * self.k_pos[0, 0]
        vel = p_vel + innov * self.k_pos[2, 0]
        yaw_pred = p_yaw + p_rate * dt
        yaw_innov = wrap_angle(yaw - yaw_pred)
        new_yaw = yaw_pred + yaw_innov * self.k_yaw[0, 0]
        new_rate = p_rate + yaw_innov * self.k_yaw[1, 0]
        if fresh is not None:
            pos[fresh], new_yaw[fresh] = xy[fresh], yaw[fresh]
        self.last = Tracks(actors.ids, pos, vel, new_yaw, new_rate)
        return self.last


_NEW = np.full(6, np.nan)


def forecast_vehicles(tracks: Tracks, idx: np.ndarray, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centres (n, T, 2) and headings (n, T) of tracks[idx] at `times`, constant speed and turn rate."""
    speed = tracks.speed[idx][:, None]
    yaw0 = tracks.yaw[idx][:, None]
    rate = tracks.yaw_rate[idx][:, None]
    t = times[None, :]
    yaw = yaw0 + rate * t
    turning = np.abs(rate) > 1e-3
    safe_rate = np.where(turning, rate, 1.0)
    dx = np.where(turning, speed / safe_rate * (np.sin(yaw) - np.sin(yaw0)), speed * np.cos(yaw0) * t)
    dy = np.where(turning, speed / safe_rate * (np.cos(yaw0) - np.cos(yaw)), speed * np.sin(yaw0) * t)
    xy = tracks.xy[idx][:, None, :] + np.stack([dx, dy], axis=-1)
    return xy, yaw


def forecast_walkers(
    tracks: Tracks, idx: np.ndarray, times: np.ndarray, min_speed: float | np.ndarray = MIN_WALKER_SPEED
) -> tuple[np.ndarray, np.ndarray]:
    """Centres (n, T, 2) and headings (n, T) of walkers at constant velocity, at least `min_speed`
    along their heading (a standing walker may step off at any moment; per walker where an array)."""
    vel = tracks.velocity[idx]
    speed = np.hypot(vel[:, 0], vel[:, 1])
    yaw = tracks.yaw[idx]
    heading = np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
    floor = np.broadcast_to(np.asarray(min_speed, dtype=float), speed.shape)
    slow = speed < floor
    vel = np.where(slow[:, None], heading * floor[:, None], vel)
    xy = tracks.xy[idx][:, None, :] + vel[:, None, :] * times[None, :, None]
    return xy, np.repeat(np.arctan2(vel[:, 1], vel[:, 0])[:, None], len(times), axis=1)
