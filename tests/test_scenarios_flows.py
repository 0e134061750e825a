"""The traffic-flow scenarios (EnterActorFlow, MergerIntoSlowTraffic, HighwayExit, InterurbanActorFlow,
InterurbanAdvancedActorFlow) and the expert's lane changes onto and off a highway, in real SUMO: the
flows do their part, the expert gets through them with no collision, and a driver blind to them does
not."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from datagen.drive import drive_route
from datagen.episode import Episode
from datagen.routes.generate import catalogue_route
from datagen.scenarios.base import EGO_ACCEL
from expert.agents import ExpertAgent, naive_agent
from expert.plan import LeadingType
from expert.roadgraph import lane_changes
from expert.world import Control

pytestmark = pytest.mark.e2e  # every test here drives SUMO

FLOWS = (
    "EnterActorFlow", "MergerIntoSlowTraffic", "HighwayExit",
    "InterurbanActorFlow", "InterurbanAdvancedActorFlow",
)  # fmt: skip


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("flow-maps")


@pytest.fixture(scope="module")
def routes(cache):
    made = {}
    for name in FLOWS:
        made[name] = catalogue_route(name, "train", 0, 0, cache)
    return made


def collisions(score) -> list[str]:
    return [i.detail for i in score.infractions if i.type.startswith("collisions")]


def flow_ids(ids, name: str) -> list[str]:
    return [v for v in ids if v.startswith(f"scn.{name}.")]


@pytest.mark.parametrize("name", sorted(FLOWS))
def test_the_flow_streams_through_at_its_speed_and_spacing(cache, routes, name):
    rf = routes[name]
    spec = rf.scenarios[0]
    ep = Episode(rf, cache)
    view = ep.reset()
    seen: dict[str, list[tuple[float, np.ndarray, float]]] = {}
    for _ in range(int(12.0 / view.dt)):
        view = ep.step(Control(brake=1.0))  # the ego stands: the flow goes on regardless
        for vid in flow_ids(view.vehicles.ids, spec.type):
            i = view.vehicles.index(vid)
            seen.setdefault(vid, []).append((view.time, view.vehicles.xy[i].copy(), view.vehicles.speed[i]))
    assert len(seen) >= 3
    flow = ep.scenarios[0].actor_flows[0]
    # Blind until the sink: every flow car holds the flow's speed on its source road.
    on_source = [v for vid in flow.ids[:3] for _, _, v in seen.get(vid, [])[5:40]]
    assert on_source and np.allclose(on_source, flow.speed, atol=0.3)
    # New cars enter one drawn gap behind the last (front to front, along the source lane).
    starts = [seen[vid][0] for vid in flow.ids if vid in seen]
    entered = [(t, xy) for t, xy, _ in starts if t > 1.0]  # inserted at the source, not the fill
    gaps = [flow.speed * (b[0] - a[0]) for a, b in zip(entered, entered[1:], strict=False)]
    assert gaps and min(gaps) >= spec.params["min_gap"] - 2.0 and max(gaps) <= spec.params["max_gap"] + 4.0


@pytest.mark.parametrize("name", sorted(FLOWS))
def test_expert_gets_through_the_flow(cache, routes, name):
    score = drive_route(routes[name], ExpertAgent(), cache)
    assert score.status == "Completed" and score.route_completion == 100.0
    bad = [i.type for i in score.infractions if i.type not in ("min_speed_infraction", "outside_route_lanes")]
    assert bad == []


def test_the_oncoming_flow_reaches_the_labels(cache, routes):
    # The expert gives way to the oncoming stream before its left turn: a flow car leads the plan,
    # flagged oncoming, and the commentary says why it waits.
    plans = []
    agent = ExpertAgent()
    drive_route(routes["InterurbanActorFlow"], agent, cache, observer=lambda tick: plans.append(agent.plan))
    led = [p for p in plans if p.leading.type is LeadingType.VEHICLE and ".oncoming." in p.leading.id]
    assert led and all(p.hazards.vehicle_oncoming for p in led)
    assert any("give way to the car" in p.commentary for p in led)


@pytest.mark.parametrize(
    "name, split, k, seed, flow",
    [
        ("InterurbanActorFlow", "train", 3, 0, "oncoming"),  # turns left into the oncoming flow
        ("InterurbanAdvancedActorFlow", "train", 1, 0, "near"),  # into the near flow
        ("HighwayExit", "eval", 3, 555, "flow0"),  # cuts across the flow to the exit lane
        ("EnterActorFlow", "eval", 0, 2121732202, "flow0"),  # changes off the acceleration lane
    ],
)
def test_naive_agent_drives_into_the_flow_the_expert_gives_way_to(cache, name, split, k, seed, flow):
    rf = catalogue_route(name, split, k, seed, cache)
    assert any(f".{flow}." in detail for detail in collisions(drive_route(rf, naive_agent(), cache)))
    score = drive_route(rf, ExpertAgent(), cache)
    assert score.status == "Completed" and collisions(score) == []


def test_expert_turns_through_a_gap_in_the_oncoming_flow_before_it_would_push_on(cache):
    # A seed drawn fresh (issue 21): the gap acceptance worked out the left turn's crossing time at
    # the curve speed of the junction lane's sharpest kink (2.9 m/s; the ego turns at 4-5), so no
    # gap in the flow looked long enough; after 8.5 s standing the expert pushed on into the
    # junction, stopped in it for a walker at the crossing beyond, and the flow drove into it.
    rf = catalogue_route("InterurbanActorFlow", "eval", 4, 1327611008, cache)
    score = drive_route(rf, ExpertAgent(), cache)
    assert score.status == "Completed" and collisions(score) == []


def test_both_flows_of_the_advanced_junction_reach_the_labels(cache):
    # Turning left from the minor road the expert gives way to the near flow (crossing its path)
    # and to the far one (which it joins): a car of each leads the plan in turn, flagged crossing,
    # and the commentary says why the ego waits.
    plans = []
    agent = ExpertAgent()
    rf = catalogue_route("InterurbanAdvancedActorFlow", "train", 1, 0, cache)
    drive_route(rf, agent, cache, observer=lambda tick: plans.append(agent.plan))
    for flow in ("near", "far"):
        led = [p for p in plans if p.leading.type is LeadingType.VEHICLE and f".{flow}." in p.leading.id]
        waiting = [p for p in led if p.hazards.vehicle_crossing and "give way to the car" in p.commentary]
        assert waiting, flow


TIMED = [(name, 777, k) for name in ("InterurbanActorFlow", "InterurbanAdvancedActorFlow") for k in (1, 2)]


@pytest.mark.parametrize(("name", "seed", "k"), [*TIMED, ("InterurbanActorFlow", 2121732202, 1)])
def test_a_crossing_flow_is_timed_so_a_blind_driver_meets_it(cache, name, seed, k):
    # Eval routes of seeds drawn fresh on which a driver blind to the flow got through untouched
    # while the flow ran untimed (its gaps fell where the ego crossed). Timed as CARLA times a
    # junction's adversary, the whole stream speeds up or slows down together, its spacing kept,
    # until a car reaches the crossing as the blind ego does; the expert still gives way to it.
    # On the last, the car needing the least change of speed needed more than the road's limit
    # allowed, and the one before it, which could be on time, passed ahead of the ego untimed.
    rf = catalogue_route(name, "eval", k, seed, cache)
    ep = Episode(rf, cache)
    view = ep.reset()
    agent = naive_agent()
    agent.reset(ep)
    flows = ep.scenarios[0].actor_flows
    spacing, factors = [], []
    while ep.ego_s < max(f.crosses_at for f in flows) + 5.0 and view.time < 60.0:
        view = ep.step(agent.act(view))
        for f in flows:
            xy = [view.vehicles.xy[view.vehicles.index(v)] for v in f.blind if v in view.vehicles.ids]
            spacing += [float(np.hypot(*(a - b))) for a, b in zip(xy, xy[1:], strict=False)]
            factors.append(f.stream_speed / f.speed)
    assert all(f.timed is not None for f in flows)
    assert max(factors) - min(factors) > 0.05  # the stream's speed was moved...
    assert min(spacing) > 0.9 * ep.scenarios[0].p["min_gap"] - 5.0  # ...every car alike: no gap closed
    hit = [d for d in collisions(drive_route(rf, naive_agent(), cache)) if ".near." in d or ".far." in d
           or ".oncoming." in d]  # fmt: skip
    assert hit
    score = drive_route(rf, ExpertAgent(), cache)
    assert score.status == "Completed" and collisions(score) == []


def test_time_along_the_route_counts_the_pull_away_and_the_turn(cache, routes):
    # The ego's time to a point on its route, as the flows time themselves to it: from a standstill
    # it pulls away at EGO_ACCEL (t = sqrt(2 d / a) while under the cruise and curve speeds), and
    # through a left turn it takes longer than its current speed says.
    ep = Episode(routes["InterurbanActorFlow"], cache)
    view = ep.reset()
    scenario = ep.scenarios[0]
    assert view.ego.speed == 0.0
    assert scenario.time_along(view, 0.0, 12.0) == pytest.approx(np.sqrt(2 * 12.0 / EGO_ACCEL), rel=0.05)
    turn = scenario.actor_flows[0].crosses_at
    moving = dataclasses.replace(view, ego=dataclasses.replace(view.ego, speed=10.0))
    assert scenario.time_along(moving, turn - 40.0, turn) > 1.2 * scenario.time_to(moving, turn - 40.0, turn)


def test_expert_falls_back_for_a_flow_car_beside_it_and_merges_behind(cache):
    # An eval route of a seed the expert was not tuned on (issue 21): on the acceleration lane a
    # flow car runs beside the ego. The merge rule held the ego for it by braking to a stop at the
    # start of the route's lane change, and from a standstill no gap in a flow at 12 m/s that
    # brakes for nobody is long enough: blocked. Held behind a leader at the change's start a
    # little slower than that car, the moving ego falls back, the car passes, it merges behind.
    rf = catalogue_route("EnterActorFlow", "eval", 1, 2121732202, cache)
    score = drive_route(rf, ExpertAgent(), cache)
    assert score.status == "Completed" and score.route_completion == 100.0
    assert collisions(score) == []


def test_expert_lets_a_main_road_car_closing_from_behind_pass_before_merging(cache):
    # An eval route of a seed the expert was not tuned on (issue 21): on the acceleration lane a
    # main-road car closes from behind at twice the ego's speed just as the route's lane change
    # begins. The expert looked only ahead and changed lanes into its side.
    rf = catalogue_route("HighwayMerge", "eval", 1, 36770, cache)
    score = drive_route(rf, ExpertAgent(), cache)
    assert score.status == "Completed" and collisions(score) == []


def test_expert_merging_behind_a_slow_car_lets_the_bus_closing_from_behind_pass(cache):
    # The demo's HighwayMerge eval route: a car ahead in the lane merged into holds the ego to its
    # speed through the change, while a bus closes from behind. The merge rule took the ego to
    # accelerate through the change, cleared the gap to the bus, and the bus ran into the ego.
    rf = catalogue_route("HighwayMerge", "eval", 0, 0, cache)
    score = drive_route(rf, ExpertAgent(), cache)
    assert score.status == "Completed" and collisions(score) == []


@pytest.mark.parametrize(
    "name, split, k, seed, lanes",
    [("HighwayExit", "train", 3, 0, 3), ("HighwayExit", "train", 0, 0, 2), ("HighwayMerge", "eval", 0, 0, 1)],
)
def test_a_route_lane_change_knows_how_many_lanes_it_crosses(cache, name, split, k, seed, lanes):
    # What the merge check's band is made of: the change's sideways shift, a lane's width per lane
    # crossed, measured from the lane left to the change's end.
    episode = Episode(catalogue_route(name, split, k, seed, cache), cache)
    (change,) = lane_changes(episode.route, episode.map)
    width = episode.map.lanes[episode.route.lanes[episode.route.index_at(change.end)]].width
    assert change.shift == pytest.approx(lanes * width, abs=0.3)


def test_expert_changing_across_two_lanes_waits_for_the_flow_in_the_far_one(cache):
    # Three lanes and the exit lane: the route's change runs from the left lane across two through
    # lanes, the flow in the far one. The merge check looked only at the lane next to the ego, so
    # with the flow spaced closer (25-60 m, LB2's 20-50) a flow car coming up two lanes over ran into
    # its side. Every lane the change crosses is checked now.
    rf = catalogue_route("HighwayExit", "train", 3, 0, cache)
    assert rf.start_lane.endswith("_2")
    spec = rf.scenarios[0]
    gaps = {"min_gap": spec.params["min_gap"] * 25 / 30, "max_gap": spec.params["max_gap"] * 60 / 80}
    dense = {**spec.params, **gaps}
    rf = dataclasses.replace(rf, scenarios=(dataclasses.replace(spec, params=dense),))
    score = drive_route(rf, ExpertAgent(), cache)
    assert score.status == "Completed" and collisions(score) == []
