"""The Leaderboard 2.0 junction types added for issue 21, in real SUMO, each on one generated route:
its actors do their part (the ego blind, driven by test_scenarios.drive), the expert drives it cleanly
with the hazard in its plan (the labels and commentary are made of the plan), and an agent that
ignores the hazard fails it."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest

from datagen.drive import drive_route
from datagen.episode import Episode
from datagen.routes.generate import catalogue_route
from datagen.scenarios import CORE_SCENARIOS, SCENARIOS
from datagen.worlds.events import EventKind
from datagen.worlds.traffic import BACKGROUND_PREFIX
from expert.agents import ExpertAgent, naive_agent
from expert.plan import LeadingType, Plan, Source
from expert.roadgraph import approaches
from expert.world import ActorKind, Signal
from tests.test_scenarios import drive, drive_naive, scenario_passage

STREAMS = ("SignalizedJunctionRightTurn", "NonSignalizedJunctionLeftTurn", "NonSignalizedJunctionRightTurn")
AFTER_TURN = ("VehicleTurningRoute", "VehicleTurningRoutePedestrian")
NEW = (*STREAMS, "PriorityAtJunction", "BlockedIntersection", *AFTER_TURN, "CrossingBicycleFlow")


def test_the_junction_types_are_in_the_catalogue_after_the_core_ones():
    assert set(NEW) <= set(SCENARIOS) and not set(NEW) & set(CORE_SCENARIOS)
    assert all(SCENARIOS[name].summary and SCENARIOS[name].worlds == ("town",) for name in NEW)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("junction-maps")


@pytest.fixture(scope="module")
def made(cache):
    out = {}
    for name in NEW:
        out[name] = catalogue_route(name, "train", 0, 0, cache)
    return out


def hit_by_scenario_actor(episode: Episode) -> bool:
    kinds = (EventKind.COLLISION_VEHICLE, EventKind.COLLISION_WALKER)
    return any(e.kind in kinds and e.other.startswith("scn.") for e in episode.world.events)


def scenario_ids(view) -> list[int]:
    return [i for i, vid in enumerate(view.vehicles.ids) if vid.startswith("scn.")]


# -- the actors do their part --------------------------------------------------------------------


@pytest.mark.e2e
@pytest.mark.parametrize("name", STREAMS)
def test_the_stream_meets_an_ego_that_does_not_give_way(made, cache, name):
    """Timed to where the paths meet, for an ego that drives the turn as a car does (slowing into
    it, which the timing counts on) and ignores the stream: the stream's first vehicle hits it."""
    ep = Episode(made[name], cache)
    passage = scenario_passage(ep)
    assert ep.map.lanes[passage.via_lane].must_yield or passage.entry_lane in ep.map.lane_signals
    signals = []
    for view in drive_naive(ep):
        if passage.entry_lane in ep.map.lane_signals and ep.ego_s < passage.s_in:
            signals.append(view.lane_signal(passage.entry_lane, ep.map.lanes[passage.exit_lane].road))
        if hit_by_scenario_actor(ep) or ep.ego_s > ep.scenarios[0].movement.ego_at + 15.0:
            break
    assert hit_by_scenario_actor(ep)  # timed to where the paths meet, and it does not yield
    if signals:  # at a light, the ego has a green it must give way on
        assert signals[-1] is Signal.GREEN


@pytest.mark.e2e
def test_the_stream_finds_its_source_and_the_egos_entry_clear(cache):
    # An eval route where a background car stood on the stream's source lane, so its timed first
    # car was never inserted, and another waited at the junction ahead of the ego, holding it back
    # until the stream had passed: the blind ego got through (as LB2, the scenario clears both).
    ep = Episode(catalogue_route("NonSignalizedJunctionLeftTurn", "eval", 1, 2121732202, cache), cache)
    spawned_at = timed = None
    for view in drive_naive(ep):
        scn, sim = ep.scenarios[0], ep.world.sim
        if view.time < 1.0:
            entry = ep.route.lanes[: ep.route.index_at(scn.trigger_s) + 1]
            assert not [
                v
                for ln in entry
                for v in sim.lane.getLastStepVehicleIDs(ln)
                if v.startswith(BACKGROUND_PREFIX)
            ]
        if scn.spawned and spawned_at is None:
            spawned_at, timed = view.time, scn.timed
        if spawned_at is not None and view.time > spawned_at + 1.0:
            break
    assert timed is not None and timed in view.vehicles.ids  # inserted at once, where it was placed
    assert scn.movement.roads[0] in ep.world.closed_roads


