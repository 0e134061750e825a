"""The expert's parts on their own: IDM, box overlap, tracking and forecasting, the controllers,
and the leaderboard scoring, each against values worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from datagen.scoring import Infraction, score_route, summarise
from datagen.worlds.ego import EgoVehicle, VehicleParams
from expert.controllers import LateralController, LongitudinalController
from expert.forecast import Tracker, forecast_vehicles, forecast_walkers
from expert.geometry import box_corners, pairwise_overlap
from expert.idm import MAX_ACCEL, idm_acceleration, idm_target_speed
from expert.world import ActorKind, Actors, Control


def test_idm_free_road_and_following_by_hand():
    # Free road at half the desired speed: a = a_max (1 - 0.5^4).
    assert idm_acceleration(5.0, 10.0, None, 0.0, 4.0, 0.25) == pytest.approx(MAX_ACCEL * (1 - 0.5**4))
    # Following at 10 m/s, leader 8 m/s, gap 20 m, s0 4, T 0.25, b 3.72 (above 6.02 m/s):
    s_star = 4.0 + 10 * 0.25 + 10 * 2 / (2 * math.sqrt(MAX_ACCEL * 3.72))
    expected = MAX_ACCEL * (1 - (10 / 12) ** 4 - (s_star / 20) ** 2)
    assert idm_acceleration(10.0, 12.0, 20.0, 8.0, 4.0, 0.25) == pytest.approx(expected)
    # Below 6.02 m/s the comfortable deceleration is 8.7.
    s_star = 4.0 + 5 * 0.25 + 5 * 5 / (2 * math.sqrt(MAX_ACCEL * 8.7))
    assert idm_acceleration(5.0, 12.0, 10.0, 0.0, 4.0, 0.25) == pytest.approx(
        MAX_ACCEL * (1 - (5 / 12) ** 4 - (s_star / 10) ** 2)
    )


def test_idm_target_speed_stops_for_a_stop_line_and_never_exceeds_desired():
    assert idm_target_speed(10.0, 12.0, None, 0.0, "vehicle") <= 12.0
    assert idm_target_speed(8.0, 12.0, 0.5, 0.0, "red_light") == 0.0  # inside half the minimum gap
    slowing = [idm_target_speed(8.0, 12.0, gap, 0.0, "red_light") for gap in (60.0, 30.0, 15.0, 8.0)]
    assert slowing == sorted(slowing, reverse=True) and slowing[-1] < 6.0  # brakes harder the closer it gets


def test_pairwise_overlap_pairs_one_to_one():
    a = np.stack([box_corners(0, 0, 0, 4, 2), box_corners(0, 0, 0, 4, 2)])
    b = np.stack([box_corners(3.9, 0, 0, 4, 2), box_corners(0, 5, math.pi / 2, 4, 2)])
    assert pairwise_overlap(a, b).tolist() == [True, False]


def _actors(xy, yaw, speed):
    n = len(xy)
    return Actors(
        tuple(f"a{i}" for i in range(n)),
        (ActorKind.CAR,) * n,
        np.asarray(xy, float),
        np.asarray(yaw, float),
        np.asarray(speed, float),
        np.zeros(n),
        np.full(n, 4.6),
        np.full(n, 1.9),
        np.full(n, 1.5),
        np.zeros(n, bool),
        np.zeros(n, int),
    )


def test_tracker_estimates_velocity_from_noisy_positions_and_forecasts_ahead():
    rng = np.random.default_rng(0)
    dt, v = 0.05, np.array([8.0, -3.0])
    tracker = Tracker(dt, accel_noise=3.0, obs_noise=0.3, yaw_noise=0.02)
    heading = math.atan2(v[1], v[0])
    for k in range(100):  # 5 s of a car moving at constant velocity, positions with 0.3 m noise
        true = np.array([10.0, 5.0]) + v * k * dt
        obs = true + rng.normal(0, 0.3, 2)
        # It starts believing the car stands still: the filter must find the velocity itself.
        tracks = tracker.update(
            _actors([obs], [heading], [0.0 if k == 0 else 8.5]), obs[None], np.array([heading])
        )
    assert np.allclose(tracks.velocity[0], v, atol=0.8)
    xy, _ = forecast_vehicles(tracks, np.array([0]), np.array([1.0, 2.0]))
    assert np.allclose(xy[0, 1], true + 2 * v, atol=2.0)


def test_constant_turn_forecast_follows_the_circle():
    from expert.forecast import Tracks

    r, v = 20.0, 10.0
    tracks = Tracks(("a",), np.array([[0.0, -r]]), np.array([[v, 0.0]]), np.array([0.0]), np.array([v / r]))
    times = np.array([1.0, 2.0, 3.0])
    xy, yaw = forecast_vehicles(tracks, np.array([0]), times)
    assert np.allclose(np.hypot(*xy[0].T), r, atol=1e-6)  # stays on the circle about the origin
    assert np.allclose(yaw[0], v / r * times)
    walker = Tracks(
        ("w",), np.array([[0.0, 0.0]]), np.array([[0.1, 0.0]]), np.array([math.pi / 2]), np.array([0.0])
    )
    wxy, _ = forecast_walkers(walker, np.array([0]), np.array([2.0]))
    assert np.allclose(wxy[0, 0], [0.0, 1.0])  # a near-standing walker is assumed to walk on at 0.5 m/s
    # One known to be waiting (floor 0) stays where its own velocity takes it.
    wxy, _ = forecast_walkers(walker, np.array([0]), np.array([2.0]), np.array([0.0]))
    assert np.allclose(wxy[0, 0], [0.2, 0.0])


def test_lateral_controller_tracks_a_circle():
    r, v = 15.0, 6.0
    angles = np.linspace(0, 2 * math.pi, 2000)
    circle = np.stack([r * np.sin(angles), r * (1 - np.cos(angles))], axis=1)  # left turn from the origin
    ego = EgoVehicle(VehicleParams(), 0.0, 0.0, 0.0, v)
    lateral = LateralController()
    errors = []
    for _ in range(int(1.5 * 2 * math.pi * r / v / 0.05)):
        st = ego.state()
        i = int(np.argmin(np.hypot(*(circle - (st.x, st.y)).T)))
        ego.step(Control(steer=lateral.steer(st, np.roll(circle, -i, axis=0)[:300])), 0.05)
        ego.speed = v
        errors.append(abs(math.hypot(st.x, st.y - r) - r))
    assert max(errors[40:]) < 0.4


def test_longitudinal_controller_steps_to_a_new_speed_and_holds_the_brake():
    ego = EgoVehicle(VehicleParams(), 0.0, 0.0, 0.0, 0.0)
    long = LongitudinalController()
    speeds = []
    for _ in range(400):  # 20 s towards 10 m/s
        throttle, brake = long.pedals(ego.speed, 10.0)
        ego.step(Control(throttle=throttle, brake=brake), 0.05)
        speeds.append(ego.speed)
    assert abs(speeds[-1] - 10.0) < 0.3 and max(speeds) < 11.0  # settles, no big overshoot
    assert speeds.index(next(s for s in speeds if s > 9.0)) * 0.05 < 8.0
    for _ in range(200):  # then stop, and stay stopped
        throttle, brake = long.pedals(ego.speed, 0.0)
        ego.step(Control(throttle=throttle, brake=brake), 0.05)
    assert ego.speed == 0.0 and long.pedals(0.0, 0.0) == (0.0, 1.0)


def test_leaderboard_scores_from_hand_made_events():
    inf = [
        Infraction("collisions_vehicle", 1.0, 0, 0),
        Infraction("red_light", 2.0, 0, 0),
        Infraction("min_speed_infraction", 3.0, 0, 0, value=80.0),
        Infraction("outside_route_lanes", 4.0, 0, 0, value=10.0),
    ]
    score = score_route(
        "r", ["HardBrake"], "Completed", 90.0, inf, 300.0, 270.0, 40.0, comfort=0.5, efficiency=80.0
    )
    penalty = 0.6 * 0.7 * (1 - 0.3 * 0.2) * 0.9
    assert score.infraction_penalty == pytest.approx(penalty)
    assert score.driving_score == pytest.approx(90.0 * penalty)
    assert score.driving_score_b2d == pytest.approx(90.0 * 0.6 * 0.7 * 0.9)  # Bench2Drive drops min speed
    assert not score.success
    clean = score_route(
        "c",
        ["StopSign"],
        "Completed",
        100.0,
        [Infraction("min_speed_infraction", 1, 0, 0, value=50.0)],
        200.0,
        200.0,
        30.0,
    )  # comfort 1, no efficiency measured (no moving traffic)
    assert clean.success and clean.driving_score == pytest.approx(85.0) and clean.driving_score_b2d == 100.0
    summary = summarise([score, clean])
    assert summary["driving_score"] == pytest.approx((90.0 * penalty + 85.0) / 2)
    assert summary["success_rate"] == 50.0 and summary["collision_free"] == 50.0
    assert summary["comfort"] == pytest.approx(75.0) and summary["efficiency"] == pytest.approx(80.0)
    assert summary["per_scenario"]["StopSign"]["efficiency"] is None
    assert summary["per_scenario"]["StopSign"]["success_rate"] == 100.0
    assert summary["infractions_per_km"]["collisions_vehicle"] == pytest.approx(1 / 0.47)
    assert (
        summary["per_scenario"]["HardBrake"]["collisions"] == 1
        and summary["per_scenario"]["StopSign"]["routes"] == 1
    )


def test_polyline_crossing_point():
    from datagen.scenarios.base import polyline_crossing

    a = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]])
    b = np.array([[14.0, -5.0], [14.0, 5.0]])
    assert polyline_crossing(a, b) == pytest.approx((14.0, 5.0))
    assert polyline_crossing(a, b + [0.0, 10.0]) is None


def test_a_vehicle_the_expert_follows_is_never_labelled_crossing():
    """The expert's leading rule (LeadingConfig.heading) and the labels' and buckets' relation rule
    draw the line between along and crossing at the same angle: no band of headings where the
    expert follows a vehicle that its own labels call crossing, or the reverse."""
    from buckets.definitions import Thresholds
    from expert.config import LeadingConfig
    from expert.relation import RelationRule

    rule, heading = RelationRule(), LeadingConfig().heading
    yaws = np.linspace(0.0, np.pi, 3601)
    followed = yaws < heading
    assert not (followed & rule.crossing(yaws)).any()
    assert (followed == rule.leading(yaws, 0.0)).sum() >= len(yaws) - 1  # at most the boundary itself
    assert Thresholds().crossing_yaw == rule.crossing_yaw
