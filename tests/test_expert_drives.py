"""The expert in SUMO on generated scenario routes: it does what a careful driver does."""

from __future__ import annotations

import numpy as np
import pytest

from datagen.drive import drive_route
from datagen.episode import Episode
from datagen.routes.generate import catalogue_route
from expert.agents import ExpertAgent, naive_agent, noisy_expert
from expert.route import junction_passages
from expert.world import Signal

pytestmark = pytest.mark.e2e  # every test here drives SUMO, collects or trains


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("expert-maps")


def route(cache, name: str, k: int = 0):
    return catalogue_route(name, "train", k, 0, cache)


def drive(cache, route_file, agent=None):
    agent = agent or ExpertAgent()
    ticks = []

    def observe(tick):
        ticks.append((tick.view, tick.episode.ego_s, agent.plan))

    score = drive_route(route_file, agent, cache, observer=observe)
    return score, ticks


def passage_at(ticks, route_file, episode_route, roadmap):
    trigger = route_file.scenarios[0].trigger_s
    return min(junction_passages(episode_route, roadmap), key=lambda p: abs(p.s_in - trigger))


def kinds(score):
    return [
        i.type for i in score.infractions if i.type not in ("min_speed_infraction", "outside_route_lanes")
    ]


def test_expert_stops_at_red_before_the_line_and_goes_at_green(cache):
    rf = route(cache, "SignalizedJunctionStraight")
    score, ticks = drive(cache, rf)
    assert score.status == "Completed" and kinds(score) == []
    view0 = ticks[0][0]
    ep = Episode(rf, cache)
    p = passage_at(ticks, rf, ep.route, ep.map)
    waited_on_red = False
    for view, s, _ in ticks:
        front = s + view.ego.length / 2
        red = view.lane_signal(p.entry_lane, view0.map.lanes[p.exit_lane].road) is Signal.RED
        if red and view.ego.speed < 0.05 and p.s_in - 8.0 < front < p.s_in:
            waited_on_red = True
        if front > p.s_in + 1.0:
            assert not red or waited_on_red
    assert waited_on_red  # it stood before the line while the light was red, then drove on


def test_expert_stops_at_a_stop_sign_then_proceeds(cache):
    rf = route(cache, "StopSign")
    score, ticks = drive(cache, rf)
    assert score.status == "Completed" and kinds(score) == []
    stops = [p.leading.type == "stop_sign" and v.ego.speed < 0.05 for v, _, p in ticks]
    assert any(stops)
    last_stop = max(i for i, stopped in enumerate(stops) if stopped)
    assert max(v.ego.speed for v, _, _ in ticks[last_stop:]) > 3.0  # and went on


def test_expert_yields_to_the_crossing_walker(cache):
    rf = route(cache, "PedestrianCrossing")
    score, ticks = drive(cache, rf)
    assert score.status == "Completed" and "collisions_pedestrian" not in kinds(score)
    yielded = [p.leading.type == "walker" and p.leading.id.startswith("scn.") for _, _, p in ticks]
    assert any(yielded)
    slowest = min(v.ego.speed for (v, _, _), y in zip(ticks, yielded, strict=True) if y)
    assert slowest < 2.0


def _two_way(cache, name):
    for k in range(12):
        rf = route(cache, name, k)
        ep = Episode(rf, cache)
        if ep.map.lanes[ep.route.lane_at(rf.scenarios[0].trigger_s)].left is None:
            return rf
    pytest.skip(f"no two-way {name} route among the first 12")


def test_expert_waits_for_a_gap_before_passing_the_construction_site(cache):
    rf = _two_way(cache, "ConstructionObstacle")
    score, ticks = drive(cache, rf)
    assert score.status == "Completed" and not any(k.startswith("collisions") for k in kinds(score))
    waiting = [i for i, (v, _, p) in enumerate(ticks) if p.leading.type == "obstacle" and v.ego.speed < 0.1]
    assert waiting, "it never had to wait"
    # While it waited, oncoming traffic went by in the lane it would use.
    passed = set()
    for i in waiting:
        view = ticks[i][0]
        heading = np.array([np.cos(view.ego.yaw), np.sin(view.ego.yaw)])
        for vid, xy, yaw in zip(view.vehicles.ids, view.vehicles.xy, view.vehicles.yaw, strict=True):
            if np.cos(yaw - view.ego.yaw) < -0.8 and abs((xy - (view.ego.x, view.ego.y)) @ heading) < 20.0:
                passed.add(vid)
    assert passed
    assert any(p.changed_route for _, _, p in ticks[waiting[-1] :])  # then went around


def test_expert_follows_the_hard_braking_car_without_touching_it(cache):
    rf = route(cache, "HardBrake")
    score, ticks = drive(cache, rf)
    assert score.status == "Completed" and not any(k.startswith("collisions") for k in kinds(score))
    gaps, lead_decel = [], []
    for view, _, _ in ticks:
        for i, vid in enumerate(view.vehicles.ids):
            if vid.endswith(".lead"):
                heading = np.array([np.cos(view.ego.yaw), np.sin(view.ego.yaw)])
                d = (view.vehicles.xy[i] - (view.ego.x, view.ego.y)) @ heading
                if 0 < d < 40:
                    gaps.append(d - view.vehicles.length[i] / 2 - view.ego.length / 2)
                lead_decel.append(view.vehicles.accel[i])
    assert min(lead_decel) < -5.0 and min(gaps) > 1.0


