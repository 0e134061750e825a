"""The swerve planner: a lateral shift of the path around an obstacle blocking the ego's lane, or
aside for an emergency vehicle closing in from behind, committed to once the lane it moves into is
clear for the whole manoeuvre (PDM-Lite's obstacle scenarios and YieldToEmergencyVehicle); or to
the right within the ego's own lane while oncoming cars come partly over the centre line
(InvadingTurn), which needs no gap since the ego never leaves its lane."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from expert import commentary
from expert.arbiter import Candidate
from expert.config import SwerveConfig
from expert.forecast import Tracks
from expert.geometry import box_corners, wrap_angle
from expert.path import DensePath
from expert.plan import LeadingType
from expert.route import Route
from expert.world import ActorKind, RoadMap, WorldView


class SwerveReason(Enum):
    OBSTACLE = "obstacle"
    EMERGENCY = "emergency"
    INVADING = "invading"


@dataclass
class Swerve:
    """A lateral shift of the path: ramps up over [a0, a1], holds, ramps down over [b0, b1] (route s).
    Aside for an emergency vehicle, or for cars invading the lane, b0 and b1 are infinite until
    they have passed (`open_ended`)."""

    shift: float  # metres to the left (negative: right)
    a0: float
    a1: float
    b0: float
    b1: float
    reason: SwerveReason
    name: str = ""  # what is gone around, for the commentary
    committed: bool = False
    needs_gap: bool = False
    same_direction: bool = False  # into a lane of the same direction (else the oncoming one)
    start: float = 0.0  # route s where the obstacles begin
    kinds: set[str] = field(default_factory=set)
    riders: set[str] = field(default_factory=set)  # slow bicycles passed as part of the site
    seen: float = 0.0  # simulation time a car invading the lane was last in range

    @property
    def open_ended(self) -> bool:
        """Aside until the emergency vehicle (or the invading cars) has passed: the way back is not
        planned yet."""
        return self.b0 == math.inf

    def offset(self, s: np.ndarray) -> np.ndarray:
        up = _smoothstep((s - self.a0) / max(self.a1 - self.a0, 1e-6))
        down = 1.0 if self.open_ended else 1.0 - _smoothstep((s - self.b0) / max(self.b1 - self.b0, 1e-6))
        return self.shift * np.minimum(up, down)


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


class SwervePlanner:
    """Holds the current swerve (`current`), re-planned or advanced once per tick by `update`."""

    def __init__(self, route: Route, roadmap: RoadMap, path: DensePath, cfg: SwerveConfig) -> None:
        self.route, self.map, self.path, self.cfg = route, roadmap, path, cfg
        self.current: Swerve | None = None

    @property
    def obstacle(self) -> Swerve | None:
        sw = self.current
        return sw if sw is not None and sw.reason is SwerveReason.OBSTACLE else None

    @property
    def passing(self) -> set[str]:
        """The riders a committed pass goes around: beside the swerved path, not a car to follow."""
        sw = self.obstacle
        return sw.riders if sw is not None and sw.committed else set()

    @property
    def emergency(self) -> Swerve | None:
        sw = self.current
        return sw if sw is not None and sw.reason is SwerveReason.EMERGENCY else None

    @property
    def keeping_right(self) -> Swerve | None:
        """The shift within the lane for oncoming cars over the centre line, if on."""
        sw = self.current
        return sw if sw is not None and sw.reason is SwerveReason.INVADING else None

    def update(self, view: WorldView, s: float, tracks: Tracks) -> None:
        cfg = self.cfg
        if self.current is not None:
            if s > self.current.b1 + cfg.done_margin:
                self.current = None
            elif self.current.reason is SwerveReason.EMERGENCY:
                sw = self.current
                if not sw.committed and self._pass_is_clear(view, s, tracks, sw):
                    sw.committed = True
                    sw.a0, sw.a1 = s + cfg.aside_start, s + cfg.aside_end
                self._update_emergency(view, s, tracks)
                return
            elif self.current.reason is SwerveReason.INVADING:
                self._update_invading(view, s, tracks)
                return
        if self.current is None or not self.current.committed:
            # Re-planned every tick until the pass begins: more of a long site comes into view.
            self.current = (
                self._plan_obstacle(view, s)
                or self._plan_emergency(view, s, tracks)
                or self._plan_invading(view, s, tracks)
            )
        else:
            more = self._plan_obstacle(view, s, from_s=self.current.start)
            if more is not None and more.start <= self.current.b0 + cfg.site_continues:
                # The site goes on: stay out longer.
                self.current.b0, self.current.b1 = (
                    max(self.current.b0, more.b0),
                    max(self.current.b1, more.b1),
                )
        sw = self.obstacle
        if sw is None:
            return
        if sw.committed and s < sw.a0 and sw.needs_gap and not self._pass_is_clear(view, s, tracks, sw):
            sw.committed = False  # not yet steering out and the gap has closed: wait after all
        if not sw.committed and s >= sw.a0 - cfg.decide_at:  # decide at the site, with what is coming then
            if not sw.needs_gap or self._pass_is_clear(view, s, tracks, sw):
                sw.committed = True
                if s > sw.a0:  # start steering out from where the ego is now, more sharply
                    sw.a0 = s
                    sw.a1 = max(sw.a1, s + cfg.min_steer_out)

    def limit_speed(self, s: float, desired: float, reason: str) -> tuple[float, str]:
        """The desired speed (and why) capped for the current swerve."""
        cfg = self.cfg
        if (em := self.emergency) is not None and em.open_ended:
            desired, reason = cfg.emergency_factor * desired, "to let the emergency vehicle pass"
        if (kr := self.keeping_right) is not None and kr.open_ended:
            desired, reason = cfg.invading_factor * desired, "for the oncoming cars over the centre line"
        if (sw := self.obstacle) is not None:
            cap = (
                cfg.door_pass_speed
                if "door" in sw.kinds
                else (cfg.two_way_pass_speed if sw.needs_gap and not sw.same_direction else cfg.pass_speed)
            )
            if sw.committed and s < sw.a1 and sw.a1 - sw.a0 < cfg.creep_ramp:
                cap = cfg.creep_speed  # steering out from close behind it: creep
            desired = min(desired, cap)
        return desired, reason

    def wait_candidate(self, s: float, front: float) -> Candidate | None:
        """Before a pass is committed: wait far enough back to steer out around it once it is clear
        (`front`: the ego's centre to its front bumper)."""
        sw = self.obstacle
        if sw is None or sw.committed:
            return None
        return Candidate(LeadingType.OBSTACLE, sw.name, (sw.start - self.cfg.wait_back) - (s + front))

    def _plan_obstacle(self, view: WorldView, s: float, from_s: float | None = None) -> Swerve | None:
        """A pass around the obstacles blocking the lane ahead (those beyond `from_s`, where given),
        nearby ones joined into one site."""
        cfg, ego = self.cfg, view.ego
        half = ego.width / 2
        lo = s - cfg.behind if from_s is None else from_s
        blocks = []
        footprints = [((o.x, o.y), o.corners(), o.kind, "") for o in view.obstacles]
        for xy, corners, kind, rider in footprints + self._slow_riders(view):
            os_, _ = self.route.project(xy, hint=s + cfg.project_ahead, window=cfg.project_window)
            if not lo < os_ < s + cfg.lookahead:
                continue
            along, lateral = self._route_frame(corners, os_)
            if rider and abs(lateral.mean()) < cfg.rider_edge:
                continue  # riding the lane's middle: followed as traffic, not passed
            if lateral.min() < half + cfg.clearance and lateral.max() > -(half + cfg.clearance):
                blocks.append((os_ + along.min(), os_ + along.max(), lateral.max(), kind, rider))
        if not blocks:
            return None
        blocks.sort()
        start, end, left, kinds = blocks[0][0], blocks[0][1], blocks[0][2], {blocks[0][3]}
        riders = {blocks[0][4]} - {""}
        for b in blocks[1:]:
            if b[0] - end < cfg.join_gap:
                end, left = max(end, b[1]), max(left, b[2])
                kinds.add(b[3])
                riders |= {b[4]} - {""}
        lane = self.map.lanes[self.route.lane_at(start)]
        needed = left + half + cfg.side_room
        base = cfg.site_ramp if {"cone", "barrier"} & kinds else cfg.ramp
        transition = max(base, cfg.ramp_time * max(ego.speed, cfg.min_ramp_speed))  # a longer ramp at speed
        if lane.left is not None:
            neighbour = self.map.lanes[lane.left]
            shift = max(needed, (lane.width + neighbour.width) / 2)
            needs_gap, same = True, True
        else:
            shift = min(needed, lane.width + cfg.overhang)
            needs_gap, same = shift + half > lane.width / 2 + cfg.lane_reach, False  # into the oncoming lane
        a1 = start - ego.length / 2 - cfg.end_margin
        b0 = end + ego.length / 2 + cfg.end_margin
        return Swerve(
            shift,
            a1 - transition,
            a1,
            b0,
            b0 + transition,
            SwerveReason.OBSTACLE,
            commentary.obstacle_name(kinds),
            needs_gap=needs_gap,
            same_direction=same,
            start=start,
            kinds=kinds,
            riders=riders,
        )

    def _slow_riders(self, view: WorldView) -> list[tuple[np.ndarray, np.ndarray, str, str]]:
        """Bicycles riding slowly, or stopped: those at the lane's edge are passed like obstacles
        (HazardAtSideLane): (position, corners, kind, id) of each."""
        v, cfg = view.vehicles, self.cfg
        if ActorKind.BICYCLE not in v.kinds:
            return []
        return [
            (v.xy[i], box_corners(*v.xy[i], v.yaw[i], v.length[i], v.width[i]), "bicycle", v.ids[i])
            for i, kind in enumerate(v.kinds)
            if kind is ActorKind.BICYCLE and v.speed[i] < cfg.slow_rider
        ]

    def _route_frame(self, corners: np.ndarray, at: float) -> tuple[np.ndarray, np.ndarray]:
        """Corners' offsets along and left of the unswerved path, from its point at route s `at`."""
        i = self.path.index(at)
        rel = corners - self.path.xy[i]
        forward = np.array([math.cos(self.path.yaw[i]), math.sin(self.path.yaw[i])])
        return rel @ forward, rel @ self.path.normal[i]

    def _invading_shift(self, view: WorldView, s: float, tracks: Tracks) -> float | None:
        """How far right (negative) to keep within the lane for oncoming cars ahead coming partly
        over the centre line (None: none is), leaving `invading_room` beside the nearest one's
        side but never more than `kerb_room` short of the lane's right edge."""
        cfg, ego = self.cfg, view.ego
        lane = self.map.lanes[self.route.lane_at(s)]
        v = view.vehicles
        edge = math.inf
        for i in tracks.near(ego.x, ego.y, cfg.invading_range):
            at, _ = self.route.project(
                tracks.xy[i], hint=s + cfg.invading_range / 2, window=cfg.invading_range
            )
            facing = abs(wrap_angle(v.yaw[i] - self.path.yaw[self.path.index(at)]))
            if not (s - ego.length < at < s + cfg.invading_range and facing > cfg.invading_heading):
                continue
            if self.map.lanes[self.route.lane_at(at)].junction is not None:
                continue  # turning across the junction, not coming down the road
            _, lateral = self._route_frame(box_corners(*tracks.xy[i], v.yaw[i], v.length[i], v.width[i]), at)
            if lane.width / 2 - cfg.invading_depth < lateral.min() < lane.width / 2 - cfg.invading_min:
                edge = min(edge, float(lateral.min()))
        if edge == math.inf:
            return None
        half = ego.width / 2
        return max(min(edge - cfg.invading_room - half, 0.0), -(lane.width / 2 - half - cfg.kerb_room))

    def _plan_invading(self, view: WorldView, s: float, tracks: Tracks) -> Swerve | None:
        """To the right within the lane, open-ended, for oncoming cars over the centre line."""
        shift = self._invading_shift(view, s, tracks)
        if not shift:
            return None
        cfg = self.cfg
        return Swerve(
            shift, s + cfg.aside_start, s + cfg.aside_end, math.inf, math.inf, SwerveReason.INVADING,
            "oncoming cars", committed=True, seen=view.time,
        )  # fmt: skip

    def _update_invading(self, view: WorldView, s: float, tracks: Tracks) -> None:
        """Keep right (more, if a car comes farther over) until none has been ahead for
        `invading_hold` seconds (the next of a flow may be close behind the last), then plan the way
        back; one coming into range on the way back keeps it right after all."""
        cfg, sw = self.cfg, self.current
        shift = self._invading_shift(view, s, tracks)
        if shift is None:
            if sw.open_ended and view.time - sw.seen > cfg.invading_hold:
                sw.b0, sw.b1 = s + cfg.return_start, s + cfg.return_end
            return
        sw.shift, sw.seen = min(sw.shift, shift), view.time
        sw.b0 = sw.b1 = math.inf

    def _pass_is_clear(self, view: WorldView, s: float, tracks: Tracks, sw: Swerve) -> bool:
        """Nobody in the lane the pass moves into, for the whole manoeuvre with margin."""
        cfg, ego = self.cfg, view.ego
        if len(tracks.ids) == 0:
            return True
        proj = [self.route.project(xy, hint=s + cfg.pass_hint, window=cfg.pass_window) for xy in tracks.xy]
        along = np.array([p[0] for p in proj])
        lateral = np.array([p[1] for p in proj])
        in_lane = np.abs(lateral - sw.shift) < cfg.lane_tolerance
        rel = wrap_angle(view.vehicles.yaw - self.path.yaw[self.path.index(along)])
        oncoming = np.abs(rel) > math.pi / 2
        # Time to be back in lane past the site, accelerating to the passing speed.
        v_pass, accel = cfg.two_way_pass_speed, cfg.pass_accel
        d = max(sw.b1 + cfg.back_in - s, 0.0)
        v0 = min(ego.speed, v_pass)
        ramp = (v_pass**2 - v0**2) / (2 * accel)
        t_pass = (
            (v_pass - v0) / accel + (d - ramp) / v_pass
            if d > ramp
            else (math.sqrt(v0**2 + 2 * accel * d) - v0) / accel
        ) + cfg.pass_margin
        speed = tracks.speed
        for i in in_lane.nonzero()[0]:
            if tracks.ids[i] in sw.riders:
                continue  # what is being passed
            if oncoming[i]:
                if sw.same_direction or along[i] < s - cfg.behind_ego:
                    # Already behind the ego; or on another road (no car comes the other way in a
                    # lane of our direction): beyond the route's end, a projection onto its last
                    # point puts cars of any road beside it.
                    continue
                t_vehicle = (along[i] - sw.b1) / max(speed[i], 0.1)  # until it enters the stretch we use
                if t_vehicle < t_pass + cfg.oncoming_margin:
                    return False
            else:  # same direction in the next lane: keep a gap ahead and behind
                gap = along[i] - s
                if -cfg.gap_behind - cfg.closing_time * max(speed[i] - ego.speed, 0.0) < gap < cfg.gap_ahead:
                    return False
        return True

    def _plan_emergency(self, view: WorldView, s: float, tracks: Tracks) -> Swerve | None:
        """Aside for an emergency vehicle closing in from behind: into the next lane, or to the kerb."""
        cfg = self.cfg
        for i, kind in enumerate(view.vehicles.kinds):
            if kind is not ActorKind.EMERGENCY:
                continue
            es, lateral = self.route.project(
                tracks.xy[i], hint=s - cfg.emergency_hint, window=cfg.emergency_window
            )
            if not (
                s - cfg.emergency_range < es < s - cfg.emergency_min and abs(lateral) < cfg.emergency_lateral
            ):
                continue
            lane = self.map.lanes[self.route.lane_at(s)]
            if lane.right is not None and self.map.lanes[lane.right].kind.value == "driving":
                shift, other = -(lane.width + self.map.lanes[lane.right].width) / 2, True
            elif lane.left is not None:
                shift, other = (lane.width + self.map.lanes[lane.left].width) / 2, True
            else:
                shift, other = -cfg.pull_over, False  # no lane to give: pull over to the right in this one
            return Swerve(
                shift,
                s + cfg.aside_start,
                s + cfg.aside_end,
                math.inf,
                math.inf,
                SwerveReason.EMERGENCY,
                view.vehicles.ids[i],
                committed=not other,
                needs_gap=other,
                same_direction=True,
            )
        return None

    def _update_emergency(self, view: WorldView, s: float, tracks: Tracks) -> None:
        """Stay aside until the emergency vehicle is past, then plan the way back."""
        cfg, sw = self.cfg, self.current
        if not sw.open_ended:
            return
        ids = view.vehicles.ids
        passed = sw.name not in ids
        if not passed:
            es, _ = self.route.project(tracks.xy[ids.index(sw.name)], hint=s, window=cfg.emergency_window)
            passed = es > s + cfg.passed_ahead
        if passed:
            sw.b0, sw.b1 = s + cfg.return_start, s + cfg.return_end
