"""The expert: a privileged, rule-based driver in the manner of PDM-Lite.

Each tick it (1) finds itself on the route, (2) tracks the other road users, (3) lets the swerve
planner decide whether the path must be shifted (around an obstacle, aside for an emergency
vehicle), (4) sets a desired speed from the limit, junctions and curves, (5) collects candidates
(the car ahead, forecast hazards, lights, stop signs, right of way, an obstacle to wait behind)
and lets the arbiter turn each into an IDM leader and pick the lowest speed, and (6) hands the path
and that speed to the shared controllers. The plan it returns is what the labels, buckets and
commentary are made of.
"""

from __future__ import annotations

import math

import numpy as np

from expert import commentary
from expert.arbiter import Candidate, Decision, arbitrate
from expert.config import ExpertConfig
from expert.controllers import RouteFollower
from expert.forecast import Tracker, Tracks
from expert.geometry import world_to_frame, wrap_angle
from expert.hazards import HazardForecaster
from expert.junctions import JunctionRules
from expert.path import DensePath
from expert.plan import Hazards, LeadingType, Plan, Source
from expert.route import Command, Route, route_crossings
from expert.swerve import SwervePlanner
from expert.timebase import SIM_DT
from expert.world import Control, RoadMap, WorldView

PATH_STEP = 0.5  # metres between the path points handed to the controllers and looked at for curves
UPCOMING = 30.0  # `next_command`: the next command within this many metres


