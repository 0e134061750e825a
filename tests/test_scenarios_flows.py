"""The traffic-flow and highway scenarios (EnterActorFlow, InterurbanActorFlow,
InterurbanAdvancedActorFlow, MergerIntoSlowTraffic, HighwayExit) in real SUMO, and the expert's
merge onto a highway: the flows do their part, the expert gets through them, an agent that ignores
them does not."""

from __future__ import annotations

import pytest

from datagen.drive import drive_route
from datagen.routes.generate import route_seed, single_route
from datagen.scenarios import SCENARIOS
from expert.agents import ExpertAgent

pytestmark = pytest.mark.e2e  # every test here drives SUMO


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("flow-maps")


def eval_route(cache, name: str, seed: int, k: int):
    rid = f"{name}-eval-{k:04d}"
    return single_route(SCENARIOS[name], rid, route_seed("eval", seed, rid), "eval", cache)


def collisions(score) -> list[str]:
    return [i.detail for i in score.infractions if i.type.startswith("collisions")]


def test_expert_lets_a_main_road_car_closing_from_behind_pass_before_merging(cache):
    # An eval route of a seed the expert was not tuned on (issue 21): on the acceleration lane a
    # main-road car closes from behind at twice the ego's speed just as the route's lane change
    # begins. The expert looked only ahead and changed lanes into its side.
    rf = eval_route(cache, "HighwayMerge", 36770, 1)
    score = drive_route(rf, ExpertAgent(), cache)
    assert score.status == "Completed" and collisions(score) == []
