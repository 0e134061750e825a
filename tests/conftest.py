"""Shared fixtures: small real SUMO maps built once per test session into a temporary cache."""

from __future__ import annotations

import numpy as np
import pytest

from cli.main import main
from datagen.maps import MapSpec, build_map
from datagen.worlds.sumo import EgoStart, SumoWorld
from datagen.worlds.traffic import TrafficSpec
from expert.geometry import wrap_angle
from expert.world import LaneKind, RoadMap

EMPTY = TrafficSpec(vehicles=0, walkers=0)


@pytest.fixture(scope="session")
def map_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("maps")


@pytest.fixture(scope="session")
def routes(tmp_path_factory):
    """Two short train route files (HardBrake-train-0000, StopSign-train-0000); read them only."""
    out = tmp_path_factory.mktemp("routes")
    args = ["datagen", "routes", "--out", str(out), "--scenarios", "HardBrake,StopSign", "--split", "train"]
    assert main(args) == 0
    return out


def _world(map_cache, **junctions) -> SumoWorld:
    spec = MapSpec(
        kind="grid", seed=5, size=3, block=200.0, lanes=(2, 2), speeds_kmh=(50.0, 50.0), junctions=junctions
    )
    return SumoWorld(build_map(spec, map_cache))


@pytest.fixture(scope="session")
def light_world(map_cache) -> SumoWorld:
    """A 3x3 grid of two-lane roads where every junction of three or more roads has a light."""
    return _world(map_cache, traffic_light=1.0)


@pytest.fixture(scope="session")
def stop_world(map_cache) -> SumoWorld:
    """The same grid with all-way stops."""
    return _world(map_cache, allway_stop=1.0)


def straight_on(roadmap: RoadMap, lane_id: str) -> tuple[str, ...]:
    """The lane's road and the road that continues straight on after it."""
    lane = roadmap.lanes[lane_id]
    heading = _heading(lane.centre)
    best = None
    for via in lane.successors:
        for nxt in roadmap.lanes[via].successors:
            turn = abs(wrap_angle(_heading(roadmap.lanes[nxt].centre) - heading))
            if best is None or turn < best[0]:
                best = (turn, roadmap.lanes[nxt].road)
    return (lane.road, best[1]) if best else (lane.road,)


def _heading(centre: np.ndarray) -> float:
    d = centre[-1] - centre[0]
    return float(np.arctan2(d[1], d[0]))


def controlled_lane(roadmap: RoadMap, lanes: dict) -> str:
    """A right-most driving lane into a controlled junction, on a long road that continues straight."""
    for lane_id in sorted(lanes):
        lane = roadmap.lanes[lane_id]
        right = roadmap.lanes.get(f"{lane.road}_0")
        if lane.right is None and right is not None and right.kind is LaneKind.SIDEWALK and lane.length > 150:
            if len(straight_on(roadmap, lane_id)) == 2:
                return lane_id
    raise AssertionError("no suitable lane")


def start_before_line(roadmap: RoadMap, lane_id: str, metres: float, speed: float) -> EgoStart:
    lane = roadmap.lanes[lane_id]
    return EgoStart(route=straight_on(roadmap, lane_id), lane=lane_id, s=lane.length - metres, speed=speed)


@pytest.fixture(scope="session")
def train_index(routes, map_cache, tmp_path_factory):
    """Two collected routes (HardBrake, StopSign) and their bucket index, for the trainer and the
    learned agent: with a validation fraction of 0.5 one route trains and one is held out."""
    from buckets.definitions import BucketConfig
    from buckets.index import build_index
    from datagen.collect import CollectConfig, collect_route

    data = tmp_path_factory.mktemp("train_data")
    for name in ("HardBrake-train-0000", "StopSign-train-0000"):
        collect_route(routes / f"{name}.toml", data, map_cache, CollectConfig())
    build_index(data, data / "index.parquet", BucketConfig())
    return data / "index.parquet"
