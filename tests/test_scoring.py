"""Leaderboard 2.0's and Bench2Drive's rules, each on a hand-made drive (tests/hand_drive.py) whose
official score is worked out by hand in the test. Route 200 m, speed limit 50 km/h, ticks of 0.05 s;
no background traffic unless a test adds some, so no min-speed factor unless it does."""

from __future__ import annotations

import numpy as np
import pytest

from datagen import bench2drive
from datagen.bench2drive import MotionLog, comfort, efficiency
from datagen.rules import RULES
from datagen.scenarios.base import ScenarioSpec
from datagen.scoring import Infraction, score_route
from datagen.worlds.events import EventKind
from tests.hand_drive import HandDrive, HandScenario, cars


def _types(score) -> list[str]:
    return [i.type for i in score.infractions]


def test_a_collision_halfway_scores_rc_times_06_and_the_route_goes_on():
    d = HandDrive()
    d.drive(0.0, 100.0)
    d.add_event(EventKind.COLLISION_VEHICLE, "bg.7")
    assert d.drive(100.0, 200.0) == ""
    score = d.score()
    # 100 x 0.6, not (about) 50 x 0.6 as when the collision ended the route.
    assert score.status == "Completed" and score.route_completion == 100.0
    assert score.driving_score == pytest.approx(60.0) and _types(score) == ["collisions_vehicle"]
    strict = HandDrive(rules=RULES["strict"])
    strict.drive(0.0, 100.0)
    strict.add_event(EventKind.COLLISION_VEHICLE, "bg.7")
    assert strict.drive(100.0, 200.0) == "Failed - Agent collided"
    s = strict.score()
    assert s.route_completion == pytest.approx(50.0, abs=0.6)
    assert s.driving_score == pytest.approx(0.6 * s.route_completion)


def test_a_second_contact_with_the_same_car_within_5_s_counts_once():
    d = HandDrive(events=True)
    d.tick(50.0, speed=5.0)
    d.tick(56.0, speed=5.0, vehicles=cars(("bg.1", 60.0, 0.0, 0.0)))  # t 0.1: counts
    d.tick(50.0, speed=5.0)
    d.stand(50.0, 2.0)
    # t 2.2: the same car, 10 m on (the 5 m place filter has let go): within 5 s, so not again.
    d.tick(66.0, speed=5.0, vehicles=cars(("bg.1", 70.0, 0.0, 0.0)))
    d.stand(66.0, 4.0)
    # t 6.3: 5 s have passed: the same car counts again.
    d.tick(76.0, speed=5.0, vehicles=cars(("bg.1", 80.0, 0.0, 0.0)))
    d.tick(90.0, speed=5.0, vehicles=cars(("bg.2", 94.0, 0.0, 0.0)))  # another car, 14 m on: counts
    d.tick(91.0, speed=5.0, vehicles=cars(("bg.3", 95.0, 0.0, 0.0)))  # another, within 5 m: not
    d.tick(100.0, speed=0.0, vehicles=cars(("bg.4", 104.0, 0.0, 0.0)))  # the ego stands: not its fault
    counted = [(e.kind, e.other) for e in d.world.events]
    assert counted == [(EventKind.COLLISION_VEHICLE, c) for c in ("bg.1", "bg.1", "bg.2")]


def test_a_kerb_excursion_is_outside_lanes_not_a_collision():
    d = HandDrive(events=True)
    # 20 m with the centre 0.85 m beyond the lane's edge (past the 0.5 m allowance), on the sidewalk.
    d.drive(0.0, 200.0, y=lambda x: -2.6 if 50.0 <= x < 70.0 else 0.0)
    score = d.score()
    assert d.world.events == [] and _types(score) == ["outside_route_lanes"]
    share = 100.0 * 20.0 / d.monitor.best_s  # of the route progressed
    assert score.infractions[0].value == pytest.approx(share, abs=0.3)
    assert score.driving_score == pytest.approx(100.0 - share, abs=0.3)
    # Bench2Drive's success excuses min speed only: outside route lanes fails it.
    assert not score.success and score.driving_score_b2d == pytest.approx(score.driving_score)


@pytest.mark.parametrize("two_way, expect", [(True, 100.0), (False, 90.0)])
def test_a_two_ways_pass_costs_nothing(two_way, expect):
    """ParkedObstacle on a two-way road (its TwoWays variant) switches the wrong-direction check off
    while it runs; on a road with a second lane our way there is no such switch, and 20 m of a 200 m
    route in the oncoming lane is 10 % outside route lanes."""
    d = HandDrive(scenarios=(HandScenario(ScenarioSpec("ParkedObstacle", 100.0), two_way=two_way),))
    d.drive(0.0, 200.0, y=lambda x: 3.5 if 90.0 <= x < 110.0 else 0.0)
    assert d.score().driving_score == pytest.approx(expect, abs=0.2)


