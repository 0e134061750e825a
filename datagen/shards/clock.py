"""The shards' clock: the log time at which each route's shard starts.

A frame's `time` in the labels and the state is seconds since its route started (the simulation's
clock, the same for the same route file); its messages are logged at `start + time`. The start is a
stable, readable instant derived from the route file alone, so a route collected twice (or driven by
the expert and by a model, `eval --record`) lines up on Foxglove's timeline, and two routes never
share one: route number k (the digits that end its id, 0 where there are none) starts on day k after
EPOCH, at the quarter hour of the day its scenario type and split own (96 slots: 48 types):

    HardBrake-train-0003: 4 January 2025, 06:00 UTC (day 3; HardBrake is ROUTE_TYPES[12], slot 2 * 12 + 0)

A route longer than SLOT_S (none is close: Leaderboard 2.0's timeout ends a 200 m route within
about 9 minutes) would run into the next slot on the timeline, nothing worse. Shards of schema 2
were logged from 0 (1 January 1970); `shard_start_ns` reads either.
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING

from datagen.routes.file import SPLITS
from datagen.scenarios import CORE_SCENARIOS, SCENARIOS
from datagen.worlds.highway_scenes import TYPES as HIGHWAY_TYPES

if TYPE_CHECKING:
    from datagen.routes.file import RouteFile

EPOCH_NS = 1_735_689_600 * 10**9  # 2025-01-01T00:00:00Z
DAY_S = 86_400
SLOT_S = 900  # one quarter hour of a day per (scenario type, split)
# Every type a route can have, in a fixed order: each new type goes at the end, so the slots of
# the ones before it stay where they are (the catalogue past the core types after highway-env's).
ROUTE_TYPES = (
    "multi",
    *CORE_SCENARIOS,
    *HIGHWAY_TYPES,
    *(name for name in SCENARIOS if name not in CORE_SCENARIOS),
)
START_KEY = "start_time_ns"  # the `dataset` metadata record's key for a shard's start
_NUMBER = re.compile(r"(\d+)$")


def route_start_ns(route: RouteFile) -> int:
    """The log time (ns since 1970) at which `route`'s shard starts."""
    number = _NUMBER.search(route.id)
    slot = 2 * ROUTE_TYPES.index(route.scenario) + SPLITS.index(route.split)
    day = int(number[1]) if number else 0
    return EPOCH_NS + (day * DAY_S + slot * SLOT_S) * 10**9


def log_time_ns(start_ns: int, time_s: float) -> int:
    """The log time of a frame `time_s` seconds into a route that started at `start_ns`."""
    return start_ns + round(time_s * 1e9)


def shard_start_ns(dataset_meta: dict[str, str]) -> int:
    """A shard's start from its `dataset` metadata record (0 in a shard of schema 2)."""
    return int(dataset_meta.get(START_KEY, 0))
