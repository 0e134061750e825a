"""Oriented boxes and line crossings: the primitives every collision and stop-line check uses."""

from __future__ import annotations

import numpy as np
import pytest

from datagen.worlds.sumo_frames import centres_from_fronts, front_from_centre, sumo_angle, yaw_from_sumo
from expert.geometry import box_corners, boxes_corners, boxes_overlap, crosses_left_to_right


def test_box_corners_are_where_the_box_is():
    c = box_corners(10.0, 5.0, np.pi / 2, 4.0, 2.0)  # pointing north
    assert np.allclose(c, [[9.0, 7.0], [9.0, 3.0], [11.0, 3.0], [11.0, 7.0]])
    many = boxes_corners(np.array([[10.0, 5.0]]), np.array([np.pi / 2]), np.array([4.0]), np.array([2.0]))
    assert np.allclose(many[0], c)


@pytest.mark.parametrize(
    "other, overlap",
    [
        ((3.9, 0.0, 0.0), True),  # bumpers overlap by 0.1 m
        ((4.1, 0.0, 0.0), False),
        ((0.0, 2.1, 0.0), False),  # side by side, 0.1 m apart
        ((3.0, 3.0, np.pi / 4), False),  # diagonal gap only a separating edge normal of the rotated box finds
        ((2.6, 1.6, np.pi / 4), True),
    ],
)
def test_separating_axis_overlap(other, overlap):
    ego = box_corners(0.0, 0.0, 0.0, 4.0, 2.0)
    x, y, yaw = other
    assert boxes_overlap(ego, box_corners(x, y, yaw, 4.0, 2.0)[None])[0] == overlap


def test_line_is_crossed_once_even_when_stopping_on_it():
    a, b = np.array([[0.0, -1.0]]), np.array([[0.0, 1.0]])  # a -> b points north
    # Left of a->b (pointing north) is west: moving east crosses left to right.
    path = [(-1.0, 0.0), (0.0, 0.0), (0.0, 0.0), (1.0, 0.0)]
    crossings = [bool(crosses_left_to_right(p, q, a, b)[0]) for p, q in zip(path, path[1:], strict=False)]
    assert crossings == [False, False, True]
    assert not crosses_left_to_right((1.0, 0.0), (-1.0, 0.0), a, b)[0]  # the other way is no crossing
    assert not crosses_left_to_right((-1.0, 3.0), (1.0, 3.0), a, b)[0]  # beside the segment


def test_sumo_conventions_round_trip():
    assert yaw_from_sumo(0.0) == pytest.approx(np.pi / 2)  # compass north
    assert yaw_from_sumo(90.0) == pytest.approx(0.0)  # east
    assert yaw_from_sumo(180.0) == pytest.approx(-np.pi / 2)
    for yaw in np.linspace(-3.1, 3.1, 13):
        assert yaw_from_sumo(sumo_angle(yaw)) == pytest.approx(yaw)
    fx, fy = front_from_centre(1.0, 2.0, np.pi / 2, 4.0)
    assert (fx, fy) == pytest.approx((1.0, 4.0))
    centres = centres_from_fronts(
        np.array([[fx, fy], [3.0, 0.0]]), np.array([np.pi / 2, 0.0]), np.array([4.0, 2.0])
    )
    assert centres == pytest.approx(np.array([[1.0, 2.0], [2.0, 0.0]]))
