"""Hazard forecasting: vehicles and walkers whose forecast boxes meet the ego's own along its path
within the horizon, walkers on a crosswalk ahead, and walkers in the ego's lane (PDM-Lite's
forecast-based hazard checks). Each becomes a candidate for the arbiter."""

from __future__ import annotations

import math

import numpy as np

from expert.arbiter import Candidate
from expert.config import HazardConfig
from expert.forecast import MIN_WALKER_SPEED, Tracks, forecast_vehicles, forecast_walkers
from expert.geometry import boxes_corners, pairwise_overlap, wrap_angle
from expert.path import DensePath
from expert.plan import LeadingType, Source
from expert.relation import ALONG_YAW
from expert.roadgraph import LaneChange, lane_changes
from expert.route import Route
from expert.swerve import Swerve
from expert.world import EgoState, Lane, RoadMap, WorldView


class HazardForecaster:
    def __init__(
        self,
        route: Route,
        roadmap: RoadMap,
        path: DensePath,
        crossings: list[tuple[float, Lane]],
        cfg: HazardConfig,
    ):
        self.route, self.path, self.cfg = route, path, cfg
        self.crossings = crossings  # (route s, crosswalk lane) of every crosswalk the route crosses
        self.times = np.arange(1, int(round(cfg.horizon / cfg.forecast_step)) + 1) * cfg.forecast_step
        self.waiting_walkers: set[str] = set()  # walkers standing still for us (see walker_hazards)
        self._track_of: tuple = (None, None)  # (view, ego_track of it)
        self.lane_changes = lane_changes(route, roadmap)

    def ego_track(
        self, view: WorldView, s: float, swerve: Swerve | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where the ego will be along its path at each forecast time (at least min_track_speed, so a
        standing ego still sees what it would drive into), the distance travelled by then, and its
        heading. Once per tick: the vehicle and the walker tests share it."""
        if self._track_of[0] is not view:
            travelled = max(view.ego.speed, self.cfg.min_track_speed) * self.times
            at = np.minimum(s + travelled, self.route.length)
            self._track_of = (view, (self.path.at(at, swerve), travelled, self.path.yaw[self.path.index(at)]))
        return self._track_of[1]

    def vehicle_hazards(
        self, view: WorldView, s: float, swerve: Swerve | None, tracks: Tracks, lead_id: str
    ) -> list[Candidate]:
        """Vehicles ahead (but the one followed, `lead_id`) whose forecast meets the ego's."""
        ego = view.ego
        idx = tracks.near(ego.x, ego.y, self.cfg.vehicle_radius)
        if len(idx) == 0:
            return []
        heading = np.array([math.cos(ego.yaw), math.sin(ego.yaw)])
        ahead = (tracks.xy[idx] - (ego.x, ego.y)) @ heading > -ego.length
        idx = idx[ahead & np.array([view.vehicles.ids[i] != lead_id for i in idx], dtype=bool)]
        if len(idx) == 0:
            return []
        cfg = self.cfg
        xy, yaw = forecast_vehicles(tracks, idx, self.times)
        first, travelled = self._conflicts(
            view, s, swerve, xy, yaw, view.vehicles.length[idx], view.vehicles.width[idx],
            cfg.vehicle_width_pad, cfg.vehicle_growth,
        )  # fmt: skip
        out = []
        for j in (first >= 0).nonzero()[0]:
            i = idx[j]
            out.append(
                Candidate(
                    LeadingType.VEHICLE,
                    view.vehicles.ids[i],
                    travelled[first[j]] - cfg.stop_short,
                    relative_yaw=float(wrap_angle(view.vehicles.yaw[i] - ego.yaw)),
                    source=Source.FORECAST,
                    detail=view.vehicles.kinds[i].value,
                )
            )
        return out

    def merge_hazards(self, view: WorldView, s: float, tracks: Tracks) -> list[Candidate]:
        """Before a route lane change (from an acceleration lane, towards an exit): vehicles behind
        or beside the ego in the lanes it moves into or across that would be closer than a safe gap
        behind it when the change is done (the ego accelerating at `merge_accel` meanwhile, but no
        faster than the slowest car ahead in those lanes, nor than the curves ahead let it be at
        the change's end: an ego slowing for an off-ramp is caught by a car it judged a gap
        ahead of) hold it before the change: each is a
        leader at the change's start moving `merge_fall_back` slower than the car (a virtual
        leader: the label's leading speed is that one), so a moving ego falls back, the car
        passes, and the ego merges behind it; a standing one stays until a gap is long enough.
        Looked at from `merge_lookahead` seconds before the change until a share `change_begun` of
        it is done (on a one-lane change, the ego not yet over the line), while it can still wait;
        the box forecast sees only what is ahead."""
        cfg, ego = self.cfg, view.ego
        change = self._change_ahead(s, ego.speed)
        if change is None:
            return []
        start, end, side, shift = change
        idx = tracks.near(ego.x, ego.y, cfg.vehicle_radius)
        if len(idx) == 0:
            return []
        heading = np.array([math.cos(ego.yaw), math.sin(ego.yaw)])
        rel = tracks.xy[idx] - (ego.x, ego.y)
        along, lateral = rel @ heading, side * (rel @ np.array([-heading[1], heading[0]]))
        rel_yaw = wrap_angle(tracks.yaw[idx] - ego.yaw)
        # Every lane the change crosses: a change across two lanes meets the far lane's cars too.
        far_side = max(cfg.change_lateral + cfg.merge_lane_width, shift + cfg.merge_lane_width / 2)
        in_lane = (lateral > cfg.change_lateral) & (lateral < far_side)
        in_lane &= np.abs(rel_yaw) < ALONG_YAW
        there = in_lane & (along < ego.length)
        if not there.any():
            return []
        speed = tracks.speed[idx] * np.cos(rel_yaw)
        d = max(end - s, 0.0)  # the ego's travel to the end of the change...
        v0 = ego.speed
        v_end = math.sqrt(v0 * v0 + 2.0 * cfg.merge_accel * d)
        v_end = min(v_end, float(self.path.envelope[self.path.index(end)]))  # ...nor than the curves allow...
        ahead = in_lane & (along >= ego.length) & (along < d + cfg.merge_ahead)
        if ahead.any():  # ...no faster than the car it will follow there...
            v_end = min(v_end, float(speed[ahead].min()))
        t_end = 2.0 * d / max(v0 + v_end, 0.1)  # ...and the time it takes
        lengths = (ego.length + view.vehicles.length[idx]) / 2
        gap_then = d - along - speed * t_end - lengths  # behind the ego's rear when it is in the lane
        need = cfg.merge_gap + cfg.merge_closing_time * np.maximum(speed - v_end, 0.0)
        return [
            Candidate(
                LeadingType.VEHICLE,
                view.vehicles.ids[idx[j]],
                max(start - s, 0.0),
                lead_speed=max(float(speed[j]) - cfg.merge_fall_back, 0.0),
                relative_yaw=float(rel_yaw[j]),
                source=Source.FORECAST,
                detail=view.vehicles.kinds[idx[j]].value,
            )
            for j in (there & (gap_then < need)).nonzero()[0]
        ]

    def _change_ahead(self, s: float, speed: float) -> LaneChange | None:
        """The route lane change the ego is about to make and can still wait for, if any."""
        cfg = self.cfg
        soon = s + max(speed, cfg.min_track_speed) * cfg.merge_lookahead
        for change in self.lane_changes:
            if change.start <= soon and s <= change.start + cfg.change_begun * (change.end - change.start):
                return change
        return None

    def walker_hazards(
        self, view: WorldView, s: float, swerve: Swerve | None, tracks: Tracks, waited: float
    ) -> list[Candidate]:
        """Walkers whose forecast meets the ego's, on a crosswalk ahead, or in the lane ahead.
        `waited`: seconds the ego has stood still."""
        cfg = self.cfg
        idx = tracks.near(view.ego.x, view.ego.y, cfg.walker_radius)
        if len(idx) == 0:
            return []
        out = self._forecast_walkers(view, s, swerve, tracks, idx, waited)
        out += self._crosswalks(view, s, tracks, idx, waited)
        out += self._in_lane(view, s, swerve, tracks, idx)
        return out

    def _forecast_walkers(
        self, view: WorldView, s: float, swerve: Swerve | None, tracks: Tracks, idx: np.ndarray, waited: float
    ) -> list[Candidate]:
        """Walkers (rows `idx`) whose forecast box meets the ego's along its path."""
        cfg, ego = self.cfg, view.ego
        # A walker who stands while we stand is waiting for us (SUMO's walkers do not step in front
        # of a car that is on their crossing): forecast standing until they move, or we both wait.
        floor = MIN_WALKER_SPEED
        has_waited = waited >= cfg.waited_for
        if has_waited or self.waiting_walkers:  # rare: skip the bookkeeping on the usual tick
            speed = tracks.speed[idx]
            ids = [view.walkers.ids[i] for i in idx]
            if has_waited:
                self.waiting_walkers |= {
                    w for w, v in zip(ids, speed, strict=True) if v < cfg.standing_walker
                }
            self.waiting_walkers = {
                w
                for w, v in zip(ids, speed, strict=True)
                if w in self.waiting_walkers and v < cfg.walking_walker
            }
            floor = np.array([0.0 if w in self.waiting_walkers else MIN_WALKER_SPEED for w in ids])
        # Only walkers who could reach the ego's track within the horizon go through the box test:
        # farther from every track point than they can walk, plus both boxes' reach, they cannot.
        ego_xy, _, _ = self.ego_track(view, s, swerve)
        horizon = float(self.times[-1])
        gap = np.hypot(
            tracks.xy[idx, None, 0] - ego_xy[None, :, 0], tracks.xy[idx, None, 1] - ego_xy[None, :, 1]
        ).min(axis=1)
        length, width = view.walkers.length[idx], view.walkers.width[idx]
        _, _, reach = self._boxes(ego, length, width, cfg.walker_width_pad, cfg.walker_growth, horizon)
        walk = np.maximum(tracks.speed[idx], MIN_WALKER_SPEED) * horizon
        may = (gap < reach + walk + cfg.reach_margin).nonzero()[0]
        if len(may) == 0:
            return []
        sub = idx[may]
        floor = floor[may] if isinstance(floor, np.ndarray) else floor
        xy, yaw = forecast_walkers(tracks, sub, self.times, floor)
        length, width = length[may], width[may]
        # A walker who waits for us stays where they are (forecast at their own, all but zero
        # speed): their box is tested with a thin pad and no growth, so the ego passes one who waits
        # beside its track (on a turn, say) rather than both waiting for good; one in its way still
        # holds it. The usual tick, nobody waiting, is one test of them all.
        groups = [(slice(None), cfg.walker_width_pad, cfg.walker_growth)]
        if isinstance(floor, np.ndarray) and (floor == 0).any():
            groups = [
                (floor > 0, cfg.walker_width_pad, cfg.walker_growth),
                (floor == 0, cfg.waiting_walker_pad, 0.0),
            ]
        out = []
        for rows, pad, growth in groups:
            first, travelled = self._conflicts(
                view, s, swerve, xy[rows], yaw[rows], length[rows], width[rows], pad, growth
            )
            out += [
                Candidate(
                    LeadingType.WALKER,
                    view.walkers.ids[sub[rows][j]],
                    travelled[first[j]] - cfg.stop_short,
                    source=Source.FORECAST,
                )  # fmt: skip
                for j in (first >= 0).nonzero()[0]
            ]
        return out

    def _crosswalks(
        self, view: WorldView, s: float, tracks: Tracks, idx: np.ndarray, waited: float
    ) -> list[Candidate]:
        """Give way at a crosswalk ahead while someone is walking on it: stop before it, never on it
        (a walker walks into a car standing on the crossing)."""
        cfg = self.cfg
        front = s + view.ego.length / 2
        out = []
        for cs, lane in self.crossings:
            edge = cs - lane.width / 2 - cfg.crosswalk_stop  # where the ego's front must stop
            if not -cfg.crosswalk_passed < edge - front < cfg.crosswalk_ahead:
                continue
            a, b = lane.centre[0], lane.centre[-1]
            ab = b - a
            length = max(float(np.hypot(*ab)), 1e-6)
            rel = tracks.xy[idx] - a
            t = np.clip(rel @ ab / length**2, 0.0, 1.0)
            dist = np.hypot(*(rel - t[:, None] * ab).T)
            along = np.abs(tracks.velocity[idx] @ (ab / length))
            using = (dist < lane.width / 2 + cfg.crosswalk_lateral) & (along > cfg.crosswalk_walking)
            # Someone standing at the kerb of it may step on as we arrive: wait for them too, unless
            # they have stood there while we waited (they are waiting for us).
            if waited < cfg.waited_for:
                at_kerb = (
                    np.minimum(np.hypot(*(tracks.xy[idx] - a).T), np.hypot(*(tracks.xy[idx] - b).T))
                    < cfg.kerb_distance
                )
                using |= at_kerb & (edge - front > cfg.kerb_min_gap)
            out += [
                Candidate(LeadingType.WALKER, view.walkers.ids[idx[j]], edge - front)
                for j in using.nonzero()[0]
            ]
        return out

    def _in_lane(
        self, view: WorldView, s: float, swerve: Swerve | None, tracks: Tracks, idx: np.ndarray
    ) -> list[Candidate]:
        """Walkers standing or walking in the lane ahead, beyond the forecast's reach (a walker
        waiting on the kerb is 1.75 m from the lane centre: not in it)."""
        cfg, ego = self.cfg, view.ego
        arc = np.arange(0.0, min(cfg.lane_ahead, self.route.length - s) + 1e-9, 1.0)
        if len(arc) < 2:
            return []
        path = self.path.at(s + arc, swerve)
        d = np.hypot(tracks.xy[idx, None, 0] - path[None, :, 0], tracks.xy[idx, None, 1] - path[None, :, 1])
        k = d.argmin(axis=1)
        inside = (d[np.arange(len(idx)), k] < ego.width / 2 + cfg.lane_margin) & (arc[k] > ego.length / 2)
        return [
            Candidate(
                LeadingType.WALKER, view.walkers.ids[idx[j]], arc[k[j]] - ego.length / 2 - cfg.lane_margin
            )
            for j in inside.nonzero()[0]
        ]

    def _conflicts(
        self, view, s, swerve, xy, yaw, length, width, pad_width: float, growth: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """First forecast time index at which each actor's box meets the ego's (or -1), and the ego's
        travel to it. Pairs whose bounding circles are apart are ruled out before the box test."""
        n, t = xy.shape[:2]
        ego = view.ego
        ego_xy, travelled, ego_yaw = self.ego_track(view, s, swerve)
        lengths, widths, reach = self._boxes(
            ego, length[:, None], width[:, None], pad_width, growth, self.times[None, :]
        )
        near = np.hypot(xy[..., 0] - ego_xy[None, :, 0], xy[..., 1] - ego_xy[None, :, 1]) < reach
        hit = np.zeros((n, t), dtype=bool)
        if near.any():
            i, k = np.nonzero(near)
            ego_boxes = boxes_corners(
                ego_xy[k],
                ego_yaw[k],
                np.full(len(k), ego.length + self.cfg.ego_length_pad),
                np.full(len(k), ego.width + pad_width),
            )
            boxes = boxes_corners(xy[i, k], yaw[i, k], lengths[i, k], widths[i, k])
            hit[i, k] = pairwise_overlap(ego_boxes, boxes)
        first = np.where(hit.any(axis=1), hit.argmax(axis=1), -1)
        return first, travelled

    def _boxes(self, ego: EgoState, length, width, pad_width: float, growth: float, t):
        """An actor's box at forecast time(s) t, inflated as the horizon grows (length, width), and
        the centre distance below which it may touch the ego's padded box (both half-diagonals):
        shared by the box test and the walkers' cheap pre-test, so the pre-test stays conservative."""
        cfg = self.cfg
        lengths = length + cfg.length_pad + t * growth
        widths = width + cfg.width_pad + t * growth
        reach = 0.5 * np.hypot(ego.length + cfg.ego_length_pad, ego.width + pad_width) + 0.5 * np.hypot(
            lengths, widths
        )
        return lengths, widths, reach