class Expert:
    """Drives one route. `step(view)` once per tick returns (controls, plan)."""

    def __init__(
        self, route: Route, roadmap: RoadMap, config: ExpertConfig | None = None, dt: float = SIM_DT
    ):
        self.route, self.map, self.dt = route, roadmap, dt
        self.cfg = cfg = config or ExpertConfig()
        self.path = DensePath(route, roadmap, cfg.speed)
        self.junctions = JunctionRules(route, roadmap, cfg.junctions, self.path)
        crossings = [(cs, roadmap.lanes[lane]) for cs, lane in route_crossings(route, roadmap)]
        self.hazards = HazardForecaster(route, roadmap, self.path, crossings, cfg.hazards)
        self.swerves = SwervePlanner(route, roadmap, self.path, cfg.swerve)
        self.follower = RouteFollower(dt)
        seen = cfg.perception
        self.rng = np.random.default_rng(seen.seed)
        noise = max(seen.observation_noise, seen.min_position_noise)
        self.vehicle_tracker = Tracker(
            dt, seen.vehicle_accel_noise, noise, max(seen.yaw_noise, seen.min_vehicle_yaw_noise)
        )
        self.walker_tracker = Tracker(
            dt, seen.walker_accel_noise, noise, max(seen.yaw_noise, seen.min_walker_yaw_noise)
        )
        self.ego_s = 0.0
        self.waiting_since: float | None = None  # standing still since (for the gap margins)
        self.stuck = 0  # ticks standing for a forecast conflict
        self.push_on_until = -math.inf
        self._tick: tuple | None = None  # what the last drive() decided, for plan()

    # -- the tick ------------------------------------------------------------------------------

    def step(self, view: WorldView) -> tuple[Control, Plan]:
        """This tick's controls and plan (`drive` alone where the plan is not needed)."""
        control = self.drive(view)
        return control, self.plan()

    def plan(self) -> Plan | None:
        """The plan of the last `drive` (path, leading object, hazards, commentary; None before the
        first): built on demand, since a collector records one tick in four and an evaluation none."""
        return None if self._tick is None else self._plan(*self._tick)

    def drive(self, view: WorldView) -> Control:
        """This tick's controls; `plan()` then gives the plan behind them."""
        ego = view.ego
        self.ego_s, _ = self.route.project((ego.x, ego.y), hint=self.ego_s)
        s = self.ego_s
        vehicles, walkers = self._track(view)
        self._update_swerve(view, vehicles)
        desired, limit_reason = self._desired_speed(ego.speed)
        lead = self._leading_vehicle(view, vehicles)
        candidates = ([] if lead is None else [lead]) + self._proposals(view, vehicles, walkers, lead)
        decision = arbitrate(candidates, ego.speed, desired)
        self._unblock(view, decision)
        if ego.speed < self.cfg.standing_speed:
            self.waiting_since = view.time if self.waiting_since is None else self.waiting_since
        else:
            self.waiting_since = None
        ahead = self.path_at(
            np.arange(s, min(s + self.cfg.control_path, self.route.length) + 1e-9, PATH_STEP)
        )
        control = self.follower.control(ego, ahead, decision.target)
        self._tick = (view, desired, candidates, decision, limit_reason)
        return control

    def path_at(self, s: np.ndarray, swerved: bool = True) -> np.ndarray:
        """World points of the (swerved) path at route arc lengths s."""
        return self.path.at(s, self.swerves.current if swerved else None)

    def _update_swerve(self, view: WorldView, vehicles: Tracks) -> None:
        self.swerves.update(view, self.ego_s, vehicles)

    def _proposals(
        self, view: WorldView, vehicles: Tracks, walkers: Tracks, lead: Candidate | None
    ) -> list[Candidate]:
        """Every rule's candidates but the car ahead's, in the order ties are settled. While pushing
        on (see `_unblock`), forecast conflicts with vehicles and right of way are set aside."""
        s, swerve, waited = self.ego_s, self.swerves.current, self._waited(view)
        pushing_on = view.time < self.push_on_until
        out = []
        if not pushing_on:
            out += self.hazards.vehicle_hazards(view, s, swerve, vehicles, "" if lead is None else lead.id)
        out += self.hazards.merge_hazards(view, s, vehicles)  # pushing into a closing car is no way out
        out += self.hazards.walker_hazards(view, s, swerve, walkers, waited)
        out += self.junctions.signals(view, s)
        out += self.junctions.stop_signs(view, s, vehicles, waited)
        if not pushing_on:
            out += self.junctions.yield_to(view, s, vehicles, waited)
        wait = self.swerves.wait_candidate(s, view.ego.length / 2)
        return out if wait is None else [*out, wait]

    def _unblock(self, view: WorldView, decision: Decision) -> None:
        """Push on after standing too long for a conflict that never clears: a car with right of way
        that keeps coming (traffic that yields to no one locks the junction for good), or a forecast
        conflict whose car stands (waiting for us). Never into a moving car without right of way
        (bicycles through their red: they are not waiting for us), nor against a car coming head-on
        while out in the oncoming lane: pushing on there is the collision the wait avoids."""
        cfg, c = self.cfg, decision.chosen
        sw = self.swerves.obstacle
        passing = sw is not None and sw.committed and self.ego_s > sw.a0
        conflict = c is not None and c.type is LeadingType.VEHICLE and c.source is not Source.AHEAD
        if conflict and c.source is Source.FORECAST and c.id in view.vehicles.ids:
            conflict = view.vehicles.speed[view.vehicles.index(c.id)] < cfg.stuck_on_speed
        head_on = passing and conflict and cfg.relation.oncoming(abs(c.relative_yaw))
        standing = view.ego.speed < cfg.standing_speed and decision.target < cfg.standing_speed
        self.stuck = self.stuck + 1 if (standing and conflict and not head_on) else 0
        if self.stuck > cfg.stuck_ticks:
            self.push_on_until = view.time + cfg.push_on
            self.stuck = 0

    def _waited(self, view: WorldView) -> float:
        """Seconds the ego has been standing still (0 while it moves)."""
        return view.time - self.waiting_since if self.waiting_since is not None else 0.0

    def _track(self, view: WorldView) -> list[Tracks]:
        """This tick's tracks of the vehicles and the walkers (from noisy observations where set)."""
        cfg = self.cfg.perception
        out = []
        for actors, tracker in ((view.vehicles, self.vehicle_tracker), (view.walkers, self.walker_tracker)):
            xy, yaw = actors.xy, actors.yaw
            if cfg.observation_noise > 0 and len(actors):
                xy = xy + self.rng.normal(0.0, cfg.observation_noise, xy.shape)
            if cfg.yaw_noise > 0 and len(actors):
                yaw = yaw + self.rng.normal(0.0, cfg.yaw_noise, yaw.shape)
            out.append(tracker.update(actors, xy, yaw))
        return out

    # -- desired speed and the car ahead -------------------------------------------------------

    def _desired_speed(self, speed: float) -> tuple[float, str]:
        """The speed to drive at with nobody about, and why it is below the limit's."""
        cfg, s, path = self.cfg.speed, self.ego_s, self.path
        desired = float(path.cruise[path.index(s)])
        reason = ""
        for p in self.junctions.passages:
            if p.s_in - cfg.junction_distance < s < p.s_out and desired > cfg.junction_speed:
                desired, reason = cfg.junction_speed, "for the junction ahead"
        look = min(cfg.max_curve_lookahead, speed**2 / (2 * cfg.curve_decel) + cfg.curve_lookahead)
        j = path.index(np.arange(s, min(s + look, self.route.length), PATH_STEP))
        allowed = np.sqrt(path.v_curve[j] ** 2 + 2 * cfg.curve_decel * np.maximum(path.s[j] - s, 0.0))
        if len(allowed) and allowed.min() < desired:
            desired, reason = float(allowed.min()), "to take the curve ahead"
        desired, reason = self.swerves.limit_speed(s, desired, reason)
        return max(desired, 0.0), reason

    def _leading_vehicle(self, view: WorldView, tracks: Tracks) -> Candidate | None:
        """The nearest vehicle on the path ahead, heading along it: the one to follow (not a rider
        being passed, whose centre can stay within `lateral` of a pass that shifts within the lane)."""
        cfg, ego, s = self.cfg.leading, view.ego, self.ego_s
        idx = tracks.near(ego.x, ego.y, cfg.range + cfg.search_margin)
        if len(idx) == 0:
            return None
        arc = np.arange(0.0, min(cfg.range, self.route.length - s) + 1e-9, 1.0)
        if len(arc) < 2:
            return None
        path = self.path_at(s + arc)
        d = np.hypot(tracks.xy[idx, None, 0] - path[None, :, 0], tracks.xy[idx, None, 1] - path[None, :, 1])
        k = d.argmin(axis=1)
        close = d[np.arange(len(idx)), k] < cfg.lateral
        heading = self.path.yaw[self.path.index(s + arc[k])]
        rel = wrap_angle(view.vehicles.yaw[idx] - heading)
        ok = close & (np.abs(rel) < cfg.heading) & (arc[k] > cfg.min_arc)
        if passing := self.swerves.passing:
            ok &= np.array([view.vehicles.ids[i] not in passing for i in idx], dtype=bool)
        if not ok.any():
            return None
        j = ok.nonzero()[0][np.argmin(arc[k][ok])]
        i = idx[j]
        gap = arc[k[j]] - view.vehicles.length[i] / 2 - ego.length / 2
        speed = float(tracks.speed[i] * math.cos(rel[j]))
        return Candidate(
            LeadingType.VEHICLE,
            view.vehicles.ids[i],
            float(gap),
            max(speed, 0.0),
            float(rel[j]),
            detail=view.vehicles.kinds[i].value,
        )

    # -- the plan ------------------------------------------------------------------------------

    def _plan(
        self,
        view: WorldView,
        desired: float,
        candidates: list[Candidate],
        decision: Decision,
        limit_reason: str,
    ) -> Plan:
        cfg, ego, s = self.cfg, view.ego, self.ego_s
        target, leading = decision.target, decision.leading
        sw, obstacle, emergency = self.swerves.current, self.swerves.obstacle, self.swerves.emergency
        path = self._ego_frame_path(view, swerved=True)
        shifted = sw is not None and sw.committed
        original = self._ego_frame_path(view, swerved=False) if shifted else path.copy()
        command = self.route.command_at(s)
        upcoming = self._upcoming_command(s)
        swerve_name = obstacle.name if obstacle is not None else None
        waiting = obstacle is not None and not obstacle.committed and ego.speed < cfg.waiting_speed
        keeping_right = (kr := self.swerves.keeping_right) is not None and kr.open_ended
        kind = "" if decision.chosen is None else decision.chosen.detail
        if leading.type is LeadingType.OBSTACLE:
            kind = swerve_name or "obstacle"
        cleared = (
            view.time - self.junctions.cleared_stop_at < cfg.junctions.cleared_for and target > ego.speed
        )
        sentence = commentary.sentence(
            commentary.route_action(
                command, upcoming, swerve_name, waiting, emergency is not None, keep_right=keeping_right
            ),
            commentary.speed_action(ego.speed, target),
            commentary.reason(
                leading, kind, limit_reason if target >= desired - cfg.reason_margin else "", cleared
            ),
        )
        changed = shifted and bool(
            np.any(np.abs(sw.offset(np.array([s, s + 10.0, s + 20.0]))) > cfg.changed_route)
        )
        return Plan(
            path=path,
            path_original=original,
            changed_route=changed,
            target_speed=float(target),
            speed_limit=float(self.path.limit[self.path.index(s)]),
            leading=leading,
            hazards=self._hazards(candidates, obstacle is not None, emergency is not None),
            command=command,
            next_command=upcoming or Command.FOLLOW_LANE,
            commentary=sentence,
            route_s=float(s),
            candidates=decision.asked,
        )

    def _hazards(self, candidates: list[Candidate], obstacle: bool, emergency: bool) -> Hazards:
        """The hazard flags: the kinds of candidate this tick (vehicles by `RelationRule`)."""
        rule = self.cfg.relation
        vehicles = [c for c in candidates if c.type is LeadingType.VEHICLE]
        return Hazards(
            vehicle_leading=any(
                c.source is Source.AHEAD and c.gap <= rule.leading_distance for c in vehicles
            ),
            vehicle_oncoming=any(
                c.source is not Source.AHEAD and rule.oncoming(abs(c.relative_yaw)) for c in vehicles
            ),  # forecast, or given way to (a left turn across an oncoming stream)
            vehicle_crossing=any(
                c.source is not Source.AHEAD and rule.crossing(abs(c.relative_yaw)) for c in vehicles
            ),
            walker=any(c.type is LeadingType.WALKER for c in candidates),
            red_light=any(c.type is LeadingType.RED_LIGHT for c in candidates),
            stop_sign=any(c.type is LeadingType.STOP_SIGN for c in candidates),
            obstacle=obstacle,
            emergency=emergency,
        )

    def _upcoming_command(self, s: float) -> Command | None:
        """The next command other than follow-lane within UPCOMING metres (what a driver is about to do)."""
        i0 = self.route.index_at(s)
        i1 = self.route.index_at(s + UPCOMING)
        for c in self.route.commands[i0 : i1 + 1]:
            if c is not Command.FOLLOW_LANE:
                return c
        return None

    def _ego_frame_path(self, view: WorldView, swerved: bool) -> np.ndarray:
        """20 points at 1 m along [ego position, then the path from 1 m ahead], in the ego frame."""
        ego, s = view.ego, self.ego_s
        ahead = self.path_at(np.arange(s + 1.0, min(s + 24.0, self.route.length) + 1e-9, 0.5), swerved)
        line = np.vstack([[ego.x, ego.y], ahead]) if len(ahead) else np.array([[ego.x, ego.y]] * 2)
        seg = np.hypot(*np.diff(line, axis=0).T)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        q = np.arange(20.0)
        pts = np.stack([np.interp(q, cum, line[:, 0]), np.interp(q, cum, line[:, 1])], axis=1)
        return world_to_frame(pts, ego.x, ego.y, ego.yaw)