@pytest.mark.e2e
def test_priority_at_junction_holds_every_other_approach_red(made, cache):
    ep = Episode(made["PriorityAtJunction"], cache)
    passage = scenario_passage(ep)
    ego_road = ep.map.lanes[passage.entry_lane].road
    exit_road = ep.map.lanes[passage.exit_lane].road
    others = [r for r in approaches(ep.map, passage.junction) if r != ego_road]
    checked = 0
    for view in drive(ep, 8.0):
        if passage.s_in - 5.0 < ep.ego_s < passage.s_out:
            assert view.lane_signal(passage.entry_lane, exit_road) is Signal.GREEN_PRIORITY
            for road in others:
                lanes = [
                    ln for ln in ep.map.lanes.values() if ln.road == road and ln.id in ep.map.lane_signals
                ]
                assert all(view.lane_signal(ln.id) is Signal.RED for ln in lanes)
            checked += 1
        if ep.ego_s > passage.s_out:
            break
    assert checked > 5


@pytest.mark.e2e
def test_the_blocker_stands_in_the_exit_then_leaves(made, cache):
    ep = Episode(made["BlockedIntersection"], cache)
    passage = scenario_passage(ep)
    rf = ep.file.scenarios[0]
    stood, left_at, near_at = [], None, None
    for view in drive(ep, 0.0, seconds=2.0):  # the ego stands at its start
        (i,) = scenario_ids(view)
        s, lateral = ep.route.project(view.vehicles.xy[i], hint=passage.s_out + 8.0, window=40.0)
        stood.append((view.vehicles.speed[i], s, lateral))
    speeds, s, lateral = map(np.array, zip(*stood, strict=True))
    assert speeds.max() < 0.05 and abs(lateral).max() < 0.5  # standing in the ego's exit lane...
    assert passage.s_out < s.min() - 2.0 < passage.s_out + 10.0  # ...just past the junction
    # Driven up to it (and into it, blind), it goes stop_time seconds after the ego came near.
    for view in drive(ep, 6.0, seconds=60.0):
        ids = scenario_ids(view)
        if near_at is None and ids and s.min() - (ep.ego_s + view.ego.length / 2) < 14.0:
            near_at = view.time
        if ids and view.vehicles.speed[ids[0]] > 1.0:
            left_at = view.time
            break
    assert hit_by_scenario_actor(ep)  # a blind ego drives into it
    assert near_at is not None and left_at is not None
    assert left_at - near_at == pytest.approx(rf.params["stop_time"], abs=2.0)


@pytest.mark.e2e
@pytest.mark.parametrize("name", AFTER_TURN)
def test_someone_crosses_the_road_the_ego_turns_into(made, cache, name):
    ep = Episode(made[name], cache)
    passage = scenario_passage(ep)
    half = ep.map.lanes[passage.exit_lane].width / 2
    for view in drive(ep, 7.0):
        actors = view.walkers if name.endswith("Pedestrian") else view.vehicles
        for i, aid in enumerate(actors.ids):
            if not aid.startswith("scn."):
                continue
            if name == "VehicleTurningRoute":
                assert actors.kinds[i] is ActorKind.BICYCLE
            s, lateral = ep.route.project(actors.xy[i], hint=passage.s_out + 10.0, window=30.0)
            if abs(lateral) < half and s > ep.ego_s + view.ego.length / 2:
                assert s > passage.s_out + 5.0  # past the junction, on the road turned into
                return
    pytest.fail("nobody crossed into the ego's lane ahead of it after the turn")


@pytest.mark.e2e
def test_bicycles_ride_through_their_red_across_the_egos_turn(made, cache):
    ep = Episode(made["CrossingBicycleFlow"], cache)
    passage = scenario_passage(ep)
    sim, through_red = ep.world.sim, set()
    for view in drive_naive(ep):
        for i in scenario_ids(view):
            assert view.vehicles.kinds[i] is ActorKind.BICYCLE
            lane = ep.map.lanes.get(sim.vehicle.getLaneID(view.vehicles.ids[i]))
            if lane is not None and lane.junction == passage.junction:
                if view.lane_signal(lane.predecessors[0]) is Signal.RED:
                    through_red.add(view.vehicles.ids[i])
        if hit_by_scenario_actor(ep) or ep.ego_s > ep.scenarios[0].movement.ego_at + 15.0:
            break
    assert through_red and hit_by_scenario_actor(ep)


