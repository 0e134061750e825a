"""The expert: a privileged, rule-based driver in the manner of PDM-Lite.

Each tick it (1) finds itself on the route, (2) tracks the other road users, (3) decides whether
the path must be shifted (around an obstacle, aside for an emergency vehicle), (4) sets a desired
speed from the limit, junctions and curves, (5) turns every object that may slow it down into an
IDM leader and drives at the lowest speed they allow, and (6) hands the path and that speed to the
shared controllers. The plan it returns is what the labels, buckets and commentary are made of.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from expert import commentary
from expert.controllers import RouteFollower
from expert.forecast import MIN_WALKER_SPEED, Tracker, forecast_vehicles, forecast_walkers
from expert.geometry import boxes_corners, pairwise_overlap, world_to_frame, wrap_angle
from expert.idm import comfortable_decel, idm_target_speed
from expert.plan import Hazards, LeadingObject, Plan
from expert.roadgraph import approaches
from expert.route import Command, JunctionPassage, Route, junction_passages, route_crossings
from expert.timebase import SIM_DT
from expert.world import ActorKind, Control, RoadMap, Signal, WorldView

DENSE = 0.1  # metres between points of the internal path
WALKER_GROWTH = 0.2  # metres per second of horizon a walker's forecast box grows (vehicles: 0.5)
WAITED_FOR_S = 4.0  # a walker who has stood still this long while we stood is waiting for us


@dataclass(frozen=True)
class ExpertConfig:
    speed_factor: float = 0.72  # of the speed limit
    max_speed: float = 20.0  # 72 km/h
    junction_speed: float = 64 / 3.6  # within junction_distance of a junction
    junction_distance: float = 30.0
    lateral_accel: float = 2.0  # m/s², bounds the speed in curves
    horizon: float = 2.0  # seconds of forecast
    forecast_step: float = 0.1
    actor_radius: float = 50.0
    leading_range: float = 80.0
    leading_lateral: float = 2.5
    leading_heading: float = math.radians(35.0)
    pass_speed: float = 40 / 3.6  # going around an obstacle into the next lane (PDM-Lite: <= 50 km/h)
    two_way_pass_speed: float = 30 / 3.6  # going around it through the oncoming lane
    door_pass_speed: float = 30 / 3.6  # past an opening door (PDM-Lite: <= 40 km/h)
    stuck_ticks: int = 170  # standing this long for a forecast conflict: push on
    observation_noise: float = 0.0  # metres of Gaussian noise on other actors' positions (0: exact)
    yaw_noise: float = 0.0  # radians of noise on their headings
    seed: int = 0


@dataclass
class Swerve:
    """A lateral shift of the path: ramps up over [a0, a1], holds, ramps down over [b0, b1] (route s)."""

    shift: float  # metres to the left (negative: right)
    a0: float
    a1: float
    b0: float
    b1: float
    reason: str  # "obstacle" | "emergency"
    name: str = ""  # what is gone around, for the commentary
    committed: bool = False
    needs_gap: bool = False
    same_direction: bool = False  # into a lane of the same direction (else the oncoming one)
    start: float = 0.0  # route s where the obstacles begin
    kinds: set[str] = field(default_factory=set)

    def offset(self, s: np.ndarray) -> np.ndarray:
        up = _smoothstep((s - self.a0) / max(self.a1 - self.a0, 1e-6))
        down = 1.0 - _smoothstep((s - self.b0) / max(self.b1 - self.b0, 1e-6))
        return self.shift * np.minimum(up, down)


@dataclass
class _Candidate:
    kind: str  # GAPS key used for the IDM
    type: str  # leading-object type reported
    id: str
    gap: float
    lead_speed: float = 0.0
    relative_yaw: float = 0.0
    detail: str = ""


# Ties between candidates asking for the same speed go to the one a driver would name first.
_PRIORITY = {"red_light": 0, "stop_sign": 1, "walker": 2, "vehicle": 3, "obstacle": 4}


class Expert:
    """Drives one route. `step(view)` once per tick returns (controls, plan)."""

    def __init__(
        self, route: Route, roadmap: RoadMap, config: ExpertConfig | None = None, dt: float = SIM_DT
    ):
        self.route, self.map, self.dt = route, roadmap, dt
        self.cfg = config or ExpertConfig()
        self.rng = np.random.default_rng(self.cfg.seed)
        self._densify()
        self.passages = junction_passages(route, roadmap)
        self.crossings = [(cs, roadmap.lanes[lane]) for cs, lane in route_crossings(route, roadmap)]
        self._approaches = {p.junction: approaches(roadmap, p.junction) for p in self.passages}
        self.follower = RouteFollower(dt)
        noise = max(self.cfg.observation_noise, 0.05)
        self.vehicle_tracker = Tracker(
            dt, accel_noise=3.0, obs_noise=noise, yaw_noise=max(self.cfg.yaw_noise, 0.02)
        )
        self.walker_tracker = Tracker(
            dt, accel_noise=1.0, obs_noise=noise, yaw_noise=max(self.cfg.yaw_noise, 0.05)
        )
        self.times = (
            np.arange(1, int(round(self.cfg.horizon / self.cfg.forecast_step)) + 1) * self.cfg.forecast_step
        )
        self.ego_s = 0.0
        self.swerve: Swerve | None = None
        self.stop_state: dict[int, tuple[str, float]] = {}  # passage index -> (state, since)
        self.stop_queue: dict[str, dict[str, float]] = {}  # junction -> vehicle -> time it stopped at a line
        self.cleared_stop_at = -1e9
        self.waiting_since: float | None = None  # standing still since (for the gap margin)
        self.waiting_walkers: set[str] = set()  # walkers standing still for us (see _walker_hazards)
        self.stuck = 0
        self._tick: tuple | None = None  # what the last drive() decided, for plan()
        self._track_of: tuple = (None, None)  # (view, _ego_track of it)
        self.push_on_until = -1.0

    # -- route geometry, once ------------------------------------------------------------------

    def _densify(self) -> None:
        r = self.route
        self.ds = np.arange(0.0, r.length + 1e-9, DENSE)
        self.dxy = np.stack(
            [np.interp(self.ds, r.s, r.points[:, 0]), np.interp(self.ds, r.s, r.points[:, 1])], 1
        )
        d = np.gradient(self.dxy, axis=0)
        self.dyaw = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        self.dnormal = np.stack([-np.sin(self.dyaw), np.cos(self.dyaw)], axis=1)
        # Curvature from the heading change over +-1 m, and the speed a curve allows.
        k = int(1.0 / DENSE)
        curvature = np.abs(np.gradient(self.dyaw, DENSE))
        curvature = np.convolve(curvature, np.ones(2 * k + 1) / (2 * k + 1), mode="same")
        self.v_curve = np.sqrt(self.cfg.lateral_accel / np.maximum(curvature, 1e-4))
        # The road's speed limit along the route (junction lanes carry the limit of the road before).
        limits = []
        last = 13.9
        for lane_id in r.lanes:
            lane = self.map.lanes[lane_id]
            if lane.junction is None:
                last = lane.speed_limit
            limits.append(last)
        self.limit = np.interp(self.ds, r.s, np.array(limits))

    def _index(self, s) -> np.ndarray | int:
        """The dense path's point nearest to route arc length(s) `s`."""
        if isinstance(s, float):  # one position (half the calls): plain floats, the same rounding
            return min(max(round(s / DENSE), 0), len(self.ds) - 1)
        # Bare ufuncs: np.clip and np.round cost more in Python-level checks than the work here.
        return np.minimum(np.maximum(np.rint(np.asarray(s) / DENSE).astype(int), 0), len(self.ds) - 1)

    def path_at(self, s: np.ndarray, swerved: bool = True) -> np.ndarray:
        """World points of the (swerved) path at route arc lengths s."""
        i = self._index(s)
        xy = self.dxy[i]
        if swerved and self.swerve is not None and self.swerve.committed:
            xy = xy + self.swerve.offset(np.asarray(s))[:, None] * self.dnormal[i]
        return xy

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
        cfg = self.cfg
        self.ego_s, _ = self.route.project((ego.x, ego.y), hint=self.ego_s)
        s = self.ego_s
        front = ego.length / 2
        vehicles, walkers = self._track(view)

        self._update_swerve(view, vehicles)
        desired, limit_reason = self._desired_speed(ego.speed)

        cands: list[_Candidate] = []
        lead = self._leading_vehicle(view, vehicles)
        if lead is not None:
            cands.append(lead)
        pushing_on = view.time < self.push_on_until
        hazards_v = [] if pushing_on else self._vehicle_hazards(view, vehicles, lead)
        cands += hazards_v
        cands += self._walker_hazards(view, walkers)
        cands += self._signals(view)
        cands += self._stop_signs(view, vehicles)
        if not pushing_on:
            cands += self._yield(view, vehicles)
        if self.swerve is not None and self.swerve.reason == "obstacle" and not self.swerve.committed:
            # Wait far enough back to steer out around it once the way is clear.
            wait_front = self.swerve.start - 6.0
            cands.append(_Candidate("obstacle", "obstacle", self.swerve.name, wait_front - (s + front)))

        target, leading, asked = desired, LeadingObject(), {}
        best = None
        for c in cands:
            v = idm_target_speed(ego.speed, desired, max(c.gap, 0.0), c.lead_speed, c.kind)
            asked[c.type] = min(asked.get(c.type, desired), v)
            key = (v, _PRIORITY.get(c.type, 9))
            if best is None or key < best[0]:
                best = (key, c)
        if best is not None and best[0][0] < desired:
            c = best[1]
            target = best[0][0]
            leading = LeadingObject(c.type, c.id, max(c.gap, 0.0), c.relative_yaw, c.lead_speed)
        else:
            target = idm_target_speed(ego.speed, desired, None, 0.0, "vehicle")

        # Unblock: standing for a forecast conflict that never clears (a car waiting for us).
        # Never against a car coming head-on while out in the oncoming lane: pushing on there is the
        # collision the wait avoids.
        sw = self.swerve
        passing = sw is not None and sw.committed and sw.reason == "obstacle" and s > sw.a0
        head_on = passing and abs(leading.relative_yaw) > math.pi - 0.6
        conflict = leading.type == "vehicle" and leading.id.startswith(("hazard:", "yield:"))
        forecast_block = conflict and not head_on
        self.stuck = self.stuck + 1 if (ego.speed < 0.1 and target < 0.1 and forecast_block) else 0
        if self.stuck > cfg.stuck_ticks:
            self.push_on_until = view.time + 2.0
            self.stuck = 0

        if ego.speed < 0.1:
            self.waiting_since = view.time if self.waiting_since is None else self.waiting_since
        else:
            self.waiting_since = None
        ahead = self.path_at(np.arange(s, min(s + 15.0, self.route.length) + 1e-9, 0.5))
        control = self.follower.control(ego, ahead, target)
        self._tick = (view, target, desired, leading, cands, asked, limit_reason)
        return control

    # -- perception ----------------------------------------------------------------------------

    def _track(self, view: WorldView):
        cfg = self.cfg
        out = []
        for actors, tracker in ((view.vehicles, self.vehicle_tracker), (view.walkers, self.walker_tracker)):
            xy, yaw = actors.xy, actors.yaw
            if cfg.observation_noise > 0 and len(actors):
                xy = xy + self.rng.normal(0.0, cfg.observation_noise, xy.shape)
            if cfg.yaw_noise > 0 and len(actors):
                yaw = yaw + self.rng.normal(0.0, cfg.yaw_noise, yaw.shape)
            out.append(tracker.update(actors, xy, yaw))
        return out

    def _near(self, view: WorldView, tracks, radius: float) -> np.ndarray:
        ego = np.array([view.ego.x, view.ego.y])
        if len(tracks.ids) == 0:
            return np.zeros(0, dtype=int)
        return (np.hypot(*(tracks.xy - ego).T) < radius).nonzero()[0]

    # -- desired speed -------------------------------------------------------------------------

    def _desired_speed(self, speed: float) -> tuple[float, str]:
        cfg, s = self.cfg, self.ego_s
        i = self._index(s)
        desired = min(cfg.speed_factor * self.limit[i], cfg.max_speed)
        reason = ""
        for p in self.passages:
            if p.s_in - cfg.junction_distance < s < p.s_out and desired > cfg.junction_speed:
                desired, reason = cfg.junction_speed, "for the junction ahead"
        look = min(80.0, speed**2 / (2 * 1.5) + 20.0)
        j = self._index(np.arange(s, min(s + look, self.route.length), 0.5))
        allowed = np.sqrt(self.v_curve[j] ** 2 + 2 * 1.5 * np.maximum(self.ds[j] - s, 0.0))
        if len(allowed) and allowed.min() < desired:
            desired, reason = float(allowed.min()), "to take the curve ahead"
        sw = self.swerve
        if sw is not None and sw.reason == "emergency" and sw.b0 > 1e8:
            desired, reason = 0.5 * desired, "to let the emergency vehicle pass"
        if sw is not None and sw.reason == "obstacle":
            cap = (
                cfg.door_pass_speed
                if "door" in sw.kinds
                else (cfg.two_way_pass_speed if sw.needs_gap and not sw.same_direction else cfg.pass_speed)
            )
            if sw.committed and s < sw.a1 and sw.a1 - sw.a0 < 6.0:
                cap = 2.5  # steering out from close behind it: creep
            desired = min(desired, cap)
        return max(desired, 0.0), reason

    # -- candidates ----------------------------------------------------------------------------

    def _leading_vehicle(self, view: WorldView, tracks) -> _Candidate | None:
        cfg, ego, s = self.cfg, view.ego, self.ego_s
        idx = self._near(view, tracks, cfg.leading_range + 10.0)
        if len(idx) == 0:
            return None
        arc = np.arange(0.0, min(cfg.leading_range, self.route.length - s) + 1e-9, 1.0)
        if len(arc) < 2:
            return None
        path = self.path_at(s + arc)
        d = np.hypot(tracks.xy[idx, None, 0] - path[None, :, 0], tracks.xy[idx, None, 1] - path[None, :, 1])
        k = d.argmin(axis=1)
        close = d[np.arange(len(idx)), k] < cfg.leading_lateral
        heading = self.dyaw[self._index(s + arc[k])]
        rel = wrap_angle(view.vehicles.yaw[idx] - heading)
        ok = close & (np.abs(rel) < cfg.leading_heading) & (arc[k] > 0.5)
        if not ok.any():
            return None
        j = ok.nonzero()[0][np.argmin(arc[k][ok])]
        i = idx[j]
        gap = arc[k[j]] - view.vehicles.length[i] / 2 - ego.length / 2
        speed = float(tracks.speed[i] * math.cos(rel[j]))
        return _Candidate(
            "vehicle",
            "vehicle",
            view.vehicles.ids[i],
            float(gap),
            max(speed, 0.0),
            float(rel[j]),
            view.vehicles.kinds[i].value,
        )

    def _ego_track(self, view: WorldView) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where the ego will be along its path at each forecast time (at least 2 m/s, so a standing
        ego still sees what it would drive into), the distance travelled by then, and its heading.
        Once per tick: the vehicle and the walker tests share it."""
        if self._track_of[0] is not view:
            travelled = max(view.ego.speed, 2.0) * self.times
            s = np.minimum(self.ego_s + travelled, self.route.length)
            self._track_of = (view, (self.path_at(s), travelled, self.dyaw[self._index(s)]))
        return self._track_of[1]

    def _conflicts(
        self, view, xy, yaw, length, width, pad_width, growth=0.5
    ) -> tuple[np.ndarray, np.ndarray]:
        """First forecast time index at which each actor's box meets the ego's (or -1), and the ego's
        travel to it. Pairs whose bounding circles are apart are ruled out before the box test."""
        n, t = xy.shape[:2]
        ego = view.ego
        ego_xy, travelled, ego_yaw = self._ego_track(view)
        lengths, widths, reach = _conflict_boxes(
            ego, length[:, None], width[:, None], pad_width, growth, self.times[None, :]
        )
        near = np.hypot(xy[..., 0] - ego_xy[None, :, 0], xy[..., 1] - ego_xy[None, :, 1]) < reach
        hit = np.zeros((n, t), dtype=bool)
        if near.any():
            i, k = np.nonzero(near)
            ego_boxes = boxes_corners(
                ego_xy[k],
                ego_yaw[k],
                np.full(len(k), ego.length + 1.0),
                np.full(len(k), ego.width + pad_width),
            )
            boxes = boxes_corners(xy[i, k], yaw[i, k], lengths[i, k], widths[i, k])
            hit[i, k] = pairwise_overlap(ego_boxes, boxes)
        first = np.where(hit.any(axis=1), hit.argmax(axis=1), -1)
        return first, travelled

    def _vehicle_hazards(self, view: WorldView, tracks, lead: _Candidate | None) -> list[_Candidate]:
        ego = view.ego
        idx = self._near(view, tracks, self.cfg.actor_radius)
        if len(idx) == 0:
            return []
        heading = np.array([math.cos(ego.yaw), math.sin(ego.yaw)])
        ahead = (tracks.xy[idx] - (ego.x, ego.y)) @ heading > -ego.length
        idx = idx[
            ahead & np.array([view.vehicles.ids[i] != (lead.id if lead else "") for i in idx], dtype=bool)
        ]
        if len(idx) == 0:
            return []
        xy, yaw = forecast_vehicles(tracks, idx, self.times)
        first, travelled = self._conflicts(
            view, xy, yaw, view.vehicles.length[idx], view.vehicles.width[idx], 0.4
        )
        out = []
        for j in (first >= 0).nonzero()[0]:
            i = idx[j]
            rel = float(wrap_angle(view.vehicles.yaw[i] - ego.yaw))
            gap = travelled[first[j]] - 1.0
            out.append(
                _Candidate(
                    "vehicle",
                    "vehicle",
                    f"hazard:{view.vehicles.ids[i]}",
                    gap,
                    0.0,
                    rel,
                    view.vehicles.kinds[i].value,
                )
            )
        return out

    def _walker_hazards(self, view: WorldView, tracks) -> list[_Candidate]:
        ego, s = view.ego, self.ego_s
        idx = self._near(view, tracks, 40.0)
        if len(idx) == 0:
            return []
        out = []
        # A walker who stands while we stand is waiting for us (SUMO's walkers do not step in front
        # of a car that is on their crossing): forecast standing until they move, or we both wait.
        floor = MIN_WALKER_SPEED
        waited = self._waited(view) >= WAITED_FOR_S
        if waited or self.waiting_walkers:  # rare: skip the bookkeeping on the usual tick
            speed = tracks.speed[idx]
            ids = [view.walkers.ids[i] for i in idx]
            if waited:
                self.waiting_walkers |= {w for w, v in zip(ids, speed, strict=True) if v < 0.1}
            self.waiting_walkers = {
                w for w, v in zip(ids, speed, strict=True) if w in self.waiting_walkers and v < 0.3
            }
            floor = np.array([0.0 if w in self.waiting_walkers else MIN_WALKER_SPEED for w in ids])
        # Only walkers who could reach the ego's track within the horizon go through the box test:
        # farther from every track point than they can walk, plus both boxes' reach, they cannot.
        ego_xy, _, _ = self._ego_track(view)
        horizon = float(self.times[-1])
        gap = np.hypot(
            tracks.xy[idx, None, 0] - ego_xy[None, :, 0], tracks.xy[idx, None, 1] - ego_xy[None, :, 1]
        ).min(axis=1)
        length, width = view.walkers.length[idx], view.walkers.width[idx]
        _, _, reach = _conflict_boxes(ego, length, width, 0.6, WALKER_GROWTH, horizon)
        walk = np.maximum(tracks.speed[idx], MIN_WALKER_SPEED) * horizon
        may = (gap < reach + walk + 1.0).nonzero()[0]
        if len(may):
            sub = idx[may]
            floor = floor[may] if isinstance(floor, np.ndarray) else floor
            xy, yaw = forecast_walkers(tracks, sub, self.times, floor)
            first, travelled = self._conflicts(
                view, xy, yaw, length[may], width[may], 0.6, growth=WALKER_GROWTH
            )
            for j in (first >= 0).nonzero()[0]:
                walker = view.walkers.ids[sub[j]]
                out.append(_Candidate("walker", "walker", walker, travelled[first[j]] - 1.0))
        out += self._crosswalks(view, tracks, idx)
        # Walkers standing or walking in the corridor ahead, beyond the forecast's reach.
        arc = np.arange(0.0, min(30.0, self.route.length - s) + 1e-9, 1.0)
        if len(arc) > 1:
            path = self.path_at(s + arc)
            d = np.hypot(
                tracks.xy[idx, None, 0] - path[None, :, 0], tracks.xy[idx, None, 1] - path[None, :, 1]
            )
            k = d.argmin(axis=1)
            # In the lane itself (a walker waiting on the kerb is 1.75 m from the lane centre: not in it).
            inside = (d[np.arange(len(idx)), k] < ego.width / 2 + 0.3) & (arc[k] > ego.length / 2)
            for j in inside.nonzero()[0]:
                out.append(
                    _Candidate("walker", "walker", view.walkers.ids[idx[j]], arc[k[j]] - ego.length / 2 - 0.3)
                )
        return out

    def _crosswalks(self, view: WorldView, tracks, idx: np.ndarray) -> list[_Candidate]:
        """Give way at a crosswalk ahead while someone is walking on it: stop before it, never on it
        (a walker walks into a car standing on the crossing)."""
        front = self.ego_s + view.ego.length / 2
        out = []
        for cs, lane in self.crossings:
            edge = cs - lane.width / 2 - 1.0  # where the ego's front must stop
            if not -0.5 < edge - front < 25.0:
                continue
            a, b = lane.centre[0], lane.centre[-1]
            ab = b - a
            length = max(float(np.hypot(*ab)), 1e-6)
            rel = tracks.xy[idx] - a
            t = np.clip(rel @ ab / length**2, 0.0, 1.0)
            dist = np.hypot(*(rel - t[:, None] * ab).T)
            along = np.abs(tracks.velocity[idx] @ (ab / length))
            using = (dist < lane.width / 2 + 0.8) & (along > 0.3)
            # Someone standing at the kerb of it may step on as we arrive: wait for them too, unless
            # they have stood there while we waited (they are waiting for us).
            if self._waited(view) < WAITED_FOR_S:
                at_kerb = (
                    np.minimum(np.hypot(*(tracks.xy[idx] - a).T), np.hypot(*(tracks.xy[idx] - b).T)) < 1.5
                )
                using |= at_kerb & (edge - front > 3.0)
            out += [
                _Candidate("walker", "walker", view.walkers.ids[idx[j]], edge - front)
                for j in using.nonzero()[0]
            ]
        return out

    def _waited(self, view: WorldView) -> float:
        """Seconds the ego has been standing still (0 while it moves)."""
        return view.time - self.waiting_since if self.waiting_since is not None else 0.0

    def _next_passages(self, lookahead: float = 100.0) -> list[tuple[int, JunctionPassage]]:
        s = self.ego_s
        return [(k, p) for k, p in enumerate(self.passages) if p.s_out > s and p.s_in - s < lookahead]

    def _signals(self, view: WorldView) -> list[_Candidate]:
        ego, front = view.ego, self.ego_s + view.ego.length / 2
        for _, p in self._next_passages():
            if p.entry_lane not in self.map.lane_signals:
                continue
            gap = p.s_in - front
            if gap < -0.5:
                return []  # already over the line: go on
            signal = view.lane_signal(p.entry_lane, self.map.lanes[p.exit_lane].road)
            light_id, _ = self.map.lane_signals[p.entry_lane]
            if signal is Signal.RED:
                return [_Candidate("red_light", "red_light", light_id, gap)]
            if signal is Signal.YELLOW and ego.speed**2 / (2 * max(gap, 0.1)) <= comfortable_decel(ego.speed):
                return [_Candidate("red_light", "red_light", light_id, gap, detail="yellow")]
            return []
        return []

    def _stop_signs(self, view: WorldView, tracks) -> list[_Candidate]:
        ego, front = view.ego, self.ego_s + view.ego.length / 2
        for k, p in self._next_passages(60.0):
            sign = self.map.lane_stop_signs.get(p.entry_lane)
            if sign is None:
                continue
            gap = p.s_in - front
            state, since = self.stop_state.get(k, ("approach", 0.0))
            self._queue_at_stop_lines(view, tracks, p.junction)
            if state == "approach":
                # A stop counts with the front within 3.1 m of the line: the centre within the sign's
                # zone (datagen.worlds.events, RunningStopTest); farther back, stop again at the line.
                if ego.speed < 0.05 and gap < 3.1:
                    self.stop_state[k] = ("stopped", view.time)
                    self.stop_queue.setdefault(p.junction, {})["__ego__"] = view.time
                elif gap < -0.5:
                    return []  # over the line without stopping: nothing left to do
                return [_Candidate("stop_sign", "stop_sign", sign.id, gap)]
            if state == "stopped":
                mine = self.stop_queue.get(p.junction, {}).get("__ego__", since)
                # All-way order: who stopped first goes first. A car that stopped earlier but still
                # stands 4 s after we stopped is giving way to us (SUMO's drivers do): then go.
                queue = self.stop_queue.get(p.junction, {})
                earlier = [
                    v
                    for v, t in queue.items()
                    if v != "__ego__" and t < mine - 0.2 and view.time - mine < 4.0
                ]
                if view.time - since >= 0.5 and not earlier and self._junction_clear(view, tracks, p):
                    self.stop_state[k] = ("cleared", view.time)
                    self.stop_queue.get(p.junction, {}).pop("__ego__", None)
                    self.cleared_stop_at = view.time
                    return []
                return [_Candidate("stop_sign", "stop_sign", sign.id, gap)]
            return []
        return []

    def _queue_at_stop_lines(self, view: WorldView, tracks, junction: str) -> None:
        """Remember when other vehicles came to a halt at this junction's stop lines (all-way order)."""
        queue = self.stop_queue.setdefault(junction, {})
        present = set()
        for a in self._approaches[junction].values():
            rel = tracks.xy - a.end
            along = rel @ a.heading
            lateral = np.abs(rel[:, 0] * a.heading[1] - rel[:, 1] * a.heading[0])
            waiting = (along > -9.0) & (along < 1.0) & (lateral < 4.0) & (tracks.speed < 0.5)
            for i in waiting.nonzero()[0]:
                vid = view.vehicles.ids[i]
                present.add(vid)
                queue.setdefault(vid, view.time)
        for vid in [v for v in queue if v != "__ego__" and v not in present]:
            del queue[vid]

    def _junction_clear(self, view: WorldView, tracks, p: JunctionPassage) -> bool:
        junction = self.map.junctions.get(p.junction)
        if junction is None or len(tracks.ids) == 0:
            return True
        radius = float(np.max(np.hypot(*(junction.polygon - junction.centre).T))) + 1.0
        to_centre = np.asarray(junction.centre) - tracks.xy
        inside = np.hypot(*to_centre.T) < radius
        entering = np.einsum("nd,nd->n", tracks.velocity, to_centre) > 0  # not already on its way out
        busy = inside & (tracks.speed > 0.3) & entering
        return not busy.any() and not self._priority_traffic(view, tracks, p)

    def _priority_traffic(self, view: WorldView, tracks, p: JunctionPassage) -> list[int]:
        """Vehicles with right of way over the ego's movement that would reach the junction before the
        ego has crossed it."""
        ego = view.ego
        junction = self.map.junctions.get(p.junction)
        if junction is None or len(tracks.ids) == 0:
            return []
        ego_road = self.map.lanes[p.entry_lane].road
        # Time to get through the conflict area from here, with a margin that shrinks while the ego
        # has been waiting (a driver takes a smaller gap after a long wait, as PDM-Lite pushes on).
        distance = 0.7 * (p.s_out - self.ego_s) + 3.0
        v = max(ego.speed, 0.1)
        margin = 1.5 if self._waited(view) < 10.0 else 0.5
        t_clear = max(distance / max(v, 4.0), math.sqrt(2 * distance / 2.5)) + margin
        out = []
        signals = self.map.lane_signals
        for road, a in self._approaches[p.junction].items():
            if road == ego_road:
                continue
            if p.entry_lane in signals:  # at a light: only approaches that have green now
                lanes = [ln for ln in self.map.lanes.values() if ln.road == road and ln.id in signals]
                if not any(
                    (view.lane_signal(ln.id) or Signal.RED) in (Signal.GREEN, Signal.GREEN_PRIORITY)
                    for ln in lanes
                ):
                    continue
            elif not a.priority:
                continue
            rel = tracks.xy - a.end
            along = rel @ a.heading  # negative: before the stop line
            lateral = np.abs(rel[:, 0] * a.heading[1] - rel[:, 1] * a.heading[0])
            facing = (tracks.velocity @ a.heading) > 0.5
            coming = (along < 2.0) & (along > -70.0) & (lateral < 5.0) & facing
            t_arrive = -along / np.maximum(tracks.speed, 0.1)
            out += (coming & (t_arrive < t_clear)).nonzero()[0].tolist()
        return out

    def _yield(self, view: WorldView, tracks) -> list[_Candidate]:
        """Give way where the ego's movement must yield (minor road, permissive green)."""
        front = self.ego_s + view.ego.length / 2
        for k, p in self._next_passages(40.0):
            gap = p.s_in - front
            if gap < -0.5:
                return []
            via = self.map.lanes[p.via_lane]
            signal = view.lane_signal(p.entry_lane, self.map.lanes[p.exit_lane].road)
            must = (via.must_yield and p.entry_lane not in self.map.lane_stop_signs) or signal is Signal.GREEN
            if p.entry_lane in self.map.lane_stop_signs and self.stop_state.get(k, ("",))[0] == "cleared":
                must = not self.map.lane_stop_signs[p.entry_lane].all_way  # minor stop: yield after stopping
            if not must:
                return []
            conflicts = self._priority_traffic(view, tracks, p)
            if conflicts:
                i = conflicts[0]
                rel = float(wrap_angle(view.vehicles.yaw[i] - view.ego.yaw))
                return [
                    _Candidate(
                        "red_light",
                        "vehicle",
                        f"yield:{view.vehicles.ids[i]}",
                        gap,
                        0.0,
                        rel,
                        view.vehicles.kinds[i].value,
                    )
                ]
            return []
        return []

    # -- swerving --------------------------------------------------------------------------------

    def _update_swerve(self, view: WorldView, tracks) -> None:
        s = self.ego_s
        if self.swerve is not None:
            if s > self.swerve.b1 + 1.0:
                self.swerve = None
            elif self.swerve.reason == "emergency":
                sw = self.swerve
                if not sw.committed and self._pass_is_clear(view, tracks, sw):
                    sw.committed = True
                    sw.a0, sw.a1 = self.ego_s + 2.0, self.ego_s + 14.0
                self._update_emergency(view, tracks)
                return
        if self.swerve is None or (self.swerve.reason == "obstacle" and not self.swerve.committed):
            # Re-planned every tick until the pass begins: more of a long site comes into view.
            self.swerve = self._plan_obstacle_swerve(view) or self._plan_emergency(view, tracks)
        elif self.swerve.reason == "obstacle":
            more = self._plan_obstacle_swerve(view, from_s=self.swerve.start)
            if more is not None and more.start <= self.swerve.b0 + 10.0:  # the site goes on: stay out longer
                self.swerve.b0, self.swerve.b1 = max(self.swerve.b0, more.b0), max(self.swerve.b1, more.b1)
        sw = self.swerve
        if sw is None or sw.reason != "obstacle":
            return
        if sw.committed and s < sw.a0 and sw.needs_gap and not self._pass_is_clear(view, tracks, sw):
            sw.committed = False  # not yet steering out and the gap has closed: wait after all
        if not sw.committed and s >= sw.a0 - 5.0:  # decide at the site, with what is coming then
            if not sw.needs_gap or self._pass_is_clear(view, tracks, sw):
                sw.committed = True
                if s > sw.a0:  # start steering out from where the ego is now, more sharply
                    sw.a0 = s
                    sw.a1 = max(sw.a1, s + 3.0)

    def _plan_obstacle_swerve(self, view: WorldView, from_s: float | None = None) -> Swerve | None:
        ego, s = view.ego, self.ego_s
        half = ego.width / 2
        lo = s - 2.0 if from_s is None else from_s
        blocks = []
        for o in view.obstacles:
            os_, _ = self.route.project((o.x, o.y), hint=s + 50.0, window=70.0)
            if not lo < os_ < s + 110.0:
                continue
            i = self._index(os_)
            rel = o.corners() - self.dxy[i]
            lateral = rel @ self.dnormal[i]
            along = rel @ np.array([math.cos(self.dyaw[i]), math.sin(self.dyaw[i])])
            if lateral.min() < half + 0.3 and lateral.max() > -(half + 0.3):
                blocks.append((os_ + along.min(), os_ + along.max(), lateral.max(), o.kind))
        if not blocks:
            return None
        blocks.sort()
        start, end, left, kinds = blocks[0][0], blocks[0][1], blocks[0][2], {blocks[0][3]}
        for b in blocks[1:]:
            if b[0] - end < 15.0:
                end, left = max(end, b[1]), max(left, b[2])
                kinds.add(b[3])
        lane = self.map.lanes[self.route.lane_at(start)]
        needed = left + half + 0.8
        base = 10.5 if {"cone", "barrier"} & kinds else 8.0
        transition = max(base, 1.2 * max(ego.speed, 6.0))  # a longer ramp at speed, so the ego tracks it
        if lane.left is not None:
            neighbour = self.map.lanes[lane.left]
            shift = max(needed, (lane.width + neighbour.width) / 2)
            needs_gap, same = True, True
        else:
            shift = min(needed, lane.width + 0.5)
            needs_gap, same = shift + half > lane.width / 2 + 0.2, False  # reaches into the oncoming lane
        a1 = start - ego.length / 2 - 1.5
        b0 = end + ego.length / 2 + 1.5
        return Swerve(
            shift,
            a1 - transition,
            a1,
            b0,
            b0 + transition,
            "obstacle",
            commentary.obstacle_name(kinds),
            needs_gap=needs_gap,
            same_direction=same,
            start=start,
            kinds=kinds,
        )

    def _pass_is_clear(self, view: WorldView, tracks, sw: Swerve) -> bool:
        """Nobody in the lane the pass moves into, for the whole manoeuvre with margin."""
        ego, s = view.ego, self.ego_s
        if len(tracks.ids) == 0:
            return True
        proj = [self.route.project(xy, hint=s + 40.0, window=200.0) for xy in tracks.xy]
        along = np.array([p[0] for p in proj])
        lateral = np.array([p[1] for p in proj])
        in_lane = np.abs(lateral - sw.shift) < 2.2
        rel = wrap_angle(view.vehicles.yaw - self.dyaw[self._index(along)])
        oncoming = np.abs(rel) > math.pi / 2
        # Time to be back in lane 10 m past the site, accelerating at 2.5 m/s² to the passing speed.
        v_pass, accel = self.cfg.two_way_pass_speed, 2.5
        d = max(sw.b1 + 10.0 - s, 0.0)
        v0 = min(ego.speed, v_pass)
        ramp = (v_pass**2 - v0**2) / (2 * accel)
        t_pass = (
            (v_pass - v0) / accel + (d - ramp) / v_pass
            if d > ramp
            else (math.sqrt(v0**2 + 2 * accel * d) - v0) / accel
        ) + 0.2
        speed = tracks.speed
        for i in in_lane.nonzero()[0]:
            if oncoming[i]:
                if along[i] < s - 5.0:
                    continue  # already behind the ego
                t_vehicle = (along[i] - sw.b1) / max(speed[i], 0.1)  # until it enters the stretch we use
                if t_vehicle < t_pass + 0.5:
                    return False
            else:  # same direction in the next lane: keep a gap ahead and behind
                gap = along[i] - s
                if -10.0 - 2.0 * max(speed[i] - ego.speed, 0.0) < gap < 12.0:
                    return False
        return True

    def _plan_emergency(self, view: WorldView, tracks) -> Swerve | None:
        s = self.ego_s
        for i, kind in enumerate(view.vehicles.kinds):
            if kind is not ActorKind.EMERGENCY:
                continue
            es, lateral = self.route.project(tracks.xy[i], hint=s - 30.0, window=90.0)
            if not (s - 80.0 < es < s - 2.0 and abs(lateral) < 2.0):
                continue
            lane = self.map.lanes[self.route.lane_at(s)]
            if lane.right is not None and self.map.lanes[lane.right].kind.value == "driving":
                shift, other = -(lane.width + self.map.lanes[lane.right].width) / 2, True
            elif lane.left is not None:
                shift, other = (lane.width + self.map.lanes[lane.left].width) / 2, True
            else:
                shift, other = -0.9, False  # no lane to give: pull over to the right in this one
            name = view.vehicles.ids[i]
            return Swerve(
                shift,
                s + 2.0,
                s + 14.0,
                1e9,
                1e9 + 1,
                "emergency",
                name,
                committed=not other,
                needs_gap=other,
                same_direction=True,
            )
        return None

    def _update_emergency(self, view: WorldView, tracks) -> None:
        """Stay aside until the emergency vehicle is past, then go back."""
        sw, s = self.swerve, self.ego_s
        if sw.b0 < 1e8:
            return
        ids = view.vehicles.ids
        passed = sw.name not in ids
        if not passed:
            es, _ = self.route.project(tracks.xy[ids.index(sw.name)], hint=s, window=90.0)
            passed = es > s + 12.0
        if passed:
            sw.b0, sw.b1 = s + 5.0, s + 17.0

    # -- the plan ------------------------------------------------------------------------------

    def _plan(self, view, target, desired, leading, cands, asked, limit_reason) -> Plan:
        ego, s = view.ego, self.ego_s
        path = self._ego_frame_path(view, swerved=True)
        shifted = self.swerve is not None and self.swerve.committed
        original = self._ego_frame_path(view, swerved=False) if shifted else path.copy()
        command = self.route.command_at(s)
        upcoming = self._upcoming_command(s)
        hz = Hazards(
            vehicle_leading=any(
                c.type == "vehicle" and not c.id.startswith(("hazard:", "yield:")) and c.gap <= 30.0
                for c in cands
            ),
            vehicle_oncoming=any(
                c.id.startswith("hazard:") and abs(c.relative_yaw) > math.pi - 0.6 for c in cands
            ),
            vehicle_crossing=any(
                c.id.startswith(("hazard:", "yield:")) and 0.5 < abs(c.relative_yaw) <= math.pi - 0.6
                for c in cands
            ),
            walker=any(c.type == "walker" for c in cands),
            red_light=any(c.type == "red_light" for c in cands),
            stop_sign=any(c.type == "stop_sign" for c in cands),
            obstacle=self.swerve is not None and self.swerve.reason == "obstacle",
            emergency=self.swerve is not None and self.swerve.reason == "emergency",
        )
        sw = self.swerve
        swerve_name = sw.name if sw is not None and sw.reason == "obstacle" else None
        waiting = sw is not None and sw.reason == "obstacle" and not sw.committed and ego.speed < 1.0
        kind = next((c.detail for c in cands if c.id == leading.id), "")
        if leading.type == "obstacle":
            kind = swerve_name or "obstacle"
        cleared = view.time - self.cleared_stop_at < 4.0 and target > ego.speed
        sentence = commentary.sentence(
            commentary.route_action(
                command, upcoming, swerve_name, waiting, sw is not None and sw.reason == "emergency"
            ),
            commentary.speed_action(ego.speed, target),
            commentary.reason(leading, kind, limit_reason if target >= desired - 0.5 else "", cleared),
        )
        changed = (
            sw is not None
            and sw.committed
            and bool(np.any(np.abs(sw.offset(np.array([s, s + 10.0, s + 20.0]))) > 0.1))
        )
        return Plan(
            path=path,
            path_original=original,
            changed_route=changed,
            target_speed=float(target),
            speed_limit=float(self.limit[self._index(s)]),
            leading=leading,
            hazards=hz,
            command=command,
            next_command=upcoming or Command.FOLLOW_LANE,
            commentary=sentence,
            route_s=float(s),
            candidates=asked,
        )

    def _upcoming_command(self, s: float) -> Command | None:
        """The next command other than follow-lane within 30 m (what a driver is about to do)."""
        i0 = self.route.index_at(s)
        i1 = self.route.index_at(s + 30.0)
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


def _conflict_boxes(ego, length, width, pad_width: float, growth: float, t):
    """An actor's box at forecast time(s) t, inflated as the horizon grows (length, width), and the
    centre distance below which it may touch the ego's padded box (both half-diagonals): shared by
    the box test and the walkers' cheap pre-test, so the pre-test stays conservative."""
    lengths = length + 0.5 + t * growth
    widths = width + 0.3 + t * growth
    reach = 0.5 * np.hypot(ego.length + 1.0, ego.width + pad_width) + 0.5 * np.hypot(lengths, widths)
    return lengths, widths, reach


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)
