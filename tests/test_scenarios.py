"""Every scenario type on a generated route, in real SUMO: its actors do their part.

The ego is driven by the shared route follower at a steady speed, blind to everything: these
tests check the scenarios, not the expert (which must stop for what they stage).
"""

from __future__ import annotations

import numpy as np
import pytest

from datagen.drive import drive_route
from datagen.episode import Episode
from datagen.routes.generate import catalogue_route
from datagen.scenarios import CORE_SCENARIOS, SCENARIOS
from datagen.scenarios.actors import add_vehicle
from datagen.worlds.events import EventKind
from expert.agents import naive_agent
from expert.controllers import RouteFollower
from expert.roadgraph import approaches, connections, lane_position, next_roads
from expert.route import junction_passages
from expert.world import Control, Signal


@pytest.fixture(scope="module")
def routes(tmp_path_factory):
    cache = tmp_path_factory.mktemp("scenario-maps")
    return cache, {name: catalogue_route(name, "train", 0, 0, cache) for name in SCENARIOS}


def drive(episode: Episode, speed: float, seconds: float = 60.0):
    """Follow the route at `speed`, yielding each view, until the end or `seconds`."""
    follower = RouteFollower()
    view = episode.reset()
    route = episode.route
    for _ in range(int(seconds / view.dt)):
        i = route.index_at(episode.ego_s)
        view = episode.step(follower.control(view.ego, route.points[i : i + 80], speed))
        yield view
        if episode.finished:
            return


def drive_naive(episode: Episode, seconds: float = 60.0):
    """Drive the naive agent (lanes and the car ahead only), yielding each view."""
    agent = naive_agent()
    view = episode.reset()
    agent.reset(episode)
    for _ in range(int(seconds / view.dt)):
        view = episode.step(agent.act(view))
        yield view
        if episode.finished:
            return


def scenario_passage(episode: Episode):
    """The junction passage the route's scenario is centred on."""
    trigger = episode.file.scenarios[0].trigger_s
    return next(p for p in junction_passages(episode.route, episode.map) if abs(p.s_in - trigger) < 1)


def ego_front_s(episode: Episode, view) -> float:
    return episode.ego_s + view.ego.length / 2


def lateral_to_route(episode: Episode, xy, hint: float) -> tuple[float, float]:
    return episode.route.project(xy, hint=hint, window=80.0)


def test_catalogue_has_the_core_types_and_the_leaderboards():
    """The 16 core types (the demo's and the benches') and the Leaderboard 2.0 types added since,
    by their leaderboard names: 40 in all."""
    added = {
        "EnterActorFlow", "MergerIntoSlowTraffic", "InterurbanActorFlow",
        "SignalizedJunctionRightTurn", "NonSignalizedJunctionLeftTurn", "NonSignalizedJunctionRightTurn",
        "PriorityAtJunction", "BlockedIntersection", "VehicleTurningRoute", "VehicleTurningRoutePedestrian",
        "CrossingBicycleFlow",
        "ParkedObstacleTwoWays", "AccidentTwoWays", "ConstructionObstacleTwoWays", "VehicleOpensDoorTwoWays",
        "ParkingCutIn", "StaticCutIn", "ParkingCrossingPedestrian", "ControlLoss",
        "HazardAtSideLane", "HazardAtSideLaneTwoWays", "InvadingTurn", "InterurbanAdvancedActorFlow",
        "HighwayExit",
    }  # fmt: skip
    assert len(CORE_SCENARIOS) == 16 and set(CORE_SCENARIOS) | added == set(SCENARIOS)
    assert len(SCENARIOS) == 40 and tuple(SCENARIOS)[:16] == CORE_SCENARIOS
    assert all(cls.summary and cls.worlds for cls in SCENARIOS.values())


@pytest.mark.e2e
def test_light_turns_red_as_the_ego_arrives(routes):
    cache, made = routes
    ep = Episode(made["SignalizedJunctionStraight"], cache)
    passage = scenario_passage(ep)
    seen_green = False
    for view in drive(ep, 9.0):
        signal = view.lane_signal(passage.entry_lane, ep.map.lanes[passage.exit_lane].road)
        seen_green |= signal is Signal.GREEN_PRIORITY
        if ego_front_s(ep, view) >= passage.s_in:
            assert signal is Signal.RED and seen_green
            return
    pytest.fail("the ego never reached the light")


