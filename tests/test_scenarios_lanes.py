"""The Leaderboard 2.0 types about lanes: obstacles passed through the oncoming lane (the TwoWays
variants), in real SUMO. Per type: its actors do their part (the ego a blind route follower), the
expert drives it cleanly, the naive baseline (the car ahead only) does not; and the expert's
two-way passes lose nothing to outside-route-lanes on a route where they used to."""

from __future__ import annotations

import numpy as np
import pytest

from datagen.drive import drive_route
from datagen.episode import Episode
from datagen.routes.generate import route_seed, single_route
from datagen.scenarios import SCENARIOS
from expert.agents import ExpertAgent, naive_agent
from expert.controllers import RouteFollower
from expert.roadgraph import reverse_road

pytestmark = pytest.mark.e2e  # every test here drives SUMO

TWO_WAYS = (
    "ParkedObstacleTwoWays",
    "AccidentTwoWays",
    "ConstructionObstacleTwoWays",
    "VehicleOpensDoorTwoWays",
)
EXCUSED = ("min_speed_infraction",)


@pytest.fixture(scope="module")
def routes(tmp_path_factory):
    cache = tmp_path_factory.mktemp("lanes-maps")
    made = {}
    for name in TWO_WAYS:
        rid = f"{name}-train-0000"
        made[name] = single_route(SCENARIOS[name], rid, route_seed("train", 0, rid), "train", cache)
    # An eval route of a fresh seed where the expert's two-way pass used to end head-on with the
    # scenario's oncoming car (inserted ahead of it after it had pulled out): the scenario timed out
    # and the rest of the pass counted as outside route lanes.
    rid = "Accident-eval-0000"
    made["Accident"] = single_route(SCENARIOS["Accident"], rid, route_seed("eval", 9137, rid), "eval", cache)
    return cache, made


def stream(episode: Episode, view) -> dict[str, np.ndarray]:
    """The scenario's oncoming cars in view: id -> position."""
    return {
        vid: view.vehicles.xy[i]
        for i, vid in enumerate(view.vehicles.ids)
        if vid.startswith("scn.") and "oncoming" in vid
    }


def follow(episode: Episode, speed, shift=lambda s: 0.0, seconds: float = 45.0):
    """A blind ego: the route (shifted `shift(s)` metres to its left) at `speed(s)`; yields each view."""
    follower = RouteFollower()
    view = episode.reset()
    route = episode.route
    for _ in range(int(seconds / view.dt)):
        i = route.index_at(episode.ego_s)
        ahead = route.points[i : i + 80]
        yaw = np.array([route.heading_at(s) for s in route.s[i : i + 80]])
        normal = np.stack([-np.sin(yaw), np.cos(yaw)], axis=1)
        path = ahead + normal * np.array([shift(s) for s in route.s[i : i + 80]])[:, None]
        view = episode.step(follower.control(view.ego, path, speed(episode.ego_s)))
        yield view
        if episode.finished:
            return


@pytest.mark.parametrize("name", TWO_WAYS)
def test_two_ways_block_a_two_way_road_and_send_the_stream_past_a_waiting_ego(routes, name):
    cache, made = routes
    ep = Episode(made[name], cache)
    trigger = made[name].scenarios[0].trigger_s
    lane = ep.map.lanes[ep.route.lane_at(trigger)]
    assert lane.left is None and reverse_road(ep.map, lane.road) is not None  # one lane each way
    site = ep.route.point_at(trigger)
    passed = set()
    for view in follow(ep, lambda s: 8.0 if s < trigger - 30.0 else 0.0, seconds=40.0):
        if view.time < 0.1:
            blocking = [o for o in view.obstacles if o.id.startswith("scn.")]
            laterals = [ep.route.project((o.x, o.y), hint=trigger, window=40.0) for o in blocking]
            assert blocking and all(abs(s - trigger) < 20.0 and abs(d) < lane.width for s, d in laterals)
        for vid, xy in stream(ep, view).items():
            s, lateral = ep.route.project(xy, hint=trigger, window=60.0)
            assert lateral > lane.width / 2  # in the oncoming lane
            if s < trigger - 5.0 and np.hypot(*(xy - site)) < 40.0:
                passed.add(vid)
    assert len(passed) >= 2  # the ego, waiting, saw the stream go by the site


def test_no_oncoming_car_enters_while_the_ego_is_out_passing(routes):
    cache, made = routes
    name = "AccidentTwoWays"
    ep = Episode(made[name], cache)
    trigger = made[name].scenarios[0].trigger_s
    width = ep.map.lanes[ep.route.lane_at(trigger)].width

    def out(s: float) -> float:  # pull out well before the site, back in well after
        return width if trigger - 60.0 < s < trigger + 25.0 else 0.0

    seen: set[str] = set()
    pulled_out = False
    for view in follow(ep, lambda s: 6.0, out, seconds=50.0):
        lateral = ep.lateral
        pulled_out |= lateral > width / 2
        new = set(stream(ep, view)) - seen
        assert not (new and lateral > 0.5), f"{new} entered while the ego was out at {lateral:.1f} m"
        seen |= new
    assert pulled_out and seen  # it was out, and the stream still came once it was back


@pytest.mark.parametrize("name", TWO_WAYS)
def test_expert_passes_through_the_oncoming_lane_and_the_naive_baseline_does_not(routes, name):
    cache, made = routes
    agent = ExpertAgent()
    plans = []
    score = drive_route(made[name], agent, cache, observer=lambda tick: plans.append(agent.plan))
    assert score.status == "Completed"
    assert all(i.type in EXCUSED for i in score.infractions), score.infractions
    # The hazard reaches the labels: the obstacle leads while it waits, then the swerved path.
    assert any(p.leading.type == "obstacle" and p.hazards.obstacle for p in plans)
    assert any(p.changed_route for p in plans)
    naive = drive_route(made[name], naive_agent(), cache)
    assert any(i.type.startswith("collisions") for i in naive.infractions)
    assert naive.driving_score_b2d <= 60.0


def test_expert_two_way_pass_stays_in_the_scenario_window(routes):
    cache, made = routes
    score = drive_route(made["Accident"], ExpertAgent(), cache)
    assert score.status == "Completed"
    assert all(i.type in EXCUSED for i in score.infractions), score.infractions
