"""The leaderboard's route-level tests on one drive, and where the drive ends, by datagen.rules:

- RouteCompletionTest: the farthest point reached along the route.
- OutsideRouteLanesTest: route progress made with the ego's centre off the driving lanes (beyond the
  0.5 m allowance), or in a lane of the other direction outside junctions while no TwoWays scenario
  has that part switched off; a share of the progress so far.
- InRouteTest: 30 m from the route at once, or 30 % of the route progressed 15-30 m off, ends it.
- ActorBlockedTest: standing (< 0.1 m/s) 180 s ends it; paused while a scenario timeout runs.
- RouteTimeoutBehavior: 300 s plus each metre progressed at 10 % of the lane's speed limit.
- MinimumSpeedRouteTest: the ego's mean speed over the mean of every background vehicle's, per
  quarter of the route; the last, unfinished quarter only past 95 % of the route.
- ScenarioTimeout: 240 s inside a scenario that has one; then its actors go, so the route can finish.
- YieldToEmergencyVehicleTest: still ahead of the emergency vehicle at the end.

Bench2Drive's run is this drive cut where its 60 s blocked test would have ended it (see
datagen.rules); the monitor takes that cut as it passes, with 20 min-speed checkpoints for efficiency.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from datagen.bench2drive import MotionLog, comfort, efficiency
from datagen.rules import RULES, SCENARIO_FROM_M, SCENARIO_TO_M, ScoringRules, scenario_switches
from datagen.scoring import Infraction, RouteScore, RunResult, infractions_from_events, score_route
from datagen.worlds.events import COLLISIONS, Event, drivable_area
from datagen.worlds.traffic import BACKGROUND_PREFIX
from expert.world import ActorKind, WorldView


class Checkpoints:
    """MinimumSpeedRouteTest with `n` checkpoints: a checkpoint closes when the progress since the
    last one exceeds a 1/n of the route; its value is 100 x the ego's mean speed over the traffic's
    mean, or 100 where the traffic's mean was 0 (or there was none)."""

    def __init__(self, length: float, n: int) -> None:
        self.length, self.size = length, length / n
        self.start = 0.0
        self.ego = self.traffic = 0.0
        self.points = 0
        self.values: list[float] = []

    def observe(self, progress: float, ego_speed: float, traffic: float | None) -> None:
        if progress - self.start > self.size:
            self.values.append(self._value())
            self.start, self.ego, self.traffic, self.points = progress, 0.0, 0.0, 0
        if traffic is not None:
            self.ego += ego_speed
            self.traffic += traffic
            self.points += 1

    def _value(self) -> float:
        if self.points > 0 and self.traffic:
            return round(self.ego / self.traffic * 100.0, 2)
        return 100.0

    def final(self, progress: float, last: float) -> list[float]:
        """The values as the test ends now: the running checkpoint too once past `last` of the route."""
        return self.values + ([self._value()] if progress / max(self.length, 1e-6) > last else [])


@dataclass
class ScenarioWindow:
    """Where one scenario runs along the route and what it switches while it does."""

    name: str
    start_s: float
    end_s: float
    has_timeout: bool
    two_ways: bool
    prefix: str | None  # its actors' id prefix, to remove them when it times out
    started: float | None = None
    over: bool = False

    @property
    def running(self) -> bool:
        return self.started is not None and not self.over


@dataclass
class _Cut:
    """Bench2Drive's run, taken where it ended."""

    run: RunResult
    comfort: float
    efficiency: float | None