@pytest.mark.e2e
def test_left_turn_on_green_meets_the_oncoming_stream(routes):
    # On a permissive green, the oncoming stream's first car is timed to where the turn crosses
    # its path: an ego that turns without giving way (the naive agent) is hit by it.
    cache, made = routes
    ep = Episode(made["SignalizedJunctionLeftTurn"], cache)
    passage = scenario_passage(ep)
    signals = []
    for view in drive_naive(ep):
        if ego_front_s(ep, view) < passage.s_in:
            signals.append(view.lane_signal(passage.entry_lane, ep.map.lanes[passage.exit_lane].road))
        if hit_by_scenario_car(ep) or ep.ego_s > ep.scenarios[0].movement.ego_at + 15.0:
            break
    assert signals[-1] is Signal.GREEN
    assert hit_by_scenario_car(ep)


def hit_by_scenario_car(ep: Episode) -> bool:
    return any(e.kind is EventKind.COLLISION_VEHICLE and e.other.startswith("scn.") for e in ep.world.events)


@pytest.mark.e2e
def test_priority_traffic_arrives_at_the_unsignalised_junction(routes):
    cache, made = routes
    ep = Episode(made["NonSignalizedJunction"], cache)
    passage = scenario_passage(ep)
    assert ep.map.lanes[passage.via_lane].must_yield
    for view in drive(ep, 8.0):
        if hit_by_scenario_car(ep) or ego_front_s(ep, view) > passage.s_out + 10.0:
            break
    # The car with right of way is timed to where its path crosses the ego's: an ego that does not
    # yield meets it there.
    assert hit_by_scenario_car(ep)


@pytest.mark.e2e
def test_the_priority_traffic_takes_its_way_from_a_naive_ego_in_the_junction(routes):
    """Not only from a blind one at constant speed: the naive baseline slows into its turn and is
    inside the junction when the car with right of way arrives, which SUMO would have brake for
    it (speed-mode bit 5) and so pass the naive baseline through unharmed."""
    cache, _ = routes
    route = catalogue_route("NonSignalizedJunction", "eval", 0, 2121732202, cache)  # docs/results.md's seed
    score = drive_route(route, naive_agent(), cache)
    assert any(i.type == "collisions_vehicle" for i in score.infractions), score.infractions


@pytest.mark.e2e
def test_opposite_vehicle_runs_its_red_light(routes):
    cache, made = routes
    ep = Episode(made["OppositeVehicleTakingPriority"], cache)
    passage = scenario_passage(ep)
    sim = ep.world.sim
    for view in drive(ep, 8.0):
        runners = [v for v in view.vehicles.ids if v.startswith("scn.")]
        for vid in runners:
            lane = ep.map.lanes.get(sim.vehicle.getLaneID(vid))
            if lane is not None and lane.junction == passage.junction:
                entry = ep.map.lanes[lane.predecessors[0]]
                assert view.lane_signal(entry.id) is Signal.RED  # it entered against its red
                assert ep.ego_s < passage.s_out  # while the ego was still coming or crossing
        if hit_by_scenario_car(ep):
            return  # timed to where the paths cross: it meets an ego that drives on blindly
    pytest.fail("no vehicle ran the light into the ego's path")


@pytest.mark.e2e
def test_stop_sign_junction_gets_other_traffic(routes):
    cache, made = routes
    ep = Episode(made["StopSign"], cache)
    passage = scenario_passage(ep)
    assert passage.entry_lane in ep.map.lane_stop_signs
    centre = np.array(ep.map.junctions[passage.junction].centre)
    closest = np.inf
    for view in drive(ep, 7.0):
        for i in (k for k, vid in enumerate(view.vehicles.ids) if vid.startswith("scn.")):
            closest = min(closest, np.hypot(*(view.vehicles.xy[i] - centre)))
        if ep.ego_s >= passage.s_out:
            break
    assert closest < 30.0


@pytest.mark.e2e
@pytest.mark.parametrize("name", ["PedestrianCrossing", "DynamicObjectCrossing"])
def test_walker_enters_the_egos_lane_ahead_of_it(routes, name):
    cache, made = routes
    ep = Episode(made[name], cache)
    trigger = ep.file.scenarios[0].trigger_s
    for view in drive(ep, 8.0):
        if ep.ego_s >= trigger:
            break
        for i, pid in enumerate(view.walkers.ids):
            if not pid.startswith("scn."):
                continue
            s, lateral = lateral_to_route(ep, view.walkers.xy[i], trigger)
            half = ep.map.lanes[ep.route.lane_at(s)].width / 2
            if abs(lateral) < half and s > ep.ego_s + view.ego.length / 2:
                if name == "DynamicObjectCrossing":
                    assert any(o.kind == "parked_car" for o in view.obstacles)
                return
    pytest.fail("no scenario walker entered the ego's lane before the ego got there")


