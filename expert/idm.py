"""The Intelligent Driver Model, as PDM-Lite uses it: one target speed per candidate object.

Every object that may slow the ego down (a car ahead, a crossing walker, a red light's stop line,
a stop sign, an obstacle) becomes an IDM leader with its own minimum gap s0 and time headway T;
the expert drives at the lowest of the speeds they allow, and that object is the "leading object".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from expert.plan import LeadingType

DELTA = 4.0  # acceleration exponent
MAX_ACCEL = 3.0  # m/s², a comfortable acceleration (the car can do 3.5)
COMFORT_DECEL_FAST = 3.72  # m/s² above 6.02 m/s (PDM-Lite)
COMFORT_DECEL_SLOW = 8.7  # m/s² below it
SLOW_SPEED = 6.02
HORIZON = 0.5  # seconds the IDM acceleration is applied to get a target speed for the controller


@dataclass(frozen=True)
class Gap:
    """Minimum gap s0 (m) and time headway T (s) per kind of leader (REFERENCE.md)."""

    s0: float
    T: float


GAPS = {
    LeadingType.VEHICLE: Gap(4.0, 0.25),
    LeadingType.WALKER: Gap(4.0, 0.1),
    LeadingType.RED_LIGHT: Gap(3.5, 0.1),
    LeadingType.STOP_SIGN: Gap(2.0, 0.1),
    LeadingType.OBSTACLE: Gap(2.0, 0.1),
}


def comfortable_decel(speed: float) -> float:
    return COMFORT_DECEL_FAST if speed > SLOW_SPEED else COMFORT_DECEL_SLOW


def idm_acceleration(
    speed: float, desired: float, gap: float | None, lead_speed: float, s0: float, T: float
) -> float:
    """IDM acceleration of a follower at `speed` wanting `desired`, `gap` metres (bumper to bumper)
    behind a leader at `lead_speed`; no leader when gap is None."""
    free = 1.0 - (speed / max(desired, 0.1)) ** DELTA
    if gap is None:
        return MAX_ACCEL * free
    b = comfortable_decel(speed)
    s_star = s0 + max(0.0, speed * T + speed * (speed - lead_speed) / (2.0 * math.sqrt(MAX_ACCEL * b)))
    return MAX_ACCEL * (free - (s_star / max(gap, 0.01)) ** 2)


def idm_target_speed(
    speed: float, desired: float, gap: float | None, lead_speed: float, kind: LeadingType
) -> float:
    """The speed to aim for now: the IDM acceleration applied over HORIZON, within [0, desired]."""
    g = GAPS[kind]
    if gap is not None and gap <= g.s0 * 0.5:
        return 0.0  # inside the minimum gap already: stand
    a = idm_acceleration(speed, desired, gap, lead_speed, g.s0, g.T)
    return min(desired, max(0.0, speed + a * HORIZON))