def test_route_timeout_grows_with_the_progress():
    """300 s plus 1 s per 1.389 m progressed (10 % of 50 km/h): creeping at 0.4 m/s, time runs out
    when t = 300 + 0.4 t / 1.389, at t = 421.3 s, 168.5 m along (RC 80.2). The old fixed
    60 s + 210 m / 1.5 m/s ended it at 200 s."""
    d = HandDrive(length=210.0)
    assert d.drive(0.0, 210.0, speed=0.4) == "Failed - Route timeout"
    score = d.score()
    t = 300.0 / (1.0 - 0.4 / (0.1 * 50 / 3.6))
    assert score.duration_s == pytest.approx(t, abs=0.2)
    assert score.route_completion == pytest.approx(100.0 * 0.4 * t / 210.0, abs=0.2)


def test_a_scenario_timeout_costs_07_and_the_route_can_finish():
    """Standing 250 s at a ParkedObstacle (it has a ScenarioTimeout): the blocked test is paused
    while the scenario runs, at 240 s the timeout costs x0.7 and the scenario's actors are removed,
    and the ego drives on to the end. A HardBrake has no timeout: 180 s standing ends the route."""
    scenario = HandScenario(ScenarioSpec("ParkedObstacle", 100.0))
    d = HandDrive(scenarios=(scenario,))
    d.drive(0.0, 95.0)
    assert d.stand(95.0, 250.0) == ""
    assert d.world.removed == [scenario.prefix] and d.ep.scenarios == []
    d.drive(95.0, 200.0)
    score = d.score()
    assert score.status == "Completed" and _types(score) == ["scenario_timeout"]
    assert score.driving_score == pytest.approx(70.0) and score.driving_score_b2d == pytest.approx(70.0)
    d = HandDrive(scenarios=(HandScenario(ScenarioSpec("HardBrake", 100.0)),))
    d.drive(0.0, 95.0)
    assert d.stand(95.0, 250.0) == "Failed - Agent got blocked"
    assert d.score().duration_s == pytest.approx(9.5 + 180.0, abs=0.2)


def test_bench2drive_ends_a_blocked_route_after_60_s():
    """Standing 100 s halfway: Leaderboard 2.0 (180 s) drives on and completes; Bench2Drive's run is
    the same drive cut at 60 s standing, RC 47.5."""
    d = HandDrive()
    d.drive(0.0, 95.0)
    d.stand(95.0, 100.0)
    d.drive(95.0, 200.0)
    score = d.score()
    assert score.status == "Completed" and score.driving_score == 100.0
    assert score.status_b2d == "Failed - Agent got blocked" and not score.success
    assert score.route_completion_b2d == pytest.approx(47.5, abs=0.3)
    assert score.driving_score_b2d == pytest.approx(score.route_completion_b2d)
    assert d.monitor.b2d.run.duration_s == pytest.approx(9.5 + 60.0, abs=0.2)
    # Standing 200 s: Leaderboard 2.0 ends it at 180 s, Bench2Drive at 60 s.
    d = HandDrive()
    d.drive(0.0, 95.0)
    assert d.stand(95.0, 200.0) == "Failed - Agent got blocked"
    assert d.score().duration_s == pytest.approx(9.5 + 180.0, abs=0.2)
    assert d.monitor.b2d.run.duration_s == pytest.approx(9.5 + 60.0, abs=0.2)


def _traffic():
    # One background car beside the ego at 10 m/s, one 900 m away at 20 m/s (every background
    # vehicle counts), a scenario car standing (not background traffic).
    return lambda t: cars(("bg.1", 20.0, 3.5, 10.0), ("bg.far", 900.0, 3.5, 20.0), ("scn.x", 30.0, 0.0, 0.0))


def test_min_speed_takes_every_background_vehicle_and_the_last_quarter_past_95_percent():
    """The ego at 5 m/s, the traffic's mean 15 m/s: 33.33 % per quarter, x(1 - 0.3 x 0.6667) = x0.8.
    Completed: the last quarter counts (99.5 % > 95 %): 100 x 0.8^4. Deviated at 90 %: three closed
    quarters, the fourth not counted: 90 x 0.8^3."""
    d = HandDrive()
    d.drive(0.0, 200.0, speed=5.0, vehicles=_traffic())
    score = d.score()
    assert [i.value for i in score.infractions] == [33.33] * 4
    assert score.driving_score == pytest.approx(100.0 * (1 - 0.3 * 0.6667) ** 4, abs=0.05)
    assert score.driving_score_b2d == 100.0  # Bench2Drive drops the factor
    d = HandDrive()
    d.drive(0.0, 180.0, speed=5.0, vehicles=_traffic())
    assert d.tick(180.0, 31.0, 5.0, _traffic()(0)) == "Failed - Route deviation"
    score = d.score()
    assert len(score.infractions) == 3
    assert score.driving_score == pytest.approx(90.0 * (1 - 0.3 * 0.6667) ** 3, abs=0.1)


