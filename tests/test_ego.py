"""The ego's bicycle model: limits close to a passenger car."""

from __future__ import annotations

import math

import pytest

from datagen.worlds.ego import EgoVehicle, VehicleParams
from expert.world import Control

DT = 0.05
P = VehicleParams()


def run(ego: EgoVehicle, control: Control, seconds: float) -> None:
    for _ in range(round(seconds / DT)):
        ego.step(control, DT)


def test_full_throttle_is_limited_and_fades_with_speed():
    ego = EgoVehicle(P, 0.0, 0.0, 0.0)
    ego.step(Control(throttle=1.0), DT)
    assert ego.accel == pytest.approx(P.max_accel, abs=0.01)
    run(ego, Control(throttle=1.0), 6.0)
    assert 0.0 < ego.accel < P.max_accel * 0.8  # power-limited at speed
    assert 15.0 < ego.speed < 25.0  # 0-100 km/h in roughly 9-10 s


def test_brake_never_reverses():
    ego = EgoVehicle(P, 0.0, 0.0, 0.0, speed=1.0)
    run(ego, Control(brake=1.0, throttle=0.0), 1.0)
    assert ego.speed == 0.0 and ego.x == pytest.approx(1.0 / (2 * (P.max_brake + P.rolling)), rel=0.02)


def test_steering_is_rate_limited_and_turns_on_the_bicycle_circle():
    ego = EgoVehicle(P, 0.0, 0.0, 0.0, speed=5.0)
    ego.step(Control(steer=1.0), DT)
    assert ego.steer_angle == pytest.approx(P.max_steer_rate * DT)
    run(ego, Control(steer=1.0, throttle=0.05), 1.0)
    assert ego.steer_angle == pytest.approx(P.max_steer)
    beta = math.atan(0.5 * math.tan(P.max_steer))
    expected_rate = ego.speed * math.cos(beta) * math.tan(P.max_steer) / P.wheelbase
    assert ego.yaw_rate == pytest.approx(expected_rate, rel=0.02)
    assert ego.yaw_rate > 0  # positive steer turns left (counter-clockwise)
