"""When a route ends and which scenario switches which test off: the rules of a scoring scale, in one
place, read against leaderboard@leaderboard-2.0 (route_scenario.py, statistics_manager.py),
scenario_runner@leaderboard-2.0 (atomic_criteria.py, atomic_behaviors.py, timer.py, the scenarios)
and Bench2Drive 0.0.4 (its route_scenario.py and tools/). docs/scoring.md names every departure.

Two scales are run from one drive. Bench2Drive's evaluator is Leaderboard 2.0's with one ending rule
changed (a blocked agent ends the route after 60 s, not 180 s); every other test, and the
deterministic simulation, are the same, so the Bench2Drive drive is the Leaderboard drive cut where
Bench2Drive would have stopped it. The monitor takes that cut while it runs (RouteMonitor).

`lb2` is the default. `strict` is this project's earlier, harsher ending: a collision ends the route
(what a drive is worth as training data after it has hit something), all else as `lb2`.
"""

from __future__ import annotations

from dataclasses import dataclass

from datagen.errors import InputError


@dataclass(frozen=True)
class ScoringRules:
    """The numbers of one scale. The names say where each comes from."""

    name: str
    # ActorBlockedTest(min_speed=0.1, max_time=180): standing this long ends the route.
    blocked_speed: float = 0.1
    blocked_s: float = 180.0
    # Bench2Drive's AgentBlockedTest: max_time=60.
    blocked_s_b2d: float = 60.0
    # RouteTimeoutBehavior: 300 s, plus each metre progressed at 10 % of the lane's speed limit.
    timeout_min_s: float = 300.0
    timeout_speed_share: float = 0.1
    # InRouteTest(offroad_max=30): 30 m from the route at once, or 30 % of the route driven beyond
    # half of that, is a route deviation.
    deviation_m: float = 30.0
    deviation_share: float = 0.30
    # MinimumSpeedRouteTest(checkpoints=4); Bench2Drive records 20 (its efficiency metric).
    min_speed_checkpoints: int = 4
    min_speed_checkpoints_b2d: int = 20
    min_speed_last: float = 0.95  # the last, unfinished checkpoint counts only past 95 % of the route
    # ScenarioTimeout(240) in the types that have one.
    scenario_timeout_s: float = 240.0
    # A collision ends the route (not Leaderboard 2.0: CollisionTest does not terminate).
    stop_at_collision: bool = False

    @property
    def deviation_safe_m(self) -> float:
        """InRouteTest's offroad_min: half of offroad_max unless given."""
        return self.deviation_m / 2


RULES: dict[str, ScoringRules] = {
    "lb2": ScoringRules("lb2"),
    "strict": ScoringRules("strict", stop_at_collision=True),
}


def scoring_rules(name: str) -> ScoringRules:
    """The rules a `--scoring` value names; an unknown one is the user's error."""
    if name not in RULES:
        raise InputError(f"--scoring: unknown rules {name!r} (one of: {', '.join(RULES)})")
    return RULES[name]


# Where a scenario runs, for the tests it switches: from this far before its trigger point (the
# obstacle, the junction entry, the parking spot) to this far past it. The official scenarios start at
# their own trigger waypoint and end when the ego is in front of an end waypoint; ours place the
# scenario at its trigger, so one window stands in for both.
SCENARIO_FROM_M = 60.0
SCENARIO_TO_M = 30.0
# Types whose official counterpart adds a ScenarioTimeout (route_obstacles: Accident, ParkedObstacle
# and their TwoWays; ConstructionObstacle(TwoWays); SignalizedJunctionLeftTurn and
# NonSignalizedJunctionLeftTurn; ParkingExit; the actor flows: EnterActorFlow / MergerIntoSlowTraffic
# for the merge, HighwayExit, InterurbanActorFlow and InterurbanAdvancedActorFlow; HazardAtSideLane
# (TwoWays); InvadingTurn).
TIMEOUT_TYPES = frozenset(
    {
        "Accident",
        "ParkedObstacle",
        "ConstructionObstacle",
        "SignalizedJunctionLeftTurn",
        "NonSignalizedJunction",
        "ParkingExit",
        "HighwayMerge",
        "EnterActorFlow",
        "MergerIntoSlowTraffic",
        "InterurbanActorFlow",
        "InterurbanAdvancedActorFlow",
        "HighwayExit",
        "ParkedObstacleTwoWays",
        "AccidentTwoWays",
        "ConstructionObstacleTwoWays",
        "VehicleOpensDoorTwoWays",
        "HazardAtSideLane",
        "HazardAtSideLaneTwoWays",
        "InvadingTurn",
    }
)
# Types that have a TwoWays variant (the ego passes an obstacle through the oncoming lane): while it
# runs, SwitchWrongDirectionTest(False) turns the wrong-direction part of OutsideRouteLanesTest off.
# VehicleOpensDoor has a ScenarioTimeout in its TwoWays variant only (VehicleOpensDoorTwoWays).
TWO_WAYS_TYPES = frozenset(
    {
        "Accident",
        "ParkedObstacle",
        "ConstructionObstacle",
        "VehicleOpensDoor",
        "ParkedObstacleTwoWays",
        "AccidentTwoWays",
        "ConstructionObstacleTwoWays",
        "VehicleOpensDoorTwoWays",
        "HazardAtSideLaneTwoWays",
    }
)


def scenario_switches(name: str, two_way: bool) -> tuple[bool, bool]:
    """(has a scenario timeout, turns the wrong-direction test off) for a scenario of type `name`
    placed on a two-way road (`two_way`: its TwoWays variant) or not."""
    two_ways = two_way and name in TWO_WAYS_TYPES
    return name in TIMEOUT_TYPES or (two_ways and name == "VehicleOpensDoor"), two_ways
