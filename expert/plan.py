"""What the expert decides each tick besides its controls: the records the labels are made from."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from expert.route import Command


class LeadingType(str, Enum):
    """What kind of object lowers the target speed (the labels' `leading.type`)."""

    NONE = "none"
    VEHICLE = "vehicle"
    WALKER = "walker"
    RED_LIGHT = "red_light"
    STOP_SIGN = "stop_sign"
    OBSTACLE = "obstacle"


class Source(Enum):
    """Why an object lowers the target speed."""

    AHEAD = "ahead"  # it is in the ego's way along its path (a car ahead, a stop line, a walker on it)
    FORECAST = "forecast"  # its forecast meets the ego's
    PRIORITY = "priority"  # it has right of way at the junction the ego enters


@dataclass(frozen=True)
class LeadingObject:
    """The object that lowered the target speed most. `relative_yaw` is its heading minus the ego's
    (for lights and signs, 0); distance is bumper to object along the path, metres."""

    type: LeadingType = LeadingType.NONE
    id: str = ""
    distance: float = 0.0
    relative_yaw: float = 0.0
    speed: float = 0.0
    source: Source | None = None  # None while nothing leads


@dataclass(frozen=True)
class Hazards:
    """Which kinds of hazard shaped the plan this tick (one flag each, as the buckets use them)."""

    vehicle_leading: bool = False  # a vehicle ahead on the path within 30 m
    # A conflict, forecast or of right of way, with a vehicle heading towards the ego / across its path
    vehicle_oncoming: bool = False
    vehicle_crossing: bool = False
    walker: bool = False
    red_light: bool = False
    stop_sign: bool = False
    obstacle: bool = False
    emergency: bool = False


@dataclass(frozen=True)
class Plan:
    """The expert's plan at one tick. Points are in the ego frame (x forward, y left)."""

    path: np.ndarray  # (20, 2) at 1 m along the adjusted (possibly swerved) path; path[0] is the origin
    path_original: np.ndarray  # (20, 2) the same along the unswerved route
    changed_route: bool
    target_speed: float
    speed_limit: float
    leading: LeadingObject
    hazards: Hazards
    command: Command
    next_command: Command
    commentary: str
    route_s: float
    candidates: dict[LeadingType, float] = field(default_factory=dict)  # type -> speed it asked for
