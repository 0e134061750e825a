"""Every tunable of the expert, grouped by the part of it that reads them.

Values are PDM-Lite's where it has one (noted), else chosen on the scenario routes; distances are
metres, speeds m/s, times seconds. `ExpertConfig()` is the expert the datasets are collected with.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from expert.relation import ALONG_YAW, RelationRule


@dataclass(frozen=True)
class SpeedConfig:
    """The desired speed before any object is considered (expert/driver.py)."""

    speed_factor: float = 0.72  # of the speed limit
    max_speed: float = 20.0  # 72 km/h
    default_limit: float = 13.9  # until the route reaches a lane that carries a limit
    junction_speed: float = 64 / 3.6  # within junction_distance of a junction
    junction_distance: float = 30.0
    lateral_accel: float = 2.0  # m/s², bounds the speed in curves
    curve_decel: float = 1.5  # m/s², the braking towards a curve's speed the look-ahead allows
    curve_lookahead: float = 20.0  # curves this far beyond the braking distance count...
    max_curve_lookahead: float = 80.0  # ...up to this far


@dataclass(frozen=True)
class PerceptionConfig:
    """What the expert sees of other road users, and the filters that track them (forecast.py)."""

    observation_noise: float = 0.0  # metres of Gaussian noise on other actors' positions (0: exact)
    yaw_noise: float = 0.0  # radians of noise on their headings
    seed: int = 0
    min_position_noise: float = 0.05  # the filters assume at least this much noise
    vehicle_accel_noise: float = 3.0  # m/s², the vehicle filter's process noise
    walker_accel_noise: float = 1.0
    min_vehicle_yaw_noise: float = 0.02  # rad
    min_walker_yaw_noise: float = 0.05


@dataclass(frozen=True)
class LeadingConfig:
    """The vehicle ahead on the path, followed by the IDM (expert/driver.py)."""

    range: float = 80.0
    search_margin: float = 10.0  # vehicles this much farther away than the range are looked at
    lateral: float = 2.5  # its centre this close to the path
    heading: float = ALONG_YAW  # and heading this close to the path's (the labels' rule too)
    min_arc: float = 0.5  # nearest to the path further ahead than this (not beside the ego)


@dataclass(frozen=True)
class HazardConfig:
    """Forecast conflicts with vehicles and walkers, crosswalks, walkers in the lane (hazards.py)."""

    horizon: float = 2.0  # seconds of forecast
    forecast_step: float = 0.1
    vehicle_radius: float = 50.0  # vehicles this close are forecast
    walker_radius: float = 40.0
    min_track_speed: float = 2.0  # the ego's own forecast moves at least this fast
    ego_length_pad: float = 1.0  # the ego's box in the test is this much longer...
    vehicle_width_pad: float = 0.4  # ...and this much wider, against vehicles
    walker_width_pad: float = 0.6  # ...against walkers
    length_pad: float = 0.5  # the other actor's box is this much longer...
    width_pad: float = 0.3  # ...and wider...
    vehicle_growth: float = 0.5  # ...and grows this much per second of horizon
    walker_growth: float = 0.2
    stop_short: float = 1.0  # stop this far short of where the ego's track meets a conflict
    # Before a lane change on the route (hazards.merge_hazards): vehicles in the lanes moved into
    # or across, offset `change_lateral` to the change's shift plus half a `merge_lane_width` (at
    # least `change_lateral + merge_lane_width`) beside the ego, from `merge_lookahead`
    # seconds before the change until a share `change_begun` of it is done (on a one-lane change,
    # the ego's side still short of the lane line); the ego is taken to accelerate at `merge_accel`
    # through the change, and must end it `merge_gap` metres ahead of them, plus
    # `merge_closing_time` seconds of whatever speed they still close in at.
    merge_lookahead: float = 3.0
    change_begun: float = 0.3
    change_lateral: float = 1.5
    merge_lane_width: float = 3.5
    merge_accel: float = 2.0
    merge_ahead: float = 30.0  # a car this far past the change's end in that lane caps the ego's speed
    merge_gap: float = 4.0
    merge_closing_time: float = 1.5
    merge_fall_back: float = 3.0  # a car held for is a leader at the change's start this much slower than it
    reach_margin: float = 1.0  # the walkers' cheap pre-test keeps this margin
    waited_for: float = 4.0  # a walker who stood still this long while we stood waits for us
    standing_walker: float = 0.1  # m/s: a walker slower than this stands...
    walking_walker: float = 0.3  # ...and one faster than this has moved on
    waiting_walker_pad: float = 0.4  # the ego's box is this much wider against a walker who waits for it
    lane_ahead: float = 30.0  # walkers in the ego's lane this far ahead...
    lane_margin: float = 0.3  # ...within its half width plus this
    crosswalk_stop: float = 1.0  # the front stops this far before a crosswalk's edge
    crosswalk_passed: float = 0.5  # a crosswalk whose stop point is this far behind the front is left
    crosswalk_ahead: float = 25.0  # crosswalks this far ahead are watched
    crosswalk_lateral: float = 0.8  # a walker within its half width plus this is on it...
    crosswalk_walking: float = 0.3  # ...when walking along it faster than this
    kerb_distance: float = 1.5  # a walker this close to either end stands at its kerb...
    kerb_min_gap: float = 3.0  # ...and counts while the ego is further than this from stopping


@dataclass(frozen=True)
class JunctionConfig:
    """Lights, stop signs and right of way (junctions.py)."""

    signal_lookahead: float = 100.0
    stop_lookahead: float = 60.0
    yield_lookahead: float = 40.0
    past_line: float = 0.5  # the front this far past the stop line: over it, go on
    stopped_speed: float = 0.05  # m/s: standing at a stop line
    # A stop counts with the front within this of the line: the centre within the sign's zone
    # (datagen.worlds.events, RunningStopTest); farther back, stop again at the line.
    stop_zone: float = 3.1
    min_stop: float = 0.5  # seconds standing at the line before going
    same_time: float = 0.2  # seconds: stops this close together count as simultaneous
    giving_way: float = 4.0  # an earlier car still standing this long after we stopped gives way
    queue_before: float = 9.0  # a car standing this far before a stop line...
    queue_after: float = 1.0  # ...to this far after it...
    queue_lateral: float = 4.0  # ...this close to its lane...
    queue_speed: float = 0.5  # ...and slower than this waits at it
    clear_margin: float = 1.0  # beyond the junction's radius
    busy_speed: float = 0.3  # a car in the junction faster than this, heading in, makes it busy
    # Time to get through the conflict area: cross fraction * (the passage left) + extra metres,
    # at least at crossing_speed, or from standing at start_accel; plus a margin, which shrinks
    # after `patience` seconds of waiting (a driver takes a smaller gap then, as PDM-Lite pushes on).
    cross_fraction: float = 0.7
    cross_extra: float = 3.0
    crossing_speed: float = 4.0
    start_accel: float = 2.5
    gap_margin: float = 1.5
    patient_gap_margin: float = 0.5
    patience: float = 10.0
    approach_range: float = 70.0  # priority traffic: cars this far before their stop line...
    approach_past: float = 2.0  # ...to this far past it...
    approach_lateral: float = 5.0  # ...this close to their lane...
    approach_speed: float = 0.5  # ...moving towards it faster than this
    cleared_for: float = 4.0  # the commentary says the stop sign is cleared for this long


@dataclass(frozen=True)
class SwerveConfig:
    """Going around obstacles and aside for emergency vehicles (swerve.py)."""

    pass_speed: float = 40 / 3.6  # going around an obstacle into the next lane (PDM-Lite: <= 50 km/h)
    two_way_pass_speed: float = 30 / 3.6  # going around it through the oncoming lane
    door_pass_speed: float = 30 / 3.6  # past an opening door (PDM-Lite: <= 40 km/h)
    creep_speed: float = 2.5  # steering out from close behind an obstacle...
    creep_ramp: float = 6.0  # ...over a ramp shorter than this
    lookahead: float = 110.0  # obstacles this far ahead are planned around
    behind: float = 2.0  # and this far behind the ego
    project_ahead: float = 50.0  # an obstacle's route position is searched around this far ahead...
    project_window: float = 70.0  # ...within this window
    clearance: float = 0.3  # an obstacle within the ego's half width plus this blocks the lane
    slow_rider: float = 4.0  # bicycles slower than this (m/s)...
    rider_edge: float = 0.5  # ...and this far off the lane's centre line are passed like obstacles
    join_gap: float = 15.0  # obstacles closer together than this are one site
    side_room: float = 0.8  # pass with this much room beside it
    ramp: float = 8.0  # the shortest ramp out and back in...
    site_ramp: float = 10.5  # ...around a construction site (cones, barriers)...
    ramp_time: float = 1.2  # ...and at speed, this many seconds of driving (at least min_ramp_speed)
    min_ramp_speed: float = 6.0
    lane_reach: float = 0.2  # a shift beyond the lane's half width plus this reaches the next lane
    overhang: float = 0.5  # in a one-lane road, shift at most the lane's width plus this
    end_margin: float = 1.5  # out of the lane this far before the site, back this far after it
    wait_back: float = 6.0  # wait this far behind the site for a gap
    decide_at: float = 5.0  # decide whether to go this far before the ramp
    min_steer_out: float = 3.0  # starting late: steer out over at least this much
    site_continues: float = 10.0  # more obstacles this close past the planned end extend the pass
    done_margin: float = 1.0  # the swerve ends this far past its ramp back
    # The pass is clear when nobody in the lane it moves into (within `lane_tolerance` of the
    # shift) comes into the stretch before the ego is back in lane `back_in` past the site,
    # accelerating at `pass_accel` to two_way_pass_speed (margins `pass_margin`, `oncoming_margin`),
    # and no car in the same direction is within [-gap_behind - closing_time * closing speed, gap_ahead].
    lane_tolerance: float = 2.2
    pass_accel: float = 2.5
    back_in: float = 10.0
    pass_margin: float = 0.2
    oncoming_margin: float = 0.5
    behind_ego: float = 5.0  # oncoming cars this far behind the ego are past it
    gap_behind: float = 10.0
    closing_time: float = 2.0
    gap_ahead: float = 12.0
    pass_hint: float = 40.0  # other vehicles' route positions are searched around this far ahead...
    pass_window: float = 200.0  # ...within this window
    # Emergency vehicles: one within `emergency_range` behind (at least `emergency_min`) and
    # `emergency_lateral` of the route; move aside over [aside_start, aside_end] ahead; with no lane
    # to give, pull over `pull_over` to the right in this one; go back over [return_start,
    # return_end] ahead once it is `passed_ahead` past the ego (searched within `emergency_window`).
    emergency_factor: float = 0.5  # of the desired speed while the emergency vehicle goes past
    emergency_range: float = 80.0
    emergency_min: float = 2.0
    emergency_lateral: float = 2.0
    emergency_hint: float = 30.0
    emergency_window: float = 90.0
    aside_start: float = 2.0
    aside_end: float = 14.0
    pull_over: float = 0.9
    passed_ahead: float = 12.0
    return_start: float = 5.0
    return_end: float = 17.0
    # Oncoming cars over the centre line (InvadingTurn): one heading within `invading_heading` of
    # straight at the ego, up to `invading_range` ahead, its side between `invading_min` and
    # `invading_depth` inside the ego's lane: keep right (over the aside ramp) to leave
    # `invading_room` beside it, at most to `kerb_room` inside the lane's right edge, at
    # `invading_factor` of the desired speed; back over the return ramp once none has been ahead
    # for `invading_hold` seconds.
    invading_range: float = 60.0
    invading_heading: float = 2.6  # radians off the ego's heading (150 degrees)
    invading_min: float = 0.05
    invading_depth: float = 1.2
    invading_room: float = 0.8
    kerb_room: float = 0.2
    invading_factor: float = 0.7
    invading_hold: float = 3.0


@dataclass(frozen=True)
class ExpertConfig:
    speed: SpeedConfig = field(default_factory=SpeedConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    leading: LeadingConfig = field(default_factory=LeadingConfig)
    hazards: HazardConfig = field(default_factory=HazardConfig)
    junctions: JunctionConfig = field(default_factory=JunctionConfig)
    swerve: SwerveConfig = field(default_factory=SwerveConfig)
    relation: RelationRule = field(default_factory=RelationRule)  # the hazard flags' rule (labels)
    control_path: float = 15.0  # the controllers steer along this much of the path ahead
    standing_speed: float = 0.1  # below this the ego stands (waiting, stuck)
    stuck_ticks: int = 170  # standing this long for a forecast conflict: push on...
    push_on: float = 2.0  # ...ignoring forecast conflicts and right of way for this many seconds
    stuck_on_speed: float = 1.0  # a forecast conflict counts towards stuck_ticks while its car is slower
    reason_margin: float = 0.5  # the commentary gives the limit's reason within this of the desired speed
    waiting_speed: float = 1.0  # below this, held behind an obstacle, the commentary says it waits
    changed_route: float = 0.1  # a committed swerve shifting the path more than this: changed_route
