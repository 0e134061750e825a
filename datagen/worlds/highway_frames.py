"""Every conversion between highway-env's conventions and the project's world frame, in one place.

highway-env draws its world with pygame, y pointing down the screen: x east, y south, and a heading
that grows clockwise on screen. Its lanes are laid out for that picture (lane 0 is the left-most one
for a driver heading +x, right-hand traffic, ramps joining from the right). Mirroring y gives the
project's frame (x east, y north, yaw counter-clockwise) with the same picture, so left stays left:
the mirror is its own inverse, which is why one function serves both ways.

Positions need no other change: highway-env, like the world frame, places an object at the centre of
its footprint.
"""

from __future__ import annotations

import numpy as np

from expert.geometry import wrap_angle


def mirror_xy(points):
    """highway-env (x, y) <-> world (x, y), for one point (2,) or many (N, 2)."""
    return np.asarray(points, dtype=float) * np.array([1.0, -1.0])


def mirror_yaw(heading):
    """highway-env heading <-> world yaw, wrapped to [-pi, pi). Floats or arrays; also for steering
    angles (a left turn is a negative highway-env steering angle)."""
    return wrap_angle(-np.asarray(heading, dtype=float))
