"""Scenarios that act on the ego itself rather than on other road users: ControlLoss."""

from __future__ import annotations

import math
import random

from datagen.scenarios.base import Scenario, stretch_intervals
from expert.route import Route
from expert.world import Control, RoadMap


class ControlLoss(Scenario):
    """Leaderboard 2.0's ControlLoss: at three spots past the trigger (bad road surface, CARLA's dirt
    debris) the ego's controls are perturbed while it is within `reach` metres of one, whatever
    agent drives: a steering offset of `steer_deg` road-wheel degrees (CARLA's 0.055 of a 70 degree
    lock) and a throttle offset of `throttle`, each of a sign drawn per spot, with Gaussian jitter.
    The agent must recover its lane."""

    name = "ControlLoss"
    summary = "the ego's steering and throttle are perturbed at three spots of bad road; recover the lane"
    defaults = {
        "first": 14.0,
        "second": 48.0,
        "third": 74.0,
        "reach": 2.0,
        "steer_deg": 3.85,
        "steer_std_deg": 1.05,
        "throttle": 0.03,
        "throttle_std": 0.01,
    }
    post_distance = (100.0, 150.0)

    @classmethod
    def candidates(cls, route: Route, roadmap: RoadMap) -> list[tuple[float, float]]:
        # Straight on past the last spot, so a lane lost there is the perturbation's doing.
        return stretch_intervals(route, roadmap, 10.0, 95.0)

    def setup(self) -> None:
        self.spots = [self.trigger_s + self.p[k] for k in ("first", "second", "third")]
        self.signs = [(self.rng.choice((-1.0, 1.0)), self.rng.choice((-1.0, 1.0))) for _ in self.spots]
        self.noise = random.Random(self.rng.random())
        self.max_steer = self.world.ego.params.max_steer

    def perturb(self, control: Control, ego_s: float) -> Control:
        for spot, (steer_sign, throttle_sign) in zip(self.spots, self.signs, strict=True):
            if abs(ego_s - spot) <= self.p["reach"]:
                steer = math.radians(
                    self.noise.gauss(steer_sign * self.p["steer_deg"], self.p["steer_std_deg"])
                )
                throttle = self.noise.gauss(throttle_sign * self.p["throttle"], self.p["throttle_std"])
                return Control(
                    control.steer + steer / self.max_steer, control.throttle + throttle, control.brake
                ).clipped()
        return control