@dataclass
class RouteMonitor:
    """Watches one drive (`observe` each tick with the world's new events) and scores it (`finish`)."""

    ep: object  # an Episode: route, map, file, ego_s, lateral, finished, scenarios, world
    rules: ScoringRules = RULES["lb2"]
    status: str = ""
    best_s: float = 0.0
    driven: float = 0.0
    outside_m: float = 0.0
    far_m: float = 0.0
    timeout_s: float = 0.0
    still_since: float = 0.0
    blocked_active: bool = True
    extra: list[Infraction] = field(default_factory=list)
    motion: MotionLog = field(default_factory=MotionLog)
    b2d: _Cut | None = None

    def __post_init__(self) -> None:
        route = self.ep.route
        self.drivable = drivable_area(self.ep.map)
        self.bands = _lane_bands(route, self.ep.map)
        self.timeout_s = self.rules.timeout_min_s
        self.speeds = Checkpoints(route.length, self.rules.min_speed_checkpoints)
        self.speeds_b2d = Checkpoints(route.length, self.rules.min_speed_checkpoints_b2d)
        self.windows = _scenario_windows(self.ep)
        self.last_xy: tuple[float, float] | None = None
        self.emergency: tuple[np.ndarray, float, np.ndarray] | None = None
        self._background: tuple[tuple[str, ...] | None, np.ndarray] = (None, np.zeros(0, bool))
        self._every = 1

    def observe(self, view: WorldView, events: list[Event] = ()) -> None:
        ego, s = view.ego, self.ep.ego_s
        if self.last_xy is not None:
            self.driven += math.dist(self.last_xy, (ego.x, ego.y))
        self.last_xy = (ego.x, ego.y)
        progress = max(0.0, s - self.best_s)
        self.best_s = max(self.best_s, s)
        self._every = max(1, round(0.1 / view.dt))
        if view.step % self._every == 0:
            self.motion.add(
                ego.speed * math.cos(ego.yaw), ego.speed * math.sin(ego.yaw), ego.yaw, ego.yaw_rate
            )
        self._scenarios(view, s)
        if self._outside(ego):
            self.outside_m += progress
        lateral = abs(self.ep.lateral)
        if self.rules.deviation_safe_m <= lateral:
            self.far_m += progress
        if progress > 0:
            lane = self.ep.map.lanes[self.ep.route.lane_at(s)]
            self.timeout_s += progress / max(self.rules.timeout_speed_share * lane.speed_limit, 1e-3)
        traffic = self._traffic_speed(view)
        self.speeds.observe(self.best_s, ego.speed, traffic)
        self.speeds_b2d.observe(self.best_s, ego.speed, traffic)
        if ActorKind.EMERGENCY in view.vehicles.kinds:  # rare: scan only when there is one
            i = view.vehicles.kinds.index(ActorKind.EMERGENCY)
            self.emergency = (
                view.vehicles.xy[i].copy(),
                float(view.vehicles.yaw[i]),
                np.array([ego.x, ego.y]),
            )
        self._endings(view, lateral, events)

    def _endings(self, view: WorldView, lateral: float, events) -> None:
        """The tests that end the route (and Bench2Drive's shorter blocked test, which cuts its run)."""
        r = self.rules
        if view.ego.speed >= r.blocked_speed or not self.blocked_active:
            self.still_since = view.time
        still = view.time - self.still_since
        if self.b2d is None and still > r.blocked_s_b2d and not self.status:
            self.b2d = self._cut(view, "Failed - Agent got blocked")
        if self.status:
            return
        if lateral >= r.deviation_m or self.far_m > r.deviation_share * self.ep.route.length:
            self.status = "Failed - Route deviation"
        elif still > r.blocked_s:
            self.status = "Failed - Agent got blocked"
        elif view.time > self.timeout_s:
            self.status = "Failed - Route timeout"
        elif r.stop_at_collision and any(e.kind in COLLISIONS for e in events):
            self.status = "Failed - Agent collided"

    def _scenarios(self, view: WorldView, s: float) -> None:
        """Start, end and time out the scenario windows; the blocked test pauses while a timeout runs."""
        for w in self.windows:
            if w.started is None and s >= w.start_s:
                w.started = view.time
            elif w.running and s > w.end_s:
                w.over = True
            elif w.running and w.has_timeout and view.time - w.started > self.rules.scenario_timeout_s:
                w.over = True
                self.extra.append(Infraction("scenario_timeout", view.time, view.ego.x, view.ego.y, w.name))
                self._remove(w)
        active = not any(w.running and w.has_timeout for w in self.windows)
        if active != self.blocked_active:  # AC_SwitchActorBlockedTest: the clock restarts either way
            self.blocked_active, self.still_since = active, view.time

    def _remove(self, w: ScenarioWindow) -> None:
        remove = getattr(self.ep.world, "remove_scenario", None)
        if w.prefix is None or remove is None:
            return
        remove(w.prefix)
        self.ep.scenarios[:] = [sc for sc in self.ep.scenarios if sc.prefix != w.prefix]

    def _outside(self, ego) -> bool:
        """OutsideRouteLanesTest for the ego's centre now."""
        if not self.drivable.covers_point(ego.x, ego.y, near=True):
            return True
        if any(w.running and w.two_ways for w in self.windows):
            return False
        _right, left = self.bands(self.ep.ego_s)
        return left is not None and self.ep.lateral > left  # over the centre line: the other direction

    def _traffic_speed(self, view: WorldView) -> float | None:
        """Mean speed of every background vehicle now (None when there is none)."""
        vehicles = view.vehicles
        if self._background[0] is not vehicles.ids:
            mask = np.fromiter(
                (i.startswith(BACKGROUND_PREFIX) for i in vehicles.ids), bool, len(vehicles.ids)
            )
            self._background = (vehicles.ids, mask)
        mask = self._background[1]
        return float(vehicles.speed[mask].mean()) if mask.any() else None

    def _run(self, view: WorldView, status: str, events, checkpoints: Checkpoints) -> RunResult:
        """The run as it stands now, with the tests that are worked out at its end."""
        ego = view.ego
        infractions = infractions_from_events([e for e in events if e.time <= view.time]) + list(self.extra)
        if self.emergency is not None:
            ev_xy, ev_yaw, ego_xy = self.emergency
            if (ego_xy - ev_xy) @ (math.cos(ev_yaw), math.sin(ev_yaw)) > 0:  # still ahead of it
                infractions.append(Infraction("yield_emergency_vehicle_infraction", view.time, *ego_xy))
        for k, value in enumerate(checkpoints.final(self.best_s, self.rules.min_speed_last)):
            if value < 100.0:
                infractions.append(
                    Infraction("min_speed_infraction", view.time, ego.x, ego.y, f"checkpoint {k}", value)
                )
        if self.outside_m > 0:
            share = 100.0 * min(self.outside_m / max(self.best_s, 1e-6), 1.0)
            infractions.append(Infraction("outside_route_lanes", view.time, ego.x, ego.y, "", share))
        status = status or ("Completed" if self.ep.finished else "Failed - Route timeout")
        length = max(self.ep.route.length, 1e-6)
        completion = 100.0 if status == "Completed" else 100.0 * self.best_s / length
        return RunResult(status, completion, infractions, view.time, self.driven)

    def _cut(self, view: WorldView, status: str) -> _Cut:
        run = self._run(view, status, self.ep.world.events, self.speeds_b2d)
        return _Cut(
            run,
            comfort(self.motion),
            efficiency(self.speeds_b2d.final(self.best_s, self.rules.min_speed_last)),
        )

    def finish(self, events: list[Event], view: WorldView) -> RouteScore:
        lb2 = self._run(view, self.status, events, self.speeds)
        b2d = self.b2d or self._cut(view, self.status)
        return score_route(
            self.ep.file.id,
            self.ep.file.scenario_types,
            lb2.status,
            lb2.completion,
            lb2.infractions,
            self.ep.route.length,
            lb2.driven_m,
            lb2.duration_s,
            b2d.comfort,
            b2d.efficiency,
            b2d=b2d.run,
            scoring=self.rules.name,
        )


