"""Agents that drive a route through `datagen.drive.drive_route`: the expert, and a naive baseline.

The naive agent is the expert with everything but lane following and the car ahead switched off:
it ignores lights, stop signs, walkers, obstacles and right of way. Its scores show what the
scenarios demand (an expert that scored like it would be testing nothing).
"""

from __future__ import annotations

from expert.config import ExpertConfig, PerceptionConfig
from expert.driver import Expert
from expert.plan import Plan
from expert.world import Control, WorldView


class ExpertAgent:
    def __init__(self, config: ExpertConfig | None = None, expert_class: type[Expert] = Expert) -> None:
        self.config = config
        self.expert_class = expert_class
        self.expert: Expert | None = None
        self._plan: Plan | None = None

    def reset(self, episode) -> None:
        self.expert = self.expert_class(episode.route, episode.map, self.config, dt=episode.world.dt)
        self._plan = None

    def act(self, view: WorldView) -> Control:
        control = self.expert.drive(view)
        self._plan = None
        return control

    @property
    def plan(self) -> Plan | None:
        """The plan behind the last `act`, built when first asked for (None before the first)."""
        if self._plan is None and self.expert is not None:
            self._plan = self.expert.plan()
        return self._plan


class _NaiveExpert(Expert):
    def _proposals(self, view, vehicles, walkers, lead):
        return []

    def _update_swerve(self, view, vehicles):
        pass


def naive_agent() -> ExpertAgent:
    return ExpertAgent(expert_class=_NaiveExpert)


def noisy_expert(noise: float) -> ExpertAgent:
    """The expert seeing other actors' positions with Gaussian noise of `noise` metres (and headings
    with noise / 10 radians): its trackers must carry it."""
    return ExpertAgent(
        ExpertConfig(perception=PerceptionConfig(observation_noise=noise, yaw_noise=noise / 10.0))
    )


AGENTS = {"expert": ExpertAgent, "naive": naive_agent}