# -- the expert drives them; an agent that ignores the hazard does not ---------------------------


@dataclass
class Hazard:
    """What the expert's plan shows while it deals with a type's hazard."""

    leading: LeadingType
    source: Source | None  # None: any
    flag: Callable[[Plan], bool]
    words: str  # in the commentary


def _crossing(p: Plan) -> bool:
    return p.hazards.vehicle_crossing or p.hazards.vehicle_oncoming


HAZARDS = {
    "SignalizedJunctionRightTurn": Hazard(LeadingType.VEHICLE, Source.PRIORITY, _crossing, "priority"),
    "NonSignalizedJunctionLeftTurn": Hazard(
        LeadingType.VEHICLE, Source.PRIORITY, lambda p: p.hazards.vehicle_oncoming, "priority"
    ),
    "NonSignalizedJunctionRightTurn": Hazard(LeadingType.VEHICLE, Source.PRIORITY, _crossing, "priority"),
    "BlockedIntersection": Hazard(
        LeadingType.VEHICLE, Source.AHEAD, lambda p: p.hazards.vehicle_leading, "stopped car"
    ),
    "VehicleTurningRoute": Hazard(LeadingType.VEHICLE, None, _crossing, "bicycle crossing your path"),
    "VehicleTurningRoutePedestrian": Hazard(
        LeadingType.WALKER, None, lambda p: p.hazards.walker, "pedestrian crossing your path"
    ),
    "CrossingBicycleFlow": Hazard(LeadingType.VEHICLE, None, _crossing, "bicycle crossing your path"),
}


def clean(score) -> bool:
    bad = ("collisions", "red_light", "stop_infraction")
    return score.status == "Completed" and not any(i.type.startswith(bad) for i in score.infractions)


@pytest.mark.e2e
@pytest.mark.parametrize("name", NEW)
def test_the_expert_handles_the_junction_type(made, cache, name):
    agent, seen = ExpertAgent(), []

    def observe(tick):
        seen.append((tick.view, tick.episode.ego_s, agent.plan))

    score = drive_route(made[name], agent, cache, observer=observe)
    assert clean(score), [i.type for i in score.infractions]
    if name == "PriorityAtJunction":  # no hazard: it keeps going through the junction it has
        ep = Episode(made[name], cache)
        passage = scenario_passage(ep)
        crossing = [v.ego.speed for v, s, _ in seen if passage.s_in - 20.0 < s < passage.s_out]
        assert crossing and min(crossing) > 2.0
        return
    hazard = HAZARDS[name]
    dealing = [
        p
        for _, _, p in seen
        if p.leading.type is hazard.leading
        and p.leading.id.startswith("scn.")
        and hazard.source in (None, p.leading.source)
    ]
    assert dealing, "the hazard never led the plan"
    assert any(hazard.flag(p) for p in dealing)
    assert any(hazard.words in p.commentary for p in dealing)


NAIVE_FAILS = AFTER_TURN  # the streams' naive collisions: tested above


@pytest.mark.e2e
@pytest.mark.parametrize("name", NAIVE_FAILS)
def test_the_naive_agent_fails_the_junction_type(made, cache, name):
    """Not for BlockedIntersection, whose naive agent stops behind the blocker (it keeps the car
    ahead), nor PriorityAtJunction, which has no hazard to ignore."""
    score = drive_route(made[name], naive_agent(), cache)
    assert any(i.type.startswith("collisions") for i in score.infractions)


@pytest.mark.e2e
def test_the_expert_waiting_for_the_bicycles_never_pushes_on_into_one_that_rides(cache):
    # An eval route of a seed the expert was not tuned on: it stands at the crossing while the
    # bicycles ride through their red, long enough to push on (as it does against a car waiting
    # for it); pushing on into a bicycle that is riding was the collision.
    rf = catalogue_route("CrossingBicycleFlow", "eval", 0, 777, cache)
    score = drive_route(rf, ExpertAgent(), cache)
    assert score.status == "Completed"
    assert not [i for i in score.infractions if i.type.startswith("collisions")]