@pytest.mark.e2e
@pytest.mark.parametrize("name", ["ParkedObstacle", "Accident", "ConstructionObstacle"])
def test_obstacles_block_the_egos_lane(routes, name):
    cache, made = routes
    ep = Episode(made[name], cache)
    trigger = ep.file.scenarios[0].trigger_s
    view = next(drive(ep, 8.0))
    in_lane = []
    for o in view.obstacles:
        s, lateral = ep.route.project((o.x, o.y), hint=trigger)
        if abs(s - trigger) < 20 and abs(lateral) < ep.map.lanes[ep.route.lane_at(s)].width / 2:
            in_lane.append(o.kind)
    assert in_lane
    hidden = [v for v in ep.world.sim.vehicle.getIDList() if v.startswith("hidden.")]
    assert hidden and not any(v.startswith("hidden.") for v in view.vehicles.ids)
    lane = ep.map.lanes[ep.route.lane_at(trigger)]
    if lane.left is None:  # two-way road: an oncoming stream to wait for
        oncoming = set()
        for view in drive(ep, 8.0, seconds=20.0):
            oncoming |= {v for v in view.vehicles.ids if "oncoming" in v}
        assert oncoming


@pytest.mark.e2e
def test_background_car_queued_behind_a_blocked_lane_is_sent_round(tmp_path):
    """A background car whose route turns off from the lane a parked car blocks would stay queued
    behind it for good (SUMO keeps it in its strategic lane), and the ego behind it: the scenario
    sends it into the next lane to pass."""
    rf = catalogue_route("ParkedObstacle", "eval", 1, 0, tmp_path)  # three lanes, the right one blocked
    ep = Episode(rf, tmp_path)
    ep.reset()
    trigger = rf.scenarios[0].trigger_s
    lane = ep.map.lanes[ep.route.lane_at(trigger)]
    assert lane.left is not None
    at = lane_position(ep.map, lane.id, ep.route.point_at(trigger))
    # A road reached only from the blocked lane: the car must leave from it, past the parked car.
    only_ours = [
        r for r in next_roads(ep.map, lane.road) if set(connections(ep.map, lane.road, r)) == {lane.id}
    ]
    assert only_ours
    add_vehicle(ep.world, "bg.turning", [lane.road, only_ours[0]], lane.index, at - 35.0, 8.0)
    sim, seen, passed = ep.world.sim, False, False
    for _ in range(int(40.0 / ep.world.dt)):  # the ego stands at its start, far away
        ep.step(Control(brake=1.0))
        on_road = "bg.turning" in sim.vehicle.getIDList() and sim.vehicle.getRoadID("bg.turning") == lane.road
        if on_road:
            seen = True
        elif seen:
            passed = True  # left the road at its far end: it got past the parked car
            break
    assert seen and passed


@pytest.mark.e2e
def test_door_opens_into_the_lane_as_the_ego_comes_near(routes):
    cache, made = routes
    ep = Episode(made["VehicleOpensDoor"], cache)
    trigger = ep.file.scenarios[0].trigger_s
    for view in drive(ep, 8.0):
        doors = [o for o in view.obstacles if o.kind == "door"]
        if doors:
            assert 0 < trigger - ep.ego_s <= 35.0  # opened near, not at the start
            tip = doors[0].corners()
            laterals = [ep.route.project(c, hint=trigger)[1] for c in tip]
            assert max(laterals) > -ep.map.lanes[ep.route.lane_at(trigger)].width / 2 + 0.3  # into the lane
            return
    pytest.fail("the door never opened")


@pytest.mark.e2e
def test_leading_vehicle_brakes_hard_and_stops(routes):
    cache, made = routes
    ep = Episode(made["HardBrake"], cache)
    decels, stopped_ahead = [], False
    for view in drive(ep, 7.0):
        ids = [i for i, v in enumerate(view.vehicles.ids) if v.endswith(".lead")]
        if not ids:
            continue
        lead = view.vehicles[ids[0]]
        decels.append(lead.accel)
        s, _ = ep.route.project((lead.x, lead.y), hint=ep.ego_s + 20, window=100.0)
        if lead.speed < 0.1 and s > ep.ego_s + 5:
            stopped_ahead = True
            break
    assert min(decels) <= -5.0 and stopped_ahead


