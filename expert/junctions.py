"""Junction rules: traffic lights, stop signs (a small state machine per sign the route passes) and
right of way, each proposing the stop line as a candidate while the ego must wait there."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from expert.arbiter import Candidate
from expert.config import JunctionConfig
from expert.forecast import Tracks
from expert.geometry import wrap_angle
from expert.idm import comfortable_decel
from expert.path import DensePath
from expert.plan import LeadingType, Source
from expert.roadgraph import approaches
from expert.route import JunctionPassage, Route, junction_passages
from expert.world import RoadMap, Signal, WorldView


class StopPhase(Enum):
    APPROACH = "approach"  # not yet stopped at the line
    STOPPED = "stopped"  # standing at the line, waiting for its turn and a clear junction
    CLEARED = "cleared"  # has stopped and may go (a minor-road stop still yields to priority traffic)


@dataclass
class StopState:
    """The ego at one stop sign: its phase, and since when (the time it stopped, once stopped)."""

    phase: StopPhase = StopPhase.APPROACH
    since: float = 0.0


class JunctionRules:
    def __init__(self, route: Route, roadmap: RoadMap, cfg: JunctionConfig, path: DensePath) -> None:
        self.map, self.cfg = roadmap, cfg
        self.passages = junction_passages(route, roadmap)
        # The speed the ego can hold through each passage (a tight turn is slower than
        # crossing_speed): the time it needs to cross is worked out at no more than this. It is the
        # curve speed of the passage's mean curvature, not the slowest point's: a junction lane's
        # few shape points put the turn's heading change in kinks, whose local curve speed (under
        # 3 m/s on a left turn the ego takes at 4-5) made every gap look too short to cross in.
        self.turn_speed = {}
        for p in self.passages:
            v = path.v_curve[path.index(np.arange(p.s_in, p.s_out + 1e-9, 0.5))]
            self.turn_speed[p.s_in] = float(1.0 / np.sqrt(np.mean(v**-2.0)))
        self._approaches = {p.junction: approaches(roadmap, p.junction) for p in self.passages}
        self.stops: dict[int, StopState] = {}  # passage index -> the ego at its stop sign
        self.stop_queue: dict[str, dict[str, float]] = {}  # junction -> vehicle -> when it stopped at a line
        self.cleared_stop_at = -math.inf  # when the ego last cleared a stop sign

    def _next_passages(self, s: float, lookahead: float) -> list[tuple[int, JunctionPassage]]:
        return [(k, p) for k, p in enumerate(self.passages) if p.s_out > s and p.s_in - s < lookahead]

    def signals(self, view: WorldView, s: float) -> list[Candidate]:
        """Stop for the next light while it is red, or yellow with room to stop comfortably."""
        cfg, ego = self.cfg, view.ego
        front = s + ego.length / 2
        for _, p in self._next_passages(s, cfg.signal_lookahead):
            if p.entry_lane not in self.map.lane_signals:
                continue
            gap = p.s_in - front
            if gap < -cfg.past_line:
                return []  # already over the line: go on
            signal = view.lane_signal(p.entry_lane, self.map.lanes[p.exit_lane].road)
            light_id, _ = self.map.lane_signals[p.entry_lane]
            if signal is Signal.RED:
                return [Candidate(LeadingType.RED_LIGHT, light_id, gap)]
            if signal is Signal.YELLOW and ego.speed**2 / (2 * max(gap, 0.1)) <= comfortable_decel(ego.speed):
                return [Candidate(LeadingType.RED_LIGHT, light_id, gap, detail="yellow")]
            return []
        return []

    def stop_signs(self, view: WorldView, s: float, tracks: Tracks, waited: float) -> list[Candidate]:
        """Stop at the next stop sign's line, then go in all-way order once the junction is clear."""
        cfg, ego = self.cfg, view.ego
        front = s + ego.length / 2
        for k, p in self._next_passages(s, cfg.stop_lookahead):
            sign = self.map.lane_stop_signs.get(p.entry_lane)
            if sign is None:
                continue
            gap = p.s_in - front
            state = self.stops.setdefault(k, StopState())
            self._queue_at_stop_lines(view, tracks, p.junction)
            if state.phase is StopPhase.APPROACH:
                if ego.speed < cfg.stopped_speed and gap < cfg.stop_zone:
                    state.phase, state.since = StopPhase.STOPPED, view.time
                elif gap < -cfg.past_line:
                    return []  # over the line without stopping: nothing left to do
                return [Candidate(LeadingType.STOP_SIGN, sign.id, gap)]
            if state.phase is StopPhase.STOPPED:
                if view.time - state.since >= cfg.min_stop and self._our_turn(view, state, p.junction):
                    if self._junction_clear(view, s, tracks, p, waited):
                        state.phase, state.since = StopPhase.CLEARED, view.time
                        self.cleared_stop_at = view.time
                        return []
                return [Candidate(LeadingType.STOP_SIGN, sign.id, gap)]
            return []
        return []

    def _our_turn(self, view: WorldView, state: StopState, junction: str) -> bool:
        """All-way order: who stopped first goes first. A car that stopped earlier but still stands
        `giving_way` seconds after we stopped is giving way to us (SUMO's drivers do): then go."""
        cfg = self.cfg
        if view.time - state.since >= cfg.giving_way:
            return True
        queue = self.stop_queue.get(junction, {})
        return not any(t < state.since - cfg.same_time for t in queue.values())

    def _queue_at_stop_lines(self, view: WorldView, tracks: Tracks, junction: str) -> None:
        """Remember when other vehicles came to a halt at this junction's stop lines (all-way order)."""
        cfg = self.cfg
        queue = self.stop_queue.setdefault(junction, {})
        present = set()
        for a in self._approaches[junction].values():
            rel = tracks.xy - a.end
            along = rel @ a.heading
            lateral = np.abs(rel[:, 0] * a.heading[1] - rel[:, 1] * a.heading[0])
            waiting = (
                (along > -cfg.queue_before)
                & (along < cfg.queue_after)
                & (lateral < cfg.queue_lateral)
                & (tracks.speed < cfg.queue_speed)
            )
            for i in waiting.nonzero()[0]:
                vid = view.vehicles.ids[i]
                present.add(vid)
                queue.setdefault(vid, view.time)
        for vid in [v for v in queue if v not in present]:
            del queue[vid]

    def _junction_clear(
        self, view: WorldView, s: float, tracks: Tracks, p: JunctionPassage, waited: float
    ) -> bool:
        """Nobody moving into the junction, and no priority traffic about to arrive."""
        cfg = self.cfg
        junction = self.map.junctions.get(p.junction)
        if junction is None or len(tracks.ids) == 0:
            return True
        radius = float(np.max(np.hypot(*(junction.polygon - junction.centre).T))) + cfg.clear_margin
        to_centre = np.asarray(junction.centre) - tracks.xy
        inside = np.hypot(*to_centre.T) < radius
        entering = np.einsum("nd,nd->n", tracks.velocity, to_centre) > 0  # not already on its way out
        busy = inside & (tracks.speed > cfg.busy_speed) & entering
        return not busy.any() and not self._priority_traffic(view, s, tracks, p, waited)

    def _priority_traffic(
        self, view: WorldView, s: float, tracks: Tracks, p: JunctionPassage, waited: float
    ) -> list[int]:
        """Vehicles with right of way over the ego's movement that would reach the junction before the
        ego has crossed it."""
        cfg = self.cfg
        junction = self.map.junctions.get(p.junction)
        if junction is None or len(tracks.ids) == 0:
            return []
        ego_road = self.map.lanes[p.entry_lane].road
        distance = cfg.cross_fraction * (p.s_out - s) + cfg.cross_extra
        margin = cfg.gap_margin if waited < cfg.patience else cfg.patient_gap_margin
        speed = min(max(view.ego.speed, cfg.crossing_speed), self.turn_speed[p.s_in])
        t_clear = max(distance / speed, math.sqrt(2 * distance / cfg.start_accel)) + margin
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
            facing = (tracks.velocity @ a.heading) > cfg.approach_speed
            coming = (
                (along < cfg.approach_past) & (along > -cfg.approach_range) & (lateral < cfg.approach_lateral)
            )
            t_arrive = -along / np.maximum(tracks.speed, 0.1)
            out += (coming & facing & (t_arrive < t_clear)).nonzero()[0].tolist()
        return out

    def yield_to(self, view: WorldView, s: float, tracks: Tracks, waited: float) -> list[Candidate]:
        """Give way where the ego's movement must yield (minor road, permissive green, after a
        minor-road stop): wait at the line for the first vehicle with priority."""
        cfg = self.cfg
        front = s + view.ego.length / 2
        for k, p in self._next_passages(s, cfg.yield_lookahead):
            gap = p.s_in - front
            if gap < -cfg.past_line:
                return []
            via = self.map.lanes[p.via_lane]
            sign = self.map.lane_stop_signs.get(p.entry_lane)
            signal = view.lane_signal(p.entry_lane, self.map.lanes[p.exit_lane].road)
            must = (via.must_yield and sign is None) or signal is Signal.GREEN
            if sign is not None and k in self.stops and self.stops[k].phase is StopPhase.CLEARED:
                must = not sign.all_way  # a minor-road stop: yield after stopping
            if not must:
                return []
            conflicts = self._priority_traffic(view, s, tracks, p, waited)
            if not conflicts:
                return []
            i = conflicts[0]
            return [
                Candidate(
                    LeadingType.VEHICLE,
                    view.vehicles.ids[i],
                    gap,
                    relative_yaw=float(wrap_angle(view.vehicles.yaw[i] - view.ego.yaw)),
                    source=Source.PRIORITY,
                    detail=view.vehicles.kinds[i].value,
                    gap_rule=LeadingType.RED_LIGHT,  # wait at the line as at a red light
                )
            ]
        return []
