"""What the episode needs from any world backend, so SUMO and highway-env stay interchangeable.

A world owns one simulation on one static `RoadMap`; `reset` starts a run with the ego at an
`EgoStart`, `step` advances it one tick by the ego's `Control`, and `events` lists what our own checks
(datagen.worlds.events) saw, which is all the scorer reads.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from datagen.worlds.events import Event
from expert.world import Control, RoadMap, WorldView


@dataclass(frozen=True)
class EgoStart:
    """Where the ego begins: `s` metres along `lane` (its centre there), heading along the lane.

    `route` is the sequence of roads it is meant to drive; the red-light check uses it to know which
    movement's signal applies at a junction.
    """

    route: tuple[str, ...]
    lane: str
    s: float = 10.0
    speed: float = 0.0


class World(Protocol):
    map: RoadMap
    dt: float
    events: list[Event]

    def reset(self, *, seed: int = 0, ego: EgoStart | None = None, **kwargs) -> WorldView: ...

    def step(self, control: Control | None = None) -> WorldView: ...

    def close(self) -> None: ...
