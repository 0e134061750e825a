"""Driving one route closed-loop with any agent, and watching it the way the leaderboard does.

An agent is anything with `reset(episode)` and `act(view) -> Control`: the expert, the naive
baseline, a learned model. `drive_route` runs the episode to its end (completed, deviated, blocked
or timed out; datagen.monitor watches it by datagen.rules) and returns the route's score; the
collector (issue 6) and `drivebuckets eval` both drive through it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from datagen.episode import Episode
from datagen.monitor import RouteMonitor
from datagen.routes.file import RouteFile
from datagen.rules import RULES, ScoringRules
from datagen.scoring import RouteScore
from expert.world import Control, WorldView


class Agent(Protocol):
    def reset(self, episode: Episode) -> None: ...

    def act(self, view: WorldView) -> Control: ...


@dataclass
class Tick:
    """What one tick hands to an observer (the shard writer records these): the view the agent
    acted on, the control it chose from that view, and the episode before the step that control
    drives. So an image rendered from `view` and the agent's plan belong to the same instant (a
    recorded path is not one tick older than its image)."""

    view: WorldView
    control: Control
    episode: Episode


def drive_route(
    route_file: RouteFile,
    agent: Agent,
    map_cache: str | Path,
    source: str | None = None,
    observer: Callable[[Tick], None] | None = None,
    rules: ScoringRules = RULES["lb2"],
) -> RouteScore:
    """Drive one route with `agent` to its end by `rules` (a collision does not end it under the
    leaderboard's); `observer` sees every tick (for recording)."""
    episode = Episode(route_file, map_cache, source=source)
    view = episode.reset()
    agent.reset(episode)
    monitor = RouteMonitor(episode, rules)
    events = episode.world.events
    while not (episode.finished or monitor.status):
        control = agent.act(view)
        if observer is not None:
            observer(Tick(view, control, episode))
        seen = len(events)
        view = episode.step(control)
        events = episode.world.events
        monitor.observe(view, events[seen:])
    return monitor.finish(events, view)
