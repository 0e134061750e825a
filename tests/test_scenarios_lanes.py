"""The Leaderboard 2.0 types about lanes, in real SUMO: obstacles passed through the oncoming lane
(the TwoWays variants), slow bicycles at the lane's edge (HazardAtSideLane, and its TwoWays),
oncoming cars over the centre line (InvadingTurn), cars pulling out of a parking spot or a stopped
queue (ParkingCutIn, StaticCutIn), a walker from in front of a parked car
(ParkingCrossingPedestrian), and the ego's own controls perturbed (ControlLoss). Per type: its
actors do their part, the expert drives it cleanly, and an agent ignoring the hazard fails it (the
naive baseline, which sees the car ahead only; where that is enough, a blind route follower, or one
that holds the wheel; InvadingTurn's cars leave a blind ego no collision, only a near miss). And the
expert's two-way passes lose nothing to outside-route-lanes on a route where they used to."""

from __future__ import annotations

import numpy as np
import pytest

from datagen.drive import drive_route
from datagen.episode import Episode
from datagen.routes.generate import catalogue_route
from datagen.worlds.events import EventKind
from expert.agents import ExpertAgent, naive_agent
from expert.controllers import RouteFollower
from expert.roadgraph import reverse_road
from expert.world import Control

pytestmark = pytest.mark.e2e  # every test here drives SUMO

TWO_WAYS = (
    "ParkedObstacleTwoWays",
    "AccidentTwoWays",
    "ConstructionObstacleTwoWays",
    "VehicleOpensDoorTwoWays",
)
PARKED = ("ParkingCutIn", "StaticCutIn", "ParkingCrossingPedestrian")
SIDE = ("HazardAtSideLane", "HazardAtSideLaneTwoWays")
EXCUSED = ("min_speed_infraction",)


@pytest.fixture(scope="module")
def routes(tmp_path_factory):
    cache = tmp_path_factory.mktemp("lanes-maps")
    made = {}
    for name in (*TWO_WAYS, *PARKED, *SIDE, "InvadingTurn", "ControlLoss"):
        made[name] = catalogue_route(name, "train", 0, 0, cache)
    # An eval route of a fresh seed where the expert's two-way pass used to end head-on with the
    # scenario's oncoming car (inserted ahead of it after it had pulled out): the scenario timed out
    # and the rest of the pass counted as outside route lanes.
    made["Accident"] = catalogue_route("Accident", "eval", 0, 9137, cache)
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


def expert_drive(cache, route_file):
    """The expert's score on a route, and its plan (what the labels record) and |lateral offset|
    from the route at every tick."""
    agent = ExpertAgent()
    plans, laterals = [], []

    def observe(tick):
        plans.append(agent.plan)
        laterals.append(abs(tick.episode.lateral))

    score = drive_route(route_file, agent, cache, observer=observe)
    assert score.status == "Completed"
    assert all(i.type in EXCUSED for i in score.infractions), score.infractions
    return plans, laterals


def naive_fails(cache, route_file):
    naive = drive_route(route_file, naive_agent(), cache)
    assert any(i.type.startswith("collisions") for i in naive.infractions)
    assert naive.driving_score_b2d <= 60.0


@pytest.mark.parametrize("name", TWO_WAYS)
def test_expert_passes_through_the_oncoming_lane_and_the_naive_baseline_does_not(routes, name):
    cache, made = routes
    plans, _ = expert_drive(cache, made[name])
    # The hazard reaches the labels: the obstacle leads while it waits, then the swerved path.
    assert any(p.leading.type == "obstacle" and p.hazards.obstacle for p in plans)
    assert any(p.changed_route for p in plans)
    naive_fails(cache, made[name])


@pytest.mark.parametrize("name", ["ParkingCutIn", "StaticCutIn"])
def test_standing_car_pulls_out_just_ahead_and_a_blind_ego_hits_it(routes, name):
    cache, made = routes
    ep = Episode(made[name], cache)
    trigger = made[name].scenarios[0].trigger_s
    lane = ep.map.lanes[ep.route.lane_at(trigger)]
    cutter = f"scn.{name}.{int(trigger)}.cutter"
    laterals = []
    for view in follow(ep, lambda s: 8.0, seconds=30.0):
        if view.time < 0.1:  # standing beside the lane, out of it
            cars = [o for o in view.obstacles if o.id.startswith("scn.")]
            sides = [ep.route.project((o.x, o.y), hint=trigger, window=60.0)[1] for o in cars]
            assert cars and all(d < -(lane.width / 2 + 0.9) for d in sides)
        if cutter in view.vehicles.ids:
            xy = view.vehicles.xy[view.vehicles.index(cutter)]
            s, lateral = ep.route.project(xy, hint=trigger, window=60.0)
            assert s > ep.ego_s  # it pulls out ahead of the ego...
            laterals.append(lateral)
        if any(e.kind is EventKind.COLLISION_VEHICLE and e.other == cutter for e in ep.world.events):
            break
    assert (
        laterals and laterals[0] < -(lane.width / 2) and abs(laterals[-1]) < lane.width / 2
    )  # ...into its lane
    assert any(e.other == cutter for e in ep.world.events)  # in time to meet the blind ego