@pytest.mark.e2e
def test_parking_exit_starts_between_parked_cars(routes):
    cache, made = routes
    ep = Episode(made["ParkingExit"], cache)
    view = ep.reset()
    assert view.ego.speed == 0.0
    heading = np.array([np.cos(view.ego.yaw), np.sin(view.ego.yaw)])
    ego = np.array([view.ego.x, view.ego.y])
    along = sorted(
        float((np.array([o.x, o.y]) - ego) @ heading) for o in view.obstacles if o.kind == "parked_car"
    )
    assert len(along) == 2 and -10 < along[0] < -4 and 4 < along[1] < 10  # one behind, one ahead
    lane = ep.map.lanes[ep.route.lane_at(0.0)]
    assert lane.right is None and lane.left is not None


@pytest.mark.e2e
def test_highway_merge_meets_mainline_traffic(routes):
    cache, made = routes
    ep = Episode(made["HighwayMerge"], cache)
    assert ep.map.lanes[ep.route.lane_at(0.0)].road.startswith("onramp")
    passage = scenario_passage(ep)
    merge = ep.route.point_at(passage.s_in)
    for view in drive(ep, 14.0):
        if ego_front_s(ep, view) >= passage.s_in:
            mainline = set(approaches(ep.map, passage.junction)) - {ep.map.lanes[passage.entry_lane].road}
            assert mainline
            gaps = [
                np.hypot(*(xy - merge))
                for vid, xy in zip(view.vehicles.ids, view.vehicles.xy, strict=True)
                if vid.startswith("scn.")
            ]
            assert gaps and min(gaps) < 60.0
            return
    pytest.fail("the ego never reached the merge")


@pytest.mark.e2e
def test_cut_in_vehicle_ends_up_close_ahead_in_the_egos_lane(routes):
    cache, made = routes
    ep = Episode(made["HighwayCutIn"], cache)
    for view in drive(ep, 15.0):
        ids = [i for i, v in enumerate(view.vehicles.ids) if ".cutter" in v]
        if not ids:
            continue
        s, lateral = ep.route.project(view.vehicles.xy[ids[0]], hint=ep.ego_s, window=60.0)
        if abs(lateral) < 0.5 and 0.0 < s - ep.ego_s < 30.0:
            return
    pytest.fail("the cut-in vehicle never got into the ego's lane close ahead")


@pytest.mark.e2e
def test_a_cut_in_car_gone_before_its_cut_is_replaced_not_a_crash(routes):
    """A cutter that leaves SUMO before it cuts in (as one does that reaches the end of its roads;
    it crashed a learned agent's route) is not SUMO's to withdraw any more: the route goes on, and
    a new cutter is spawned."""
    cache, made = routes
    ep = Episode(made["HighwayCutIn"], cache)
    gone = None
    for view in drive(ep, 15.0):
        cutters = [v for v in view.vehicles.ids if ".cutter" in v]
        if gone is None and cutters:
            gone = cutters[0]
            ep.world.sim.vehicle.remove(gone)  # gone from SUMO, as a car that has arrived
        elif gone is not None and any(c != gone for c in cutters):
            return
    pytest.fail("no new cutter after the first one was gone" if gone else "no cutter was spawned")


@pytest.mark.e2e
def test_emergency_vehicle_closes_in_from_behind(routes):
    cache, made = routes
    ep = Episode(made["YieldToEmergencyVehicle"], cache)
    gaps = []
    for view in drive(ep, 8.0):
        ids = [i for i, v in enumerate(view.vehicles.ids) if v.endswith(".ev")]
        if ids:
            ev = view.vehicles[ids[0]]
            assert ev.kind.value == "emergency"
            s, _ = ep.route.project((ev.x, ev.y), hint=ep.ego_s - 40, window=80.0)
            gaps.append(ep.ego_s - s)
        if len(gaps) >= 100:
            break
    assert len(gaps) >= 100 and gaps[0] > 30.0 and gaps[-1] < gaps[0] - 20.0 and gaps[-1] > 0


@pytest.mark.e2e
def test_same_route_file_gives_the_same_actor_trajectories(routes):
    cache, made = routes
    runs = []
    for _ in range(2):
        ep = Episode(made["PedestrianCrossing"], cache)
        track = []
        for k, view in enumerate(drive(ep, 8.0, seconds=15.0)):
            if k % 20 == 0:
                track.append(
                    (
                        view.vehicles.ids,
                        view.vehicles.xy.round(6).tolist(),
                        view.walkers.ids,
                        view.walkers.xy.round(6).tolist(),
                    )
                )
        runs.append(track)
    assert runs[0] == runs[1]