def test_min_speed_skips_a_checkpoint_only_when_the_traffic_stands():
    d = HandDrive()
    d.drive(0.0, 200.0, speed=5.0, vehicles=lambda t: cars(("bg.1", 20.0, 3.5, 0.0)))
    assert d.score().driving_score == 100.0
    # Slow traffic (1 m/s) counts: before, a checkpoint whose traffic averaged 1 m/s or less was skipped.
    d = HandDrive()
    d.drive(0.0, 200.0, speed=0.5, vehicles=lambda t: cars(("bg.1", 20.0, 3.5, 1.0)))
    assert [i.value for i in d.score().infractions if i.type == "min_speed_infraction"] == [50.0] * 4


@pytest.mark.parametrize(
    "off_m, off_from, off_to, status",
    [
        (31.0, 100.0, 101.0, "Failed - Route deviation"),  # beyond 30 m: at once
        (20.0, 100.0, 170.0, "Failed - Route deviation"),  # 15-30 m for over 30 % of the route
        (20.0, 100.0, 150.0, ""),  # 15-30 m for 25 %: goes on (it was over 15 m for 1 s before)
    ],
)
def test_route_deviation(off_m, off_from, off_to, status):
    d = HandDrive()
    got = d.drive(0.0, 200.0, y=lambda x: off_m if off_from <= x < off_to else 0.0)
    assert got == status
    score = d.score()
    if off_m > 30.0:
        assert score.route_completion == pytest.approx(50.0, abs=0.3)
    elif status:
        assert score.route_completion == pytest.approx(80.0, abs=0.6)  # 60 m off: 30 % of 200 m
    else:
        assert score.status == "Completed" and _types(score) == ["outside_route_lanes"]


def test_bench2drive_efficiency_drops_values_over_1000_percent():
    assert efficiency([50.0, 150.0, 2000.0]) == 100.0
    assert efficiency([2000.0]) is None


def _log(accel) -> MotionLog:
    log, v = MotionLog(), 10.0
    for a in accel:
        log.add(v, 0.0, 0.0, 0.0)
        v += a * bench2drive.FRAME_DT
    return log


def test_bench2drive_comfort_bounds_longitudinal_jerk_at_4_13(monkeypatch):
    """Acceleration 1.8 sin(pi t): within the acceleration bounds, its jerk peaks at 5.65 m/s^3
    (about 5.2 after the smoothing): over Bench2Drive's 4.13, under the 8.26 used before."""
    t = np.arange(40) * bench2drive.FRAME_DT
    assert comfort(_log(np.zeros(40))) == 1.0
    wavy = _log(1.8 * np.sin(np.pi * t))
    assert comfort(wavy) == 0.0  # both 20-frame chunks
    monkeypatch.setitem(bench2drive.BOUNDS, "lon_jerk", (-8.26, 8.26))
    assert comfort(wavy) == 1.0
    braking = _log(np.r_[np.zeros(20), np.full(10, -6.0), np.zeros(10)])
    monkeypatch.undo()
    assert comfort(braking) == 0.5  # the second chunk brakes harder than -4.05


def test_success_excuses_min_speed_only():
    def score(kind):
        return score_route(
            "r", [], "Completed", 100.0, [Infraction(kind, 1.0, 0, 0, value=50.0)], 200, 200, 30
        )

    assert score("min_speed_infraction").success
    assert not score("outside_route_lanes").success


def test_an_unknown_scoring_is_one_line_and_status_2(tmp_path, capsys):
    from cli.main import main

    assert main(["eval", str(tmp_path), "--out", str(tmp_path / "o"), "--scoring", "bogus"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--scoring" in err and "lb2" in err


def test_a_result_written_under_the_old_rules_is_driven_again():
    from datagen.evaluate import load_score

    record = score_route("r", [], "Completed", 100.0, [], 200, 200, 30).to_dict()
    assert load_score(record).scoring == "lb2"
    del record["scoring"], record["status_b2d"], record["route_completion_b2d"], record["infractions_b2d"]
    assert load_score(record).scoring == "unofficial"  # evaluate re-drives what is not scored by --scoring


def test_the_summary_counts_the_routes_an_agent_never_got_going_on():
    """`blocked_at_start`: blocked with under 1 % done (a model that learned to stay where it stands),
    not a route blocked further on, nor one completed."""
    from datagen.scoring import RouteScore, summarise

    def route(status: str, rc: float) -> RouteScore:
        return RouteScore("r", ["StopSign"], status, rc, 1.0, rc, rc, 200.0, 2.0 * rc, 60.0)

    scores = [
        route("Failed - Agent got blocked", 0.0),
        route("Failed - Agent got blocked", 0.5),
        route("Failed - Agent got blocked", 40.0),
        route("Completed", 100.0),
    ]
    assert summarise(scores)["blocked_at_start"] == 2