@pytest.mark.parametrize("name", ["ParkingCutIn", "StaticCutIn"])
def test_expert_brakes_for_the_car_pulling_out(routes, name):
    cache, made = routes
    plans, _ = expert_drive(cache, made[name])
    cutter = f"scn.{name}.{int(made[name].scenarios[0].trigger_s)}.cutter"
    led = [p for p in plans if p.leading.id == cutter]
    assert led and any(p.target_speed < 0.7 * p.speed_limit for p in led)  # it slowed down for it


def test_walker_steps_out_from_in_front_of_the_parked_car(routes):
    cache, made = routes
    name = "ParkingCrossingPedestrian"
    ep = Episode(made[name], cache)
    trigger = made[name].scenarios[0].trigger_s
    half = ep.map.lanes[ep.route.lane_at(trigger)].width / 2
    for view in follow(ep, lambda s: 8.0, seconds=30.0):
        if view.time < 0.1:
            (car,) = [o for o in view.obstacles if o.id.startswith("scn.")]
            s, lateral = ep.route.project((car.x, car.y), hint=trigger, window=40.0)
            assert lateral + car.width / 2 < -half  # parked clear of the lane
            gap = made[name].scenarios[0].params["car_gap"]
            assert trigger - (s + car.length / 2) == pytest.approx(
                gap, abs=0.2
            )  # the walker just past its front
        if any(e.kind is EventKind.COLLISION_WALKER for e in ep.world.events):
            return
    pytest.fail("the walker never met the blind ego")


def test_expert_yields_to_the_walker_from_the_parked_car_and_the_naive_baseline_does_not(routes):
    cache, made = routes
    plans, _ = expert_drive(cache, made["ParkingCrossingPedestrian"])
    assert any(p.leading.type == "walker" and p.hazards.walker for p in plans)
    naive_fails(cache, made["ParkingCrossingPedestrian"])


class HoldsTheWheel:
    """Follows the route until the ControlLoss trigger, then holds the wheel straight: it ignores
    what the bad road does to its heading (the stretch past the trigger is straight)."""

    def reset(self, episode) -> None:
        self.episode, self.follower = episode, RouteFollower()
        self.trigger = episode.file.scenarios[0].trigger_s

    def act(self, view) -> Control:
        ep = self.episode
        i = ep.route.index_at(ep.ego_s)
        control = self.follower.control(view.ego, ep.route.points[i : i + 80], 8.0)
        return control if ep.ego_s < self.trigger else Control(0.0, control.throttle, control.brake)


def test_control_loss_throws_the_ego_off_its_lane_unless_it_steers_back(routes):
    cache, made = routes
    rf = made["ControlLoss"]
    spots = [rf.scenarios[0].trigger_s + rf.scenarios[0].params[k] for k in ("first", "second", "third")]
    laterals = []

    def observe(tick):
        laterals.append((tick.episode.ego_s, abs(tick.episode.lateral)))

    score = drive_route(rf, HoldsTheWheel(), cache, observer=observe)
    before = max(d for s, d in laterals if s < spots[0] - 2.5)
    assert before < 0.2  # held straight, it kept its lane until the first spot...
    assert any(
        i.type in ("outside_route_lanes", "collisions_layout") for i in score.infractions
    )  # ...not after
    plans, expert_laterals = expert_drive(cache, rf)
    assert not any(p.changed_route for p in plans)  # nothing to go around: the expert steers back
    assert max(expert_laterals) < 0.75


@pytest.mark.parametrize("name", SIDE)
def test_bicycles_ride_at_the_lane_edge_then_stop_and_a_blind_ego_hits_one(routes, name):
    cache, made = routes
    ep = Episode(made[name], cache)
    spec = made[name].scenarios[0]
    half = ep.map.lanes[ep.route.lane_at(spec.trigger_s)].width / 2
    track: dict[str, list[tuple[float, float]]] = {}
    for view in follow(ep, lambda s: 8.0, seconds=40.0):
        for i, vid in enumerate(view.vehicles.ids):
            if ".bicycle" in vid:
                s, lateral = ep.route.project(view.vehicles.xy[i], hint=spec.trigger_s + 20.0, window=120.0)
                track.setdefault(vid, []).append((s, float(view.vehicles.speed[i]), lateral))
    assert len(track) == 2
    # SUMO inserts a rider on the lane's centre and it is placed on its path from the next tick (a
    # jump SUMO reads as speed for that tick): from the tick after that, it does its part.
    track = {vid: points[2:] for vid, points in track.items()}
    for points in track.values():
        laterals = np.array(points)[:, 2]
        assert laterals == pytest.approx(-0.55 * half, abs=0.15 * half)  # at the right edge
    starts = sorted(points[0][0] for points in track.values())
    assert starts[1] - starts[0] == pytest.approx(spec.params["gap"], abs=0.5)
    for points in track.values():
        s, speed, _ = np.array(points).T
        assert speed.max() < 3.2  # 10 km/h...
        assert s[-1] - s[0] == pytest.approx(spec.params["ride"], rel=0.1)  # ...for the ride...
        assert speed[-1] == 0.0  # ...then standing
    assert any(
        e.kind is EventKind.COLLISION_VEHICLE and ".bicycle" in e.other for e in ep.world.events
    )  # in the blind ego's way


