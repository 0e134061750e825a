"""Route files for highway-env's scenarios (highway, merge, roundabout, intersection, exit).

highway-env's roads are fixed per environment, so a route is the environment's configuration (drawn
per route: traffic density, lane count, the intersection's destination...) plus the course the ego
drives through it. The ego starts where the environment itself puts its ego for the route's seed
(read from a reset here), except on the exit scenario, which starts it in the left-most of six
lanes: there it starts level with that, in the right-most lane, one lane change from the exit. Train
and eval differ by seeds and drawn configurations; the roads are the same.
"""

from __future__ import annotations

import random
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from datagen.camera.weather import WEATHERS
from datagen.routes.file import RouteFile
from datagen.routes.generate import route_seed
from datagen.routes.plan import plan_route
from datagen.scenarios import ScenarioSpec
from datagen.worlds.highway_map import lane_id
from datagen.worlds.highway_scenes import KINDS, SIM_HZ, HighwayKind, HighwayScene

SPAWN_PER_SECOND = 0.6  # highway-env's intersection spawn chance per (1 Hz) step, kept at our 20 Hz


@dataclass(frozen=True)
class Course:
    """The ego's part of a route: roads, start lane, where it ends on the last road, and the route
    position the scenario centres on (its trigger)."""

    roads: tuple[str, ...]
    start_lane: str
    end_s: float
    trigger: Callable[[float], float]  # start_s -> trigger_s


def _config(kind: str, rng: random.Random) -> dict:
    """The configuration drawn for one route, on top of highway-env's defaults."""
    if kind == "highway":
        return {"lanes_count": rng.choice([3, 4]), "vehicles_count": rng.randint(30, 50),
                "vehicles_density": round(rng.uniform(1.0, 1.5), 2)}  # fmt: skip
    if kind == "intersection":
        return {"destination": rng.choice(["o1", "o2", "o3"]), "initial_vehicle_count": rng.randint(8, 12),
                "spawn_probability": SPAWN_PER_SECOND / SIM_HZ}  # fmt: skip
    if kind == "exit":
        return {"lanes_count": rng.choice([3, 4]), "vehicles_count": rng.randint(15, 25),
                "vehicles_density": round(rng.uniform(1.0, 1.5), 2)}  # fmt: skip
    return {}


def _course(kind: str, config: dict, ego_lane: tuple[str, str, int], rng: random.Random) -> Course:
    if kind == "highway":
        return Course(("0>1",), lane_id(ego_lane), 0.0, lambda s0: 150.0)  # end_s set from the start below
    if kind == "merge":
        return Course(
            ("a>b", "b>c", "c>d"), lane_id(ego_lane), rng.uniform(100.0, 140.0), lambda s0: 230.0 - s0
        )
    if kind == "roundabout":
        ring = ("se>ex", "ex>ee", "ee>nx", "nx>ne", "ne>wx")
        exit_at = rng.choice([1, 3, 5])  # first, second or third exit: right, straight on, left
        node = ring[exit_at - 1].split(">")[1]
        roads = ("ser>ses", "ses>se", *ring[:exit_at], f"{node}>{node}s", f"{node}s>{node}r")
        return Course(roads, lane_id(ego_lane), rng.uniform(40.0, 80.0), lambda s0: 127.5 - s0 + 17.0)
    if kind == "intersection":
        d = config["destination"][1:]
        return Course(
            ("o0>ir0", f"il{d}>o{d}"), lane_id(ego_lane), rng.uniform(30.0, 60.0), lambda s0: 100.0 - s0
        )
    if kind == "exit":
        right = ("0", "1", config["lanes_count"] - 1)
        return Course(
            ("0>1", "1>2", "2>exit"), lane_id(right), rng.uniform(60.0, 120.0), lambda s0: 400.0 - s0
        )
    raise ValueError(kind)


def highway_route(kind: HighwayKind, rid: str, seed: int, split: str) -> RouteFile:
    """One route on a highway-env scenario, fully determined by (kind, rid, seed, split)."""
    from datagen.worlds.highway import make_env, scene_roadmap

    rng = random.Random(seed)
    scene = HighwayScene(
        kind.env, {"simulation_frequency": SIM_HZ, "policy_frequency": SIM_HZ, **_config(kind.name, rng)}
    )
    env = make_env(scene)
    env.reset(seed=seed)
    ego = env.vehicle
    course = _course(kind.name, scene.config, ego.lane_index, rng)
    roadmap = scene_roadmap(scene)
    start_s = round(float(ego.lane.local_coordinates(ego.position)[0]), 3)
    end_s = course.end_s or start_s + rng.uniform(250.0, 400.0)
    route = plan_route(roadmap, course.roads, course.start_lane, start_s, end_s, source=rid)
    speed = min(float(ego.speed), roadmap.lanes[course.start_lane].speed_limit)
    env.close()
    return RouteFile(
        id=rid,
        split=split,
        seed=seed,
        weather=rng.choice(WEATHERS),
        map=None,
        roads=course.roads,
        start_lane=course.start_lane,
        start_s=start_s,
        end_s=round(end_s, 3),
        start_speed=round(speed, 3),
        scenarios=(ScenarioSpec(kind.type, round(course.trigger(start_s), 2), {}),),
        world="highway",
        length_m=round(route.length, 1),
        highway=scene,
    )


def highway_routes(
    names: tuple[str, ...], per_scenario: int, seed: int, split: str, progress=None
) -> list[RouteFile]:
    """`per_scenario` routes of each named kind (KINDS), in a stable order."""
    return list(iter_highway_routes(names, per_scenario, seed, split, progress))


def iter_highway_routes(
    names: tuple[str, ...], per_scenario: int, seed: int, split: str, progress=None
) -> Iterator[RouteFile]:
    """The routes of `highway_routes` one at a time (written as they are made)."""
    for name in names:
        kind = KINDS[name]
        for k in range(per_scenario):
            rid = f"{kind.type}-{split}-{k:04d}"
            yield highway_route(kind, rid, route_seed(split, seed, rid), split)
            if progress:
                progress()
