"""The traffic-flow scenarios (EnterActorFlow, MergerIntoSlowTraffic, InterurbanActorFlow) and the
expert's merge onto a highway, in real SUMO: the flows do their part, the expert gets through them
with no collision, and a driver blind to them does not."""

from __future__ import annotations

import numpy as np
import pytest

from datagen.drive import drive_route
from datagen.episode import Episode
from datagen.routes.generate import route_seed, single_route
from datagen.scenarios import SCENARIOS
from expert.agents import ExpertAgent
from expert.controllers import RouteFollower
from expert.plan import LeadingType
from expert.world import Control

pytestmark = pytest.mark.e2e  # every test here drives SUMO

# Each type's route and flow id marker; a blind driver's steady speed that meets the flow (the
# highway flows run at 55 % / 40 % of the limit: a blind car too slow is caught from behind, one too
# fast drives into the slow queue).
FLOWS = {
    "EnterActorFlow": 8.0,
    "MergerIntoSlowTraffic": 16.0,
    "InterurbanActorFlow": 7.0,
}


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("flow-maps")


@pytest.fixture(scope="module")
def routes(cache):
    made = {}
    for name in FLOWS:
        rid = f"{name}-train-0000"
        made[name] = single_route(SCENARIOS[name], rid, route_seed("train", 0, rid), "train", cache)
    return made


def eval_route(cache, name: str, seed: int, k: int):
    rid = f"{name}-eval-{k:04d}"
    return single_route(SCENARIOS[name], rid, route_seed("eval", seed, rid), "eval", cache)


def collisions(score) -> list[str]:
    return [i.detail for i in score.infractions if i.type.startswith("collisions")]


def flow_ids(ids, name: str) -> list[str]:
    return [v for v in ids if v.startswith(f"scn.{name}.")]


class BlindDriver:
    """Follows the route at a steady speed and looks at nothing: the driver the flows punish."""

    def __init__(self, speed: float) -> None:
        self.speed = speed

    def reset(self, episode) -> None:
        self.episode, self.follower = episode, RouteFollower(episode.world.dt)

    def act(self, view) -> Control:
        route = self.episode.route
        i = route.index_at(self.episode.ego_s)
        return self.follower.control(view.ego, route.points[i : i + 80], self.speed)


@pytest.mark.parametrize("name", sorted(FLOWS))
def test_the_flow_streams_through_at_its_speed_and_spacing(cache, routes, name):
    rf = routes[name]
    spec = rf.scenarios[0]
    ep = Episode(rf, cache)
    view = ep.reset()
    driver = BlindDriver(0.0)  # the ego stands: the flow goes on regardless
    driver.reset(ep)
    seen: dict[str, list[tuple[float, np.ndarray, float]]] = {}
    for _ in range(int(12.0 / view.dt)):
        view = ep.step(driver.act(view))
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
    rf = routes[name]
    plans = []
    agent = ExpertAgent()
    score = drive_route(rf, agent, cache, observer=lambda tick: plans.append(agent.plan))
    assert score.status == "Completed" and score.route_completion == 100.0
    bad = [i.type for i in score.infractions if i.type not in ("min_speed_infraction", "outside_route_lanes")]
    assert bad == []
    # The flow reaches the labels: a flow car led the plan, flagged as the hazard it is, and said.
    led = [p for p in plans if p.leading.type is LeadingType.VEHICLE and f"scn.{name}." in p.leading.id]
    assert led
    assert any(
        p.hazards.vehicle_crossing or p.hazards.vehicle_oncoming or p.hazards.vehicle_leading for p in led
    )
    assert any("car" in p.commentary for p in led)


@pytest.mark.parametrize("name", sorted(FLOWS))
def test_a_driver_blind_to_the_flow_collides_with_it(cache, routes, name):
    score = drive_route(routes[name], BlindDriver(FLOWS[name]), cache)
    assert any(detail.startswith(f"scn.{name}.") for detail in collisions(score))


def test_expert_lets_a_main_road_car_closing_from_behind_pass_before_merging(cache):
    # An eval route of a seed the expert was not tuned on (issue 21): on the acceleration lane a
    # main-road car closes from behind at twice the ego's speed just as the route's lane change
    # begins. The expert looked only ahead and changed lanes into its side.
    rf = eval_route(cache, "HighwayMerge", 36770, 1)
    score = drive_route(rf, ExpertAgent(), cache)
    assert score.status == "Completed" and collisions(score) == []