def _scenario_windows(ep) -> list[ScenarioWindow]:
    live = {sc.spec.trigger_s: sc for sc in getattr(ep, "scenarios", [])}
    out = []
    for spec in ep.file.scenarios:
        sc = live.get(spec.trigger_s)
        timeout, two_ways = scenario_switches(spec.type, bool(getattr(sc, "two_way", False)))
        out.append(
            ScenarioWindow(
                spec.type,
                spec.trigger_s - SCENARIO_FROM_M,
                spec.trigger_s + SCENARIO_TO_M,
                timeout,
                two_ways,
                sc.prefix if sc is not None else None,
            )
        )
    return out


def _lane_bands(route, roadmap):
    """For a route position, the lateral band (right, left edges, metres from the route centre line)
    covered by the route's lane and its same-direction neighbours; (None, None) inside junctions,
    where the leaderboard does not judge directions."""
    cache: dict[str, tuple[float, float]] = {}

    def band(s: float):
        lane = roadmap.lanes[route.lane_at(s)]
        if lane.junction is not None:
            return None, None
        if lane.id not in cache:
            left, right = lane.width / 2, -lane.width / 2
            nxt = lane.left
            while nxt is not None:
                left += roadmap.lanes[nxt].width
                nxt = roadmap.lanes[nxt].left
            nxt = lane.right
            while nxt is not None:
                right -= roadmap.lanes[nxt].width
                nxt = roadmap.lanes[nxt].right
            cache[lane.id] = (right, left)
        return cache[lane.id]

    return band
