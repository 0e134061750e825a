"""The highway-env scenarios a route can be built on, as plain data (no highway_env import, so route
files load and validate without it).

A route file for highway-env stores a `HighwayScene`: the gymnasium id and the configuration dict the
environment is made with, exactly as passed; the route's seed is the one `env.reset` gets. The
scenario types below are what the file's [[scenarios]] entry, the shard folder and the index call it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

SIM_HZ = 20  # the project's tick (DESIGN: 20 Hz); highway-env simulates and is driven at it


@dataclass(frozen=True)
class HighwayKind:
    """One highway-env scenario: its route-file type, gymnasium id, and where its junction lies.

    `junction` names the node prefixes (from, to) of the roads that lie inside a junction (the turns
    through highway-env's intersection); no other scenario has one.
    """

    name: str  # short name, as `--scenarios` takes it
    type: str  # scenario type in route files, shard folders and the index
    env: str
    summary: str
    junction: tuple[str, str] | None = None


# The connected-lane versions (highway-env 1.12's newest of each) where gymnasium marks v0 out of date.
KINDS: dict[str, HighwayKind] = {
    k.name: k
    for k in (
        HighwayKind("highway", "HighwayEnvHighway", "highway-v0", "multi-lane highway in dense traffic"),
        HighwayKind("merge", "HighwayEnvMerge", "merge-v1", "on the highway past a ramp with a merging car"),
        HighwayKind("roundabout", "HighwayEnvRoundabout", "roundabout-v1", "through a two-lane roundabout"),
        HighwayKind(
            "intersection",
            "HighwayEnvIntersection",
            "intersection-v2",
            "turn or cross at a four-way priority junction",
            junction=("ir", "il"),
        ),
        HighwayKind("exit", "HighwayEnvExit", "exit-v1", "change to the exit lane and leave the highway"),
    )
}
TYPES: dict[str, HighwayKind] = {k.type: k for k in KINDS.values()}


@dataclass(frozen=True)
class HighwayScene:
    """A highway-env environment as a route file stores it: its gymnasium id and configuration."""

    env: str
    config: dict[str, Any] = field(default_factory=dict)

    @property
    def kind(self) -> HighwayKind:
        return next(k for k in KINDS.values() if k.env == self.env)
