"""The ego vehicle: a kinematic bicycle model whose state lives in Python.

The simulator never integrates the ego; each tick the world advances this model from the
driver's controls and pushes the resulting pose into SUMO, so the dynamics are the same whichever
backend runs and the ego's state is never read back from a simulator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from expert.geometry import wrap_angle
from expert.world import Control, EgoState


@dataclass(frozen=True)
class VehicleParams:
    """A mid-size passenger car. Reference point: the centre of the footprint, between the axles."""

    length: float = 4.7
    width: float = 1.9
    height: float = 1.5
    wheelbase: float = 2.9
    max_steer: float = math.radians(35.0)  # road-wheel angle at full lock
    max_steer_rate: float = math.radians(70.0)  # road-wheel degrees per second, lock to centre in 0.5 s
    max_accel: float = 3.5  # m/s², full throttle at low speed
    power_per_mass: float = 50.0  # W/kg: above ~14 m/s full throttle gives P / (m v); 0-100 km/h in ~10 s
    max_brake: float = 8.0  # m/s², full braking
    rolling: float = 0.1  # m/s² of rolling resistance while moving
    drag: float = 4.0e-4  # 1/m, aerodynamic deceleration drag * v²
    max_speed: float = 50.0

    @property
    def rear_to_ref(self) -> float:
        return self.wheelbase / 2


def actuate(p: VehicleParams, control: Control, steer_angle: float, speed: float, dt: float):
    """The road-wheel angle after one tick of steering (rate-limited towards the wheel's command) and
    the longitudinal acceleration the pedals give at `speed`: (angle, m/s²). Every backend's ego goes
    through this, so a Control means the same car whichever simulator moves it."""
    c = control.clipped()
    max_change = p.max_steer_rate * dt
    steer_angle += max(-max_change, min(max_change, c.steer * p.max_steer - steer_angle))
    drive = c.throttle * min(p.max_accel, p.power_per_mass / max(speed, 1e-3))
    resist = (p.rolling + p.drag * speed**2) if speed > 0 else 0.0
    return steer_angle, drive - c.brake * p.max_brake - resist


class EgoVehicle:
    """Kinematic bicycle at 20 Hz: steer/throttle/brake in, EgoState out. No reverse gear."""

    def __init__(self, params: VehicleParams, x: float, y: float, yaw: float, speed: float = 0.0) -> None:
        self.params = params
        self.x, self.y, self.yaw, self.speed = x, y, yaw, speed
        self.steer_angle = 0.0
        self.accel = 0.0
        self.yaw_rate = 0.0

    def step(self, control: Control, dt: float) -> None:
        p = self.params
        self.steer_angle, accel = actuate(p, control, self.steer_angle, self.speed, dt)
        new_speed = min(p.max_speed, self.speed + accel * dt)
        if new_speed < 0.0:  # brakes and resistance stop the car; they never push it backwards
            distance = self.speed * (self.speed / -accel) / 2  # covered until standstill
            new_speed = 0.0
        else:
            distance = (self.speed + new_speed) / 2 * dt
        self.accel = (new_speed - self.speed) / dt

        beta = math.atan(p.rear_to_ref / p.wheelbase * math.tan(self.steer_angle))
        heading = self.yaw + beta  # midpoint rule for the turn over this tick
        self.yaw_rate = (
            (self.speed + new_speed) / 2 * math.cos(beta) * math.tan(self.steer_angle) / p.wheelbase
        )
        mid_heading = heading + self.yaw_rate * dt / 2
        self.x += distance * math.cos(mid_heading)
        self.y += distance * math.sin(mid_heading)
        self.yaw = wrap_angle(self.yaw + self.yaw_rate * dt)
        self.speed = new_speed

    def pose(self) -> tuple[float, float, float]:
        return self.x, self.y, self.yaw

    def halt(self, pose: tuple[float, float, float], speed_before: float, dt: float) -> None:
        """An impact: the car is put back where it was before the tick that drove it into something
        solid, standing (CARLA's physics would stop it or throw it back; ours would pass through)."""
        self.x, self.y, self.yaw = pose
        self.accel = -speed_before / dt
        self.speed = 0.0
        self.yaw_rate = 0.0

    def state(self) -> EgoState:
        p = self.params
        return EgoState(
            x=self.x,
            y=self.y,
            yaw=self.yaw,
            speed=self.speed,
            accel=self.accel,
            yaw_rate=self.yaw_rate,
            steer_angle=self.steer_angle,
            length=p.length,
            width=p.width,
            height=p.height,
        )
