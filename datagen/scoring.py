"""CARLA Leaderboard 2.0 scoring, in one place: route completion (RC), the multiplicative infraction
penalty (IS), the driving score DS = RC x IS per route, and the summary over routes.

Penalties per event: collision with a pedestrian x0.5, a vehicle x0.6, static layout x0.65; red
light x0.7; stop sign x0.8; scenario timeout x0.7; yield to emergency vehicle x0.7; min speed
x(1 - 0.3 (1 - pct/100)) per checkpoint; outside route lanes x(1 - pct/100) once for the route.
Route deviation, a blocked agent and the route timeout end the route (they cost route completion,
not a factor); when they do is datagen.rules and datagen.monitor.

Each route also gets Bench2Drive's scores, from Bench2Drive's own run of the route (the drive cut where
its 60 s blocked test ends it): its driving score is the same product without the min-speed factor
(Bench2Drive drops it), its success excuses min-speed infractions only. PDM-Lite's published DS of 97
is on that scale.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass, field

import numpy as np

from datagen.worlds.events import Event, EventKind

PENALTY = {
    "collisions_pedestrian": 0.5,
    "collisions_vehicle": 0.6,
    "collisions_layout": 0.65,
    "red_light": 0.7,
    "stop_infraction": 0.8,
    "scenario_timeout": 0.7,
    "yield_emergency_vehicle_infraction": 0.7,
}
EVENT_INFRACTION = {
    EventKind.COLLISION_WALKER: "collisions_pedestrian",
    EventKind.COLLISION_VEHICLE: "collisions_vehicle",
    EventKind.COLLISION_LAYOUT: "collisions_layout",
    EventKind.RED_LIGHT: "red_light",
    EventKind.STOP_SIGN: "stop_infraction",
}
COLLISIONS = ("collisions_pedestrian", "collisions_vehicle", "collisions_layout")
# Infractions that do not stop a route counting as usable training data (buckets.index.route_usable).
MINOR = ("min_speed_infraction", "outside_route_lanes")
# Infractions that do not stop a route counting as a success: Bench2Drive's ability_benchmark.py
# excuses min-speed infractions only.
EXCUSED_B2D = ("min_speed_infraction",)


@dataclass
class Infraction:
    type: str
    time: float
    x: float
    y: float
    detail: str = ""
    value: float = 0.0  # the percentage for min speed and outside route lanes

    @property
    def factor(self) -> float:
        if self.type == "min_speed_infraction":
            return 1.0 - 0.3 * (1.0 - self.value / 100.0)
        if self.type == "outside_route_lanes":
            return 1.0 - self.value / 100.0
        return PENALTY[self.type]


@dataclass
class RunResult:
    """How one run of a route ended: what the scores of one scale are worked out from."""

    status: str
    completion: float  # percent
    infractions: list[Infraction]
    duration_s: float
    driven_m: float


@dataclass
class RouteScore:
    route_id: str
    scenarios: list[str]
    # Completed, or Failed - Route deviation | Agent got blocked | Route timeout (| Agent collided:
    # the strict rules only)
    status: str
    route_completion: float  # percent
    infraction_penalty: float
    driving_score: float
    driving_score_b2d: float  # Bench2Drive's: without the min-speed factor
    length_m: float
    driven_m: float
    duration_s: float
    infractions: list[Infraction] = field(default_factory=list)
    comfort: float = 1.0  # Bench2Drive: share of 2 s chunks within nuPlan's comfort bounds
    # Bench2Drive: the ego's mean speed over the background traffic's, percent, averaged over its 20
    # min-speed checkpoints (values over 1000 % dropped; None where none is left)
    efficiency: float | None = None
    # Bench2Drive's own run (None: the same as the run above, as in results written before these)
    status_b2d: str | None = None
    route_completion_b2d: float | None = None
    infractions_b2d: list[Infraction] | None = None
    scoring: str = "lb2"  # the rules the run above was scored by (datagen.rules)

    @property
    def success(self) -> bool:
        """Bench2Drive: its run completed with no infraction but min-speed ones."""
        status = self.status if self.status_b2d is None else self.status_b2d
        infractions = self.infractions if self.infractions_b2d is None else self.infractions_b2d
        return status == "Completed" and all(i.type in EXCUSED_B2D for i in infractions)

    def counts(self) -> Counter:
        return Counter(i.type for i in self.infractions)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["success"] = self.success
        return d


def infractions_from_events(events: list[Event]) -> list[Infraction]:
    return [
        Infraction(EVENT_INFRACTION[e.kind], e.time, e.x, e.y, f"{e.other} {e.detail}".strip())
        for e in events
    ]


def score_route(
    route_id: str,
    scenarios: list[str],
    status: str,
    completion: float,
    infractions: list[Infraction],
    length_m: float,
    driven_m: float,
    duration_s: float,
    comfort: float = 1.0,
    efficiency: float | None = None,
    b2d: RunResult | None = None,
    scoring: str = "lb2",
) -> RouteScore:
    """A route's scores from its run; `b2d` is Bench2Drive's run where it ended otherwise."""
    penalty = float(np.prod([i.factor for i in infractions]))
    completion = float(np.clip(completion, 0.0, 100.0))
    b2d = b2d or RunResult(status, completion, infractions, duration_s, driven_m)
    b2d_completion = float(np.clip(b2d.completion, 0.0, 100.0))
    b2d_penalty = float(np.prod([i.factor for i in b2d.infractions if i.type != "min_speed_infraction"]))
    return RouteScore(
        route_id,
        scenarios,
        status,
        completion,
        penalty,
        max(completion * penalty, 0.0),
        max(b2d_completion * b2d_penalty, 0.0),
        length_m,
        driven_m,
        duration_s,
        infractions,
        comfort,
        efficiency,
        b2d.status,
        b2d_completion,
        b2d.infractions,
        scoring,
    )


def summarise(scores: list[RouteScore]) -> dict:
    """Means over routes, success and collision-free rates, comfort, infractions per km driven,
    and the same means per scenario type."""
    if not scores:
        return {"routes": 0}
    km = max(sum(s.driven_m for s in scores) / 1000.0, 1e-9)
    counts = _counts(scores)
    by_type: dict[str, list[RouteScore]] = {}
    for s in scores:
        for t in set(s.scenarios) or {"(none)"}:
            by_type.setdefault(t, []).append(s)
    return {
        **table_row(scores),
        "collision_free": 100.0
        * float(np.mean([not any(i.type in COLLISIONS for i in s.infractions) for s in scores])),
        "km_driven": km,
        "infractions": dict(sorted(counts.items())),
        "infractions_per_km": {k: v / km for k, v in sorted(counts.items())},
        "statuses": dict(Counter(s.status for s in scores)),
        # routes an agent never got going on: a model that learned to stay where it stands
        "blocked_at_start": sum(
            s.status == "Failed - Agent got blocked" and s.route_completion < 1.0 for s in scores
        ),
        "per_scenario": {t: table_row(group) for t, group in sorted(by_type.items())},
    }


def table_row(scores: list[RouteScore]) -> dict:
    """The columns of the per-scenario table."""
    counts = _counts(scores)
    ended = ("Failed - Route timeout", "Failed - Agent got blocked")
    return {
        "routes": len(scores),
        "driving_score": float(np.mean([s.driving_score for s in scores])),
        "driving_score_b2d": float(np.mean([s.driving_score_b2d for s in scores])),
        "route_completion": float(np.mean([s.route_completion for s in scores])),
        "route_completion_b2d": float(
            np.mean(
                [
                    s.route_completion if s.route_completion_b2d is None else s.route_completion_b2d
                    for s in scores
                ]
            )
        ),
        "infraction_penalty": float(np.mean([s.infraction_penalty for s in scores])),
        "collisions": sum(counts[c] for c in COLLISIONS),
        "red_lights": counts["red_light"],
        "stop_signs": counts["stop_infraction"],
        "timeouts": sum(s.status in ended for s in scores) + counts["scenario_timeout"],
        "success_rate": 100.0 * float(np.mean([s.success for s in scores])),
        "comfort": 100.0 * float(np.mean([s.comfort for s in scores])),
        "efficiency": _mean_or_none([s.efficiency for s in scores]),
    }


def _counts(scores: list[RouteScore]) -> Counter:
    counts: Counter = Counter()
    for s in scores:
        counts.update(s.counts())
    return counts


def _mean_or_none(values: list[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return float(np.mean(known)) if known else None
