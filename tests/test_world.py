"""The SUMO world against real SUMO: the ego's physics, our infraction checks, and traffic that
moves. Every scenario here is set up through libsumo itself, no mocks."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import EMPTY, controlled_lane, start_before_line

from datagen.worlds.events import EventKind
from datagen.worlds.sumo import EGO_ID, EgoStart
from datagen.worlds.sumo_frames import front_from_centre, yaw_from_sumo
from datagen.worlds.traffic import TrafficSpec
from expert.geometry import cross2, point_along
from expert.world import Control, LaneKind, StaticObstacle

pytestmark = pytest.mark.e2e  # every test here drives SUMO, collects or trains

FULL_BRAKE = Control(brake=1.0)


def kinds(events):
    return [e.kind for e in events]


def test_full_brake_from_10_mps_stops_within_physics(light_world):
    roadmap = light_world.map
    lane = controlled_lane(roadmap, roadmap.lane_signals)
    view = light_world.reset(ego=start_before_line(roadmap, lane, 120.0, speed=10.0), traffic=EMPTY)
    x0, y0 = view.ego.x, view.ego.y
    steps = 0
    while view.ego.speed > 0.0:
        view = light_world.step(FULL_BRAKE)
        steps += 1
    distance = np.hypot(view.ego.x - x0, view.ego.y - y0)
    a = light_world.vehicle_params.max_brake
    physics = 10.0**2 / (2 * a)  # 6.25 m at 8 m/s²; rolling resistance only shortens it
    assert physics * 0.97 <= distance <= physics + 1e-6
    assert steps == pytest.approx(10.0 / a / light_world.dt, abs=1)
    for _ in range(20):  # standing still under the brake: no creeping, no reversing
        view = light_world.step(FULL_BRAKE)
    assert view.ego.speed == 0.0 and np.hypot(view.ego.x - x0, view.ego.y - y0) == pytest.approx(distance)


def test_ego_pose_reaches_sumo_at_the_front_bumper(light_world):
    roadmap = light_world.map
    lane = controlled_lane(roadmap, roadmap.lane_signals)
    view = light_world.reset(ego=start_before_line(roadmap, lane, 120.0, speed=8.0), traffic=EMPTY)
    for _ in range(10):
        view = light_world.step(Control(throttle=0.3, steer=0.05))
    fx, fy = light_world.sim.vehicle.getPosition(EGO_ID)
    ex, ey = front_from_centre(view.ego.x, view.ego.y, view.ego.yaw, view.ego.length)
    assert (fx, fy) == pytest.approx((ex, ey), abs=1e-6)
    assert yaw_from_sumo(light_world.sim.vehicle.getAngle(EGO_ID)) == pytest.approx(view.ego.yaw, abs=1e-6)


def test_driving_into_a_stopped_vehicle_is_one_collision_and_stops_the_ego(light_world):
    """The ego's answer to an impact: it stands where it was before the tick that drove it into the
    car, and pushing on against it counts no second collision (the same car within 5 s, and within
    5 m of the first). Before, the ego drove through and out the other side."""
    roadmap = light_world.map
    lane_id = controlled_lane(roadmap, roadmap.lane_signals)
    lane = roadmap.lanes[lane_id]
    start = EgoStart(route=(lane.road,), lane=lane_id, s=20.0, speed=6.0)
    light_world.reset(ego=start, traffic=EMPTY)
    sim = light_world.sim
    sim.route.add("blocker_route", [lane.road])
    sim.vehicle.add("blocker", "blocker_route", departLane=str(lane.index), departPos="70", departSpeed="0")
    sim.vehicle.setSpeed("blocker", 0.0)
    gaps, speeds = [], []
    for _ in range(300):
        view = light_world.step(Control(throttle=0.3))
        if "blocker" not in view.vehicles.ids:
            continue
        b = view.vehicles[view.vehicles.index("blocker")]
        heading = np.array([np.cos(view.ego.yaw), np.sin(view.ego.yaw)])
        rear = np.array([b.x, b.y]) - heading * b.length / 2
        front = np.array([view.ego.x, view.ego.y]) + heading * view.ego.length / 2
        gaps.append(float((rear - front) @ heading))
        speeds.append(view.ego.speed)
    collisions = [e for e in light_world.events if e.kind is EventKind.COLLISION_VEHICLE]
    assert len(collisions) == 1 and collisions[0].other == "blocker", light_world.events
    assert min(gaps) > -1.0  # never through it: at most one tick's travel short of touching
    assert max(speeds[-100:]) < 0.5  # held at it, however hard it pushes


def test_driving_off_the_road_is_no_collision(light_world):
    """Onto the kerb and the sidewalk: outside route lanes (datagen.monitor), not a layout
    collision, which is hitting a static object (Leaderboard 2.0). Before, it was x0.65."""
    roadmap = light_world.map
    lane_id = controlled_lane(roadmap, roadmap.lane_signals)
    light_world.reset(ego=start_before_line(roadmap, lane_id, 150.0, speed=6.0), traffic=EMPTY)
    for _ in range(20):
        light_world.step(Control(throttle=0.1))
    left_at, inside = None, []
    for _ in range(60):  # steer right, onto the sidewalk (and on into the scenery beyond)
        view = light_world.step(Control(throttle=0.1, steer=-0.4))
        off = not light_world.monitor.drivable.covers(np.array([[view.ego.x, view.ego.y]]), near=True)
        left_at = view.step if off and left_at is None else left_at
        inside += light_world.monitor.scenery.touching(view.ego.corners(), view.ego.x, view.ego.y)
    assert left_at is not None
    # Nothing when it left the road; what it hits beyond is scenery: a layout collision.
    assert all(e.step > left_at and e.kind is EventKind.COLLISION_LAYOUT for e in light_world.events)
    assert all(e.other.startswith("scenery.") for e in light_world.events)
    # Held at what it hit, not through it: the ego's box never ends a tick inside scenery.
    assert light_world.events and inside == []


@pytest.mark.parametrize("state, expect", [("r", [EventKind.RED_LIGHT]), ("G", [])])
def test_crossing_the_stop_line_on_red_is_reported(light_world, state, expect):
    roadmap = light_world.map
    lane_id = controlled_lane(roadmap, roadmap.lane_signals)
    light_id, _ = roadmap.lane_signals[lane_id]
    view = light_world.reset(ego=start_before_line(roadmap, lane_id, 40.0, speed=8.0), traffic=EMPTY)
    tl = light_world.sim.trafficlight
    tl.setRedYellowGreenState(light_id, state * len(tl.getRedYellowGreenState(light_id)))
    for _ in range(160):  # 8 s at ~8 m/s: well over the line and through the junction
        view = light_world.step(Control(throttle=0.15))
    assert kinds(light_world.events) == expect
    if expect:
        event = light_world.events[0]
        assert event.other == light_id
        line = roadmap.stop_line(lane_id)
        mid = np.add(line.a, line.b) / 2
        # Reported on the tick the tail crossed (RunningRedLightTest's tail point, 0.8 of the half
        # length behind the centre): the centre is that far past the line, plus up to a tick's
        # travel (0.4 m at 8 m/s). Before, the front: the centre half a car short of the line.
        d = np.array([np.cos(view.ego.yaw), np.sin(view.ego.yaw)])
        past = float((np.array([event.x, event.y]) - mid) @ d)
        assert 0.8 * view.ego.length / 2 <= past <= 0.8 * view.ego.length / 2 + 0.45


def _approach_stop(world, lane_id: str, stop_front_m: float | None):
    """Roll up to a stop line at about 3 m/s; with `stop_front_m`, brake to a full stop (held a
    second) with the front that far before the line, then drive over it."""
    roadmap = world.map
    line = roadmap.stop_line(lane_id)
    mid = np.add(line.a, line.b) / 2
    view = world.reset(ego=start_before_line(roadmap, lane_id, 30.0, speed=2.0), traffic=EMPTY)
    held = 0
    for _ in range(600):
        heading = np.array([np.cos(view.ego.yaw), np.sin(view.ego.yaw)])
        front = np.array([view.ego.x, view.ego.y]) + heading * view.ego.length / 2
        to_line = (mid - front) @ heading
        braking = stop_front_m is not None and held < 20 and to_line < stop_front_m + 0.5  # ~0.5 m to stop
        held += braking and view.ego.speed == 0.0
        view = world.step(FULL_BRAKE if braking else Control(throttle=0.05))
    return world.events


def test_running_a_stop_sign_is_reported_and_a_full_stop_is_not(stop_world):
    roadmap = stop_world.map
    lane_id = controlled_lane(roadmap, roadmap.lane_stop_signs)
    events = _approach_stop(stop_world, lane_id, None)
    assert kinds(events) == [EventKind.STOP_SIGN] and events[0].other == roadmap.lane_stop_signs[lane_id].id
    assert kinds(_approach_stop(stop_world, lane_id, 1.5)) == []


def test_the_stop_must_be_made_in_the_signs_zone(stop_world):
    """A full stop with the front 5 m before the line (the centre 7.35 m) is outside the sign's zone
    (the centre within 5.5 m, RunningStopTest's trigger volume and 4 m look-ahead): crossing after it
    runs the sign. The old zone (the front within 8 m) took it."""
    roadmap = stop_world.map
    lane_id = controlled_lane(roadmap, roadmap.lane_stop_signs)
    assert kinds(_approach_stop(stop_world, lane_id, 5.0)) == [EventKind.STOP_SIGN]


def test_hitting_a_static_obstacle_is_one_layout_collision(light_world):
    roadmap = light_world.map
    lane_id = controlled_lane(roadmap, roadmap.lane_signals)
    lane = roadmap.lanes[lane_id]
    light_world.reset(ego=EgoStart(route=(lane.road,), lane=lane_id, s=20.0, speed=5.0), traffic=EMPTY)
    (x, y), yaw = point_along(lane.centre, 45.0)
    light_world.add_obstacle(StaticObstacle("cone.0", "cone", float(x), float(y), yaw, 0.4, 0.4, 0.7))
    for _ in range(120):
        view = light_world.step(Control(throttle=0.1))
    assert [(e.kind, e.other, e.detail) for e in light_world.events] == [
        (EventKind.COLLISION_LAYOUT, "cone.0", "cone")
    ]
    # It stands before the cone, pushing: it does not drive through (45 m less half a car and cone).
    along = (np.array([view.ego.x, view.ego.y]) - (x, y)) @ (np.cos(yaw), np.sin(yaw))
    assert -view.ego.length / 2 - 0.2 - 0.5 < along < -view.ego.length / 2 - 0.2 + 0.01


def test_background_traffic_and_pedestrians_move_and_lights_cycle(light_world):
    view = light_world.reset(seed=3, traffic=TrafficSpec(vehicles=40, walkers=30))
    crossings = {lane.id for lane in light_world.map.lanes.values() if lane.kind is LaneKind.CROSSING}
    on_crossing = set()
    first = {
        "v": dict(zip(view.vehicles.ids, view.vehicles.xy, strict=True)),
        "w": dict(zip(view.walkers.ids, view.walkers.xy, strict=True)),
    }
    initial_signals = dict(view.signals)
    changed = set()
    for step in range(1, 1801):
        view = light_world.step()
        changed |= {t for t, s in view.signals.items() if s != initial_signals[t]}
        if step % 10 == 0:
            on_crossing |= {p for p in view.walkers.ids if light_world.sim.person.getLaneID(p) in crossings}
        if step == 200:
            moved_v = [
                np.hypot(*(xy - first["v"][i]))
                for i, xy in zip(view.vehicles.ids, view.vehicles.xy, strict=True)
                if i in first["v"]
            ]
            moved_w = [
                np.hypot(*(xy - first["w"][i]))
                for i, xy in zip(view.walkers.ids, view.walkers.xy, strict=True)
                if i in first["w"]
            ]
            assert len(moved_v) > 20 and np.mean(moved_v) > 20.0  # 10 s of town traffic
            assert len(moved_w) > 20 and np.mean(moved_w) > 5.0  # 10 s of walking
    assert changed == set(light_world.map.traffic_lights)  # every light changed within 90 s
    assert len(on_crossing) >= 3  # walkers go over the crossings, not only along sidewalks
    assert len(view.vehicles) >= 35  # the population is kept up as vehicles arrive


def test_actor_positions_are_footprint_centres_on_their_lanes(light_world):
    view = light_world.reset(seed=4, traffic=TrafficSpec(vehicles=40, walkers=0))
    for _ in range(100):
        view = light_world.step()
    sim, checked = light_world.sim, 0
    for actor in view.vehicles:
        lane_id = sim.vehicle.getLaneID(actor.id)
        lane = light_world.map.lanes.get(lane_id)
        if lane is None or lane.junction or sim.vehicle.getLanePosition(actor.id) < actor.length + 1:
            continue
        front = np.array(sim.vehicle.getPosition(actor.id))
        heading = np.array([np.cos(actor.yaw), np.sin(actor.yaw)])
        assert np.allclose(np.array([actor.x, actor.y]) + heading * actor.length / 2, front, atol=1e-6)
        seg = lane.centre[-1] - lane.centre[0]
        lateral = cross2(seg / np.linalg.norm(seg), np.array([actor.x, actor.y]) - lane.centre[0])
        assert abs(lateral) < 0.3  # the centre, not the bumper, lies on the lane's centre line
        checked += 1
    assert checked > 10


def test_vehicle_accelerations_are_sumos_own(light_world):
    """Worked out from speeds while the same vehicles stay (SUMO's is exactly (v - v_prev) / dt);
    read from SUMO when vehicles come and go. Both must give SUMO's figure, braking ones included."""
    light_world.reset(seed=5, traffic=TrafficSpec(vehicles=40, walkers=0))
    compared = braking = 0
    for _ in range(300):
        view = light_world.step()
        truth = np.array([light_world.sim.vehicle.getAcceleration(i) for i in view.vehicles.ids])
        assert np.array_equal(view.vehicles.accel, truth)
        compared += len(truth)
        braking += int((truth < -0.5).sum())
    assert compared > 10_000 and braking > 100


def test_same_seed_same_traffic(light_world):
    runs = []
    for _ in range(2):
        view = light_world.reset(seed=9, traffic=TrafficSpec(vehicles=30, walkers=20))
        for _ in range(100):
            view = light_world.step()
        runs.append((view.vehicles.ids, view.vehicles.xy.copy(), view.walkers.ids, view.walkers.xy.copy()))
    assert runs[0][0] == runs[1][0] and np.array_equal(runs[0][1], runs[1][1])
    assert runs[0][2] == runs[1][2] and np.array_equal(runs[0][3], runs[1][3])