def test_expert_merges_from_the_on_ramp(cache):
    rf = route(cache, "HighwayMerge")
    score, ticks = drive(cache, rf)
    assert score.status == "Completed" and kinds(score) == []
    assert rf.roads[0].startswith("onramp") and rf.roads[-1].startswith("main")
    merged = [v for v, s, _ in ticks if s > rf.scenarios[0].trigger_s + 20.0]
    assert merged and max(v.ego.speed for v in merged) > 12.0  # up to highway speed in the flow


def test_expert_copes_with_noisy_observations(cache):
    rf = route(cache, "HardBrake")
    score, ticks = drive(cache, rf, noisy_expert(0.3))
    assert score.status == "Completed" and not any(k.startswith("collisions") for k in kinds(score))


def test_commentary_says_what_the_plan_does(cache):
    rf = route(cache, "SignalizedJunctionStraight")
    _, ticks = drive(cache, rf)
    for view, _, plan in ticks[::10]:
        sentence = plan.commentary
        assert sentence.endswith(".") and sentence.count(". ") >= 1
        if plan.leading.type == "red_light":
            assert "due to the red traffic light" in sentence or "yellow" in sentence
        if plan.target_speed < 0.1 and view.ego.speed < 0.2:
            assert "Remain stopped" in sentence
    assert any("red traffic light" in p.commentary for _, _, p in ticks)


def test_naive_agent_runs_the_red_light_the_expert_stops_at(cache):
    rf = route(cache, "SignalizedJunctionStraight")
    score, _ = drive(cache, rf, naive_agent())
    assert "red_light" in kinds(score)


def test_the_expert_turns_past_a_walker_who_waits_beside_its_turn(cache):
    # An eval route of a seed the expert was not tuned on (issue 21): at a right turn a background
    # walker stands 1.9 m from the ego's path, waiting for it. Tested with the padded, growing box
    # of a walker who may step out, they stayed in the way, and both waited until the route failed
    # ("Agent got blocked"); tested as they stand, they are passed (some 0.3 m clear).
    rf = catalogue_route("PriorityAtJunction", "eval", 3, 2121732202, cache)
    score, _ = drive(cache, rf)
    assert score.status == "Completed" and score.route_completion == 100.0
    assert "collisions_pedestrian" not in kinds(score)


@pytest.mark.parametrize("where", ["off the lane", "in the way"])
def test_a_walker_who_stands_while_the_expert_waits_is_let_be_unless_in_its_way(cache, where):
    """A walker standing at the ego's front corner, facing across its lane, may step out at any
    moment, so the expert waits; a walker who stays standing while it waits is waiting for the car
    (SUMO's walkers do not step in front of one), so after a while it goes. Without that, both
    wait until the route fails. One standing in its lane ahead holds it however long it waits."""
    from dataclasses import replace

    from expert.driver import Expert
    from expert.world import ActorKind, Actors, EgoState

    rf = route(cache, "ParkedObstacle")  # its obstacles are left out of the views below
    ep = Episode(rf, cache)
    view0 = ep.reset()

    def standing_at(s0: float) -> EgoState:
        (x, y), yaw = ep.route.point_at(s0), ep.route.heading_at(s0)
        return EgoState(float(x), float(y), yaw, 0.0, 0.0, 0.0, 0.0, 4.6, 1.9, 1.5)

    def alone(s0: float) -> str:  # what holds a standing ego at s0 with nobody else about
        quiet = replace(view0, ego=standing_at(s0), vehicles=Actors.empty(), walkers=Actors.empty())
        expert = Expert(ep.route, ep.map, dt=ep.world.dt)
        expert.drive(replace(quiet, obstacles=()))
        return expert.plan().leading.type

    s0 = next(s for s in np.arange(15.0, ep.route.length - 30.0, 5.0) if alone(s) == "none")
    ego = standing_at(s0)
    x, y, yaw = ego.x, ego.y, ego.yaw
    half = ep.map.lanes[ep.route.lane_at(s0)].width / 2
    ahead = 2.6 if where == "off the lane" else 6.0
    corner = np.array([x, y]) + ahead * np.array([np.cos(yaw), np.sin(yaw)])
    if where == "off the lane":
        corner += (half + 0.25) * np.array([np.sin(yaw), -np.cos(yaw)])  # just off the lane, on the right
    walker = Actors(
        ids=("ped.waiting",), kinds=(ActorKind.WALKER,), xy=corner[None], yaw=np.array([yaw + np.pi / 2]),
        speed=np.zeros(1), accel=np.zeros(1), length=np.full(1, 0.5), width=np.full(1, 0.5),
        height=np.full(1, 1.8), braking=np.zeros(1, bool), signals=np.zeros(1, int),
    )  # fmt: skip
    quiet = replace(view0, ego=ego, vehicles=Actors.empty(), walkers=Actors.empty(), obstacles=())
    expert = Expert(ep.route, ep.map, dt=ep.world.dt)
    leading = []
    for k in range(int(8.0 / view0.dt)):
        view = replace(quiet, time=k * view0.dt, step=k, walkers=walker)
        expert.drive(view)
        leading.append(expert.plan().leading.type)
    assert leading[0] == "walker"  # at first it waits for them
    if where == "off the lane":
        assert leading[-1] != "walker"  # standing all along: it goes
    else:
        assert set(leading) == {"walker"}  # never past one standing in its way
