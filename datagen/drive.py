"""Driving one route closed-loop with any agent, and watching it the way the leaderboard does.

An agent is anything with `reset(episode)` and `act(view) -> Control`: the expert, the naive
baseline, a learned model. `drive_route` runs the episode to its end (completed, collided, deviated,
blocked or timed out) and returns the route's score; the collector (issue 6) and `drivebuckets eval`
both drive through it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from datagen.episode import Episode
from datagen.routes.file import RouteFile
from datagen.scoring import Infraction, RouteScore, infractions_from_events, score_route
from datagen.worlds.events import EventKind
from datagen.worlds.traffic import BACKGROUND_PREFIX
from expert.world import ActorKind, Control, WorldView

DEVIATION_M = 15.0  # farther than this from the route for a second ends it (route deviation)
BLOCKED_S = 180.0  # not moving for this long ends it (agent blocked; the leaderboard's ActorBlockedTest)
SCENARIO_TIMEOUT_S = 120.0  # longer than this to get through a scenario's stretch: scenario timeout
CHECKPOINTS = 4  # min-speed checkpoints per route
# The traffic min speed compares against: CARLA's BackgroundActivity keeps its road traffic within
# (3 + 1) x 11 m of the ego, the radius growing 1.8 m per m/s of the ego's speed, and spawns nothing
# farther, so the leaderboard's "all background vehicles" are the ones around the ego.
SURROUNDING_M = 44.0
SURROUNDING_M_PER_MPS = 1.8
ALLOWED_OUT = 0.5  # metres a wheel may be over the route lanes' edge (the kerb) without counting
COMFORT = {
    "lon_accel": (-4.05, 2.40),
    "lat_accel": 4.89,
    "jerk": 8.37,
    "lon_jerk": 4.13,
    "yaw_accel": 1.93,
    "yaw_rate": 0.95,
}


_COLLISIONS = (EventKind.COLLISION_VEHICLE, EventKind.COLLISION_WALKER, EventKind.COLLISION_LAYOUT)


class Agent(Protocol):
    def reset(self, episode: Episode) -> None: ...

    def act(self, view: WorldView) -> Control: ...


@dataclass
class Tick:
    """What one tick hands to an observer (the shard writer records these): the view the agent
    acted on, the control it chose from that view, and the episode before the step that control
    drives. So an image rendered from `view` and the agent's plan belong to the same instant (a
    recorded path is not one tick older than its image)."""

    view: WorldView
    control: Control
    episode: Episode


class RouteMonitor:
    """The leaderboard's route-level tests: completion, deviation, blocking, min speed, outside
    lanes, emergency-vehicle blocking, scenario timeouts, and Bench2Drive's comfort."""

    def __init__(self, episode: Episode) -> None:
        self.ep = episode
        route, roadmap = episode.route, episode.map
        self.bands = _lane_bands(route, roadmap)
        self.time_limit = 60.0 + route.length / 1.5  # as slow as 1.5 m/s on average, plus a minute
        self.driven = 0.0
        self.outside = 0.0
        self.last_xy: np.ndarray | None = None
        self.still_since = 0.0
        self.far_since: float | None = None
        self.status = ""
        self.best_s = 0.0
        self.checkpoint_speeds: list[list[tuple[float, float]]] = [[] for _ in range(CHECKPOINTS)]
        self.emergency: tuple[np.ndarray, float, np.ndarray] | None = None  # its position, heading; the ego's
        self.scenario_stretch = [
            (sc.trigger_s - 20.0, sc.trigger_s + 40.0, sc.type) for sc in episode.file.scenarios
        ]
        self.stretch_time = [0.0] * len(self.scenario_stretch)
        self.extra: list[Infraction] = []
        self.kinematics: list[tuple[float, float, float, float]] = []  # speed, accel, yaw rate, time

    def observe(self, view: WorldView) -> None:
        ego, dt, s = view.ego, view.dt, self.ep.ego_s
        xy = np.array([ego.x, ego.y])
        step = 0.0 if self.last_xy is None else float(np.hypot(*(xy - self.last_xy)))
        self.last_xy = xy
        self.driven += step
        self.best_s = max(self.best_s, s)
        self.kinematics.append((ego.speed, ego.accel, ego.yaw_rate, view.time))
        lo, hi = self.bands(s)
        if lo is not None and not lo - ALLOWED_OUT <= self.ep.lateral <= hi + ALLOWED_OUT:
            self.outside += step
        # Blocked, deviated, out of time.
        if ego.speed > 0.1:
            self.still_since = view.time
        if abs(self.ep.lateral) > DEVIATION_M:
            self.far_since = view.time if self.far_since is None else self.far_since
        else:
            self.far_since = None
        if self.far_since is not None and view.time - self.far_since > 1.0:
            self.status = "Failed - Route deviation"
        elif view.time - self.still_since > BLOCKED_S:
            self.status = "Failed - Agent got blocked"
        elif view.time > self.time_limit:
            self.status = "Failed - Route timeout"
        # Min speed (as the leaderboard): the ego's speed against the mean speed of the background
        # traffic around it, averaged per quarter of the route.
        k = min(int(s / max(self.ep.route.length, 1e-6) * CHECKPOINTS), CHECKPOINTS - 1)
        traffic = surrounding_traffic_speed(view)
        if traffic is not None:
            self.checkpoint_speeds[k].append((ego.speed, traffic))
        # The emergency vehicle: remembered, to check at the end that the ego let it pass.
        if ActorKind.EMERGENCY in view.vehicles.kinds:  # rare: scan only when there is one
            i = view.vehicles.kinds.index(ActorKind.EMERGENCY)
            self.emergency = (view.vehicles.xy[i].copy(), float(view.vehicles.yaw[i]), xy.copy())
        for j, (a, b, name) in enumerate(self.scenario_stretch):
            if a <= s <= b:
                self.stretch_time[j] += dt
                if (
                    self.stretch_time[j] > SCENARIO_TIMEOUT_S
                    and self.stretch_time[j] - dt <= SCENARIO_TIMEOUT_S
                ):
                    self.extra.append(Infraction("scenario_timeout", view.time, ego.x, ego.y, name))

    def finish(self, events, view: WorldView) -> RouteScore:
        route = self.ep.route
        infractions = infractions_from_events(events) + self.extra
        if self.emergency is not None:
            ev_xy, ev_yaw, ego_xy = self.emergency
            if (ego_xy - ev_xy) @ (math.cos(ev_yaw), math.sin(ev_yaw)) > 0:  # still ahead of it: not yielded
                infractions.append(Infraction("yield_emergency_vehicle_infraction", view.time, *ego_xy))
        reached = int(self.best_s / max(route.length, 1e-6) * CHECKPOINTS + 0.05)  # checkpoints passed
        ratios = []  # the ego's mean speed over the traffic's, percent, per checkpoint with moving traffic
        for k, samples in enumerate(self.checkpoint_speeds[: max(reached, 1)]):
            if not samples:
                continue
            ego_mean, traffic_mean = np.mean(samples, axis=0)
            if traffic_mean <= 1.0:
                continue
            ratios.append(100.0 * ego_mean / traffic_mean)
            if ratios[-1] < 100.0:
                infractions.append(
                    Infraction(
                        "min_speed_infraction",
                        view.time,
                        view.ego.x,
                        view.ego.y,
                        f"checkpoint {k}",
                        ratios[-1],
                    )
                )
        if self.driven > 0 and self.outside > 0:
            infractions.append(
                Infraction(
                    "outside_route_lanes",
                    view.time,
                    view.ego.x,
                    view.ego.y,
                    "",
                    100.0 * min(self.outside / self.driven, 1.0),
                )
            )
        status = self.status or ("Completed" if self.ep.finished else "Failed - Route timeout")
        completion = 100.0 if status == "Completed" else 100.0 * self.best_s / max(route.length, 1e-6)
        return score_route(
            self.ep.file.id,
            self.ep.file.scenario_types,
            status,
            completion,
            infractions,
            route.length,
            self.driven,
            view.time,
            self._comfort(view.dt),
            float(np.mean(ratios)) if ratios else None,
        )

    def _comfort(self, dt: float) -> float:
        """Share of 2 s windows whose smoothed kinematics stay within nuPlan's comfort bounds."""
        if len(self.kinematics) < 10:
            return 1.0
        k = np.array(self.kinematics)
        kernel = np.ones(5) / 5
        speed, accel, yaw_rate = (np.convolve(k[:, i], kernel, mode="same") for i in range(3))
        jerk = np.gradient(accel, dt)
        yaw_accel = np.gradient(yaw_rate, dt)
        lat = speed * yaw_rate
        ok = (
            (accel >= COMFORT["lon_accel"][0])
            & (accel <= COMFORT["lon_accel"][1])
            & (np.abs(lat) <= COMFORT["lat_accel"])
            & (np.abs(jerk) <= COMFORT["jerk"])
            & (np.abs(jerk) <= COMFORT["lon_jerk"] * 2)
            & (np.abs(yaw_accel) <= COMFORT["yaw_accel"])
            & (np.abs(yaw_rate) <= COMFORT["yaw_rate"])
        )
        window = int(round(2.0 / dt))
        windows = [ok[i : i + window].all() for i in range(0, len(ok) - window + 1, window)]
        return float(np.mean(windows)) if windows else 1.0