@pytest.mark.parametrize("name", SIDE)
def test_expert_passes_the_bicycles_and_the_naive_baseline_stays_behind_them(routes, name):
    cache, made = routes
    plans, laterals = expert_drive(cache, made[name])
    assert any(p.changed_route for p in plans)  # around them, not behind them for good
    assert any("cyclists" in p.commentary for p in plans)
    naive = drive_route(made[name], naive_agent(), cache)
    assert naive.status != "Completed" and naive.driving_score_b2d <= 70.0  # blocked behind them


def beside(ep: Episode, view) -> list[tuple[float, float]]:
    """(lateral offset from the route, body-to-body gap to the ego) of InvadingTurn's cars beside it."""
    out = []
    for i, vid in enumerate(view.vehicles.ids):
        if ".car" in vid:
            s, lateral = ep.route.project(view.vehicles.xy[i], hint=ep.ego_s, window=30.0)
            if abs(s - ep.ego_s) < 4.0:
                gap = lateral - view.vehicles.width[i] / 2 - (ep.lateral + view.ego.width / 2)
                out.append((lateral, float(gap)))
    return out


def test_invading_cars_come_past_the_cones_over_the_centre_line_and_brush_a_blind_ego(routes):
    cache, made = routes
    spec = made["InvadingTurn"].scenarios[0]
    ep = Episode(made["InvadingTurn"], cache)
    lane = ep.map.lanes[ep.route.lane_at(spec.trigger_s)]
    width, limit = lane.width, lane.speed_limit
    source = spec.trigger_s + spec.params["distance"] + 30.0
    first_seen: dict[str, float] = {}
    gaps = []
    for view in follow(ep, lambda s: 8.0, seconds=60.0):
        if view.time < 0.1:
            cones = [ep.route.project((o.x, o.y), hint=source - 40.0, window=80.0) for o in view.obstacles]
            assert len(cones) == 10  # at the oncoming lane's kerb side, 5 m apart from 15 m past the source
            assert sorted(source - s for s, _ in cones) == pytest.approx(np.arange(15.0, 65.0, 5.0), abs=0.3)
            assert all(d == pytest.approx(width + 0.4 * width, abs=0.1) for _, d in cones)
        for i, vid in enumerate(view.vehicles.ids):
            if ".car" not in vid:
                continue
            first_seen.setdefault(vid, ep.ego_s)
            s, lateral = ep.route.project(view.vehicles.xy[i], hint=ep.ego_s + 60.0, window=200.0)
            if s < source - 5.0:  # on its way (SUMO inserts it on the lane's centre at the source)
                # Its centre offset + half the lane - 0.7 m left of the oncoming lane's: its side over
                # the centre line, inside the ego's lane.
                assert lateral == pytest.approx(width / 2 + 0.7 - spec.params["offset"], abs=0.05)
                assert lateral - view.vehicles.width[i] / 2 < width / 2 - 0.3
                assert view.vehicles.speed[i] == pytest.approx(limit, abs=0.2)
        gaps += [gap for _, gap in beside(ep, view)]
    assert len(first_seen) >= 3 and min(first_seen.values()) >= spec.trigger_s - 1.0  # from the trigger on
    assert max(first_seen.values()) < source  # and no more once the ego is at the source
    # LB2's offset leaves a blind ego in the middle of its lane no collision (these cars are 0.5 m
    # over the centre line; 1.9 m wide, the ego's side is 0.8 m inside it): it brushes past each.
    assert gaps and max(gaps) < 0.4
    assert not any(e.kind is EventKind.COLLISION_VEHICLE for e in ep.world.events)


def test_expert_keeps_right_within_its_lane_and_slows_for_the_invading_cars(routes):
    cache, made = routes
    route_file = made["InvadingTurn"]
    agent = ExpertAgent()
    rows = []

    def observe(tick):
        ep, view = tick.episode, tick.view
        half = ep.map.lanes[ep.route.lane_at(ep.ego_s)].width / 2
        rows.append((ep.lateral, half - view.ego.width / 2, beside(ep, view), agent.plan))

    score = drive_route(route_file, agent, cache, observer=observe)
    assert score.status == "Completed"
    assert all(i.type in EXCUSED for i in score.infractions), score.infractions
    passing = [(lateral, room, cars, plan) for lateral, room, cars, plan in rows if cars]
    assert passing
    assert min(gap for *_, cars, _ in passing for _, gap in cars) >= 0.7  # room beside each car...
    assert all(-room < lateral < 0.0 for lateral, room, *_ in passing)  # ...to the right, in its lane
    assert max(abs(lateral) for lateral, *_ in rows) < max(room for _, room, *_ in rows)
    kept = [plan for *_, plan in passing]
    assert all("Keep to the right" in p.commentary and p.changed_route for p in kept)
    assert all(p.target_speed <= 0.75 * p.speed_limit for p in kept)  # and slower
