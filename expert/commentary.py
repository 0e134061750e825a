"""One sentence per tick from the expert's own logic: a route action, a speed action, a reason.

The shape follows the SimLingo/CarLLaVA commentary ("Follow the route. Decelerate to stay behind
the stopped car 12 m ahead."), so a model can be asked to explain what it does.
"""

from __future__ import annotations

from expert.plan import LeadingObject, LeadingType, Source
from expert.route import Command

_TURNS = {
    Command.LEFT: "Turn left at the junction.",
    Command.RIGHT: "Turn right at the junction.",
    Command.STRAIGHT: "Go straight through the junction.",
    Command.CHANGE_LANE_LEFT: "Change to the left lane.",
    Command.CHANGE_LANE_RIGHT: "Change to the right lane.",
}
_OBSTACLE_NAMES = {
    "parked_car": "parked car",
    "cone": "construction site",
    "barrier": "construction site",
    "sign": "construction site",
    "door": "open car door",
    "accident": "accident",
    "bicycle": "slow cyclists",
}


def obstacle_name(kinds: set[str]) -> str:
    if "door" in kinds:
        return "open car door"
    if {"cone", "barrier"} & kinds and "parked_car" in kinds:
        return "accident"
    if {"cone", "barrier", "sign"} & kinds:
        return "construction site"
    return _OBSTACLE_NAMES.get(next(iter(kinds), ""), "obstacle")


def route_action(
    command: Command,
    upcoming: Command | None,
    swerve: str | None,
    waiting: bool,
    aside: bool,
    keep_right: bool = False,
) -> str:
    if aside:
        return "Move aside for the emergency vehicle."
    if keep_right:
        return "Keep to the right of the lane for the oncoming cars."
    if swerve and waiting:
        return f"Wait for a gap in the oncoming traffic before going around the {swerve}."
    if swerve:
        return f"Go around the {swerve}."
    if upcoming in _TURNS:
        return _TURNS[upcoming]
    if command in _TURNS:
        return _TURNS[command]
    return "Follow the route."


def speed_action(speed: float, target: float) -> str:
    if target < 0.1:
        return "Remain stopped" if speed < 0.2 else "Stop now"
    if target > speed + 1.0:
        return "Accelerate"
    if target < speed - 1.0:
        return "Decelerate"
    return "Maintain your current speed"


def reason(leading: LeadingObject, kind: str, limit_reason: str, cleared_stop: bool) -> str:
    t = leading.type
    if t is LeadingType.VEHICLE:
        noun = kind or "car"
        state = "stopped " if leading.speed < 0.5 else ""
        if leading.source is Source.PRIORITY:
            return f"to give way to the {noun} with priority"
        if leading.source is Source.FORECAST:
            return f"to avoid the {noun} crossing your path"
        return f"to stay behind the {state}{noun} {leading.distance:.0f} m ahead"
    if t is LeadingType.WALKER:
        return "due to the pedestrian crossing your path"
    if t is LeadingType.RED_LIGHT:
        return "due to the red traffic light" if kind != "yellow" else "due to the yellow traffic light"
    if t is LeadingType.STOP_SIGN:
        return "for the stop sign"
    if t is LeadingType.OBSTACLE:
        return f"due to the {kind or 'obstacle'} ahead"
    if cleared_stop:
        return "since you cleared the stop sign"
    return limit_reason or "to drive with the target speed"


def sentence(route: str, speed: str, why: str) -> str:
    return f"{route} {speed} {why}."