def surrounding_traffic_speed(view: WorldView) -> float | None:
    """Mean speed of the background vehicles within the leaderboard's traffic radius of the ego
    (None when there is none): what the min-speed test compares the ego with."""
    ego, vehicles = view.ego, view.vehicles
    radius = SURROUNDING_M + SURROUNDING_M_PER_MPS * ego.speed
    near = (np.hypot(vehicles.xy[:, 0] - ego.x, vehicles.xy[:, 1] - ego.y) <= radius).nonzero()[0]
    background = [i for i in near.tolist() if vehicles.ids[i].startswith(BACKGROUND_PREFIX)]
    return float(vehicles.speed[background].mean()) if background else None


def drive_route(
    route_file: RouteFile,
    agent: Agent,
    map_cache: str | Path,
    source: str | None = None,
    observer: Callable[[Tick], None] | None = None,
    stop_at_collision: bool = True,
) -> RouteScore:
    """Drive one route with `agent` to its end; `observer` sees every tick (for recording)."""
    episode = Episode(route_file, map_cache, source=source)
    view = episode.reset()
    agent.reset(episode)
    monitor = RouteMonitor(episode)
    while True:
        control = agent.act(view)
        if observer is not None:
            observer(Tick(view, control, episode))
        view = episode.step(control)
        monitor.observe(view)
        collided = any(e.kind in _COLLISIONS for e in episode.world.events)
        if episode.finished or monitor.status or (stop_at_collision and collided):
            if collided and not episode.finished and not monitor.status:
                monitor.status = "Failed - Agent collided"
            break
    return monitor.finish(episode.world.events, view)


def _lane_bands(route, roadmap):
    """For a route position, the lateral band (right, left edges, metres from the route centre line)
    covered by the route's lane and its same-direction neighbours; (None, None) inside junctions,
    where the leaderboard does not judge lanes either."""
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
