"""The controllers that turn a plan into pedals and steering, shared by the expert and the learned
agent so that a model is judged on its plan, not on a different controller.

Lateral: PID on the heading error to a point on the path a lookahead distance ahead, the distance
growing with speed (PDM-Lite's 2.4 to 10.5 m). Longitudinal: PID on the speed error, mapped to
throttle or brake, holding the brake at a standstill.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from expert.geometry import wrap_angle
from expert.timebase import SIM_DT
from expert.world import Control, EgoState


class PID:
    """PID with an integral and derivative over a short window of past errors (as carla_garage),
    which bounds wind-up without a separate clamp."""

    def __init__(self, kp: float, ki: float, kd: float, dt: float = SIM_DT, window: int = 20) -> None:
        self.kp, self.ki, self.kd, self.dt = kp, ki, kd, dt
        self.errors: deque[float] = deque(maxlen=window)

    def step(self, error: float) -> float:
        self.errors.append(error)
        integral = sum(self.errors) * self.dt
        derivative = (self.errors[-1] - self.errors[-2]) / self.dt if len(self.errors) > 1 else 0.0
        return self.kp * error + self.ki * integral + self.kd * derivative

    def reset(self) -> None:
        self.errors.clear()


@dataclass(frozen=True)
class LateralParams:
    """Gains for the ego's bicycle model. PDM-Lite's (kp 3.12, ki 0.64, kd 1.38) are tuned for CARLA's
    normalised steering and overshoot by more than a metre here; these keep the tracking error
    under 0.3 m on circles of 6 to 100 m radius at 2 to 18 m/s and under 0.8 m through a lane
    change (tests/test_controllers.py)."""

    kp: float = 1.6
    ki: float = 0.0
    kd: float = 0.0
    min_lookahead: float = 2.4
    max_lookahead: float = 10.5
    lookahead_per_mps: float = 0.2  # lookahead = min + this * speed, capped at max


class LateralController:
    def __init__(self, params: LateralParams | None = None, dt: float = SIM_DT) -> None:
        self.params = params or LateralParams()
        p = self.params
        self.pid = PID(p.kp, p.ki, p.kd, dt=dt, window=10)

    def lookahead(self, speed: float) -> float:
        p = self.params
        return min(p.max_lookahead, p.min_lookahead + p.lookahead_per_mps * max(speed, 0.0))

    def steer(self, ego: EgoState, path: np.ndarray) -> float:
        """Normalised steer in [-1, 1] that turns the ego towards `path` (world frame, (N, 2), ordered
        ahead of the ego)."""
        target = _point_ahead(path, np.array([ego.x, ego.y]), self.lookahead(ego.speed))
        bearing = math.atan2(target[1] - ego.y, target[0] - ego.x)
        error = wrap_angle(bearing - ego.yaw)
        return min(max(float(self.pid.step(error)), -1.0), 1.0)


@dataclass(frozen=True)
class LongitudinalParams:
    kp: float = 1.75
    ki: float = 1.0
    kd: float = 2.0
    max_throttle: float = 0.85
    brake_gain: float = 0.4  # brake per m/s of overspeed beyond the deadband
    brake_deadband: float = 0.5  # m/s over the target before braking instead of coasting
    stop_speed: float = 0.1  # at or below this with a near-zero target, hold the brake


class LongitudinalController:
    def __init__(self, params: LongitudinalParams | None = None, dt: float = SIM_DT) -> None:
        self.params = params or LongitudinalParams()
        p = self.params
        self.pid = PID(p.kp, p.ki, p.kd, dt=dt, window=20)

    def pedals(self, speed: float, target_speed: float) -> tuple[float, float]:
        """(throttle, brake) to bring `speed` to `target_speed`."""
        p = self.params
        if target_speed < 0.05 and speed <= p.stop_speed:
            self.pid.reset()
            return 0.0, 1.0  # hold the brake when stopped: never creep away from a stop line
        error = target_speed - speed
        if error < -p.brake_deadband or target_speed < 0.05:
            self.pid.reset()
            return 0.0, min(max(p.brake_gain * (-error), 0.15), 1.0)
        u = self.pid.step(error)
        return min(max(float(u), 0.0), p.max_throttle), 0.0


class RouteFollower:
    """Lateral plus longitudinal control along a path at a target speed: the pair both drivers use."""

    def __init__(self, dt: float = SIM_DT) -> None:
        self.lateral = LateralController(dt=dt)
        self.longitudinal = LongitudinalController(dt=dt)

    def control(self, ego: EgoState, path: np.ndarray, target_speed: float) -> Control:
        throttle, brake = self.longitudinal.pedals(ego.speed, target_speed)
        return Control(steer=self.lateral.steer(ego, path), throttle=throttle, brake=brake)


def _point_ahead(path: np.ndarray, origin: np.ndarray, distance: float) -> np.ndarray:
    """The first path point at least `distance` from origin (the last point if none is)."""
    d = np.hypot(*(path - origin).T)
    far = (d >= distance).nonzero()[0]
    return path[far[0]] if len(far) else path[-1]
