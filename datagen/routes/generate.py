"""The route generator: short routes centred on one scenario, and longer routes with three.

For a scenario type it draws a map from the split's pool, walks the road graph at random, asks the
type where on that walk it fits (`Scenario.candidates`), and cuts the walk down to the stretch from
`pre_distance` before the trigger to `post_distance` after it. Train and eval draw from disjoint
map seeds and route seeds, so evaluation never sees a training map; a configuration with its own
`map` (an imported town, say) puts every route on that one map instead.
"""

from __future__ import annotations

import hashlib
import random
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from datagen.camera.weather import WEATHERS
from datagen.errors import InputError
from datagen.maps import MapSpec, build_map
from datagen.maps.roadmap import load_roadmap
from datagen.routes.file import RouteFile
from datagen.routes.plan import plan_route
from datagen.scenarios import SCENARIOS, Scenario, ScenarioSpec
from datagen.worlds.traffic import TrafficSpec
from expert.roadgraph import connections, lane_position, next_roads, reverse_road, road_lanes
from expert.route import Route
from expert.world import RoadMap

SINGLE_LENGTH = (150.0, 400.0)
MULTI_LENGTH = (500.0, 1000.0)
MULTI_SPACING = 100.0  # metres between the triggers of a multi-scenario route
ATTEMPTS = 400
END_BEFORE_LINE = 12.0  # metres a route ends before the end of its last lane
SPLIT_MAP_SEED = {"train": 0, "eval": 1000}


class GenerationError(RuntimeError):
    """No route could be made (a scenario type the split's maps cannot host)."""


def map_pool(split: str, family: str) -> list[MapSpec]:
    """The maps a split draws from. Eval maps have seeds no train map has."""
    base = SPLIT_MAP_SEED[split]
    if family == "highway":
        return [
            MapSpec(
                kind="highway", seed=base + i, size=2, block=1200.0, lanes=(2, 3), speeds_kmh=(80.0, 110.0)
            )
            for i in range(2)
        ]
    kinds = ("grid", "spider", "random", "grid")
    return [
        MapSpec(kind=kind, seed=base + i, size=4, block=160.0, lanes=(1, 3), speeds_kmh=(30.0, 60.0))
        for i, kind in enumerate(kinds)
    ]


def route_seed(split: str, seed: int, key: str) -> int:
    """A route's own seed from (split, generator seed, which route): 31 bits, as SUMO takes a C int;
    the split sets the top one, so train and eval seeds never meet."""
    digest = int(hashlib.sha256(f"{split}/{seed}/{key}".encode()).hexdigest()[:8], 16)
    return (digest & (2**30 - 1)) | ((1 << 30) if split == "eval" else 0)


@dataclass(frozen=True)
class GenerateConfig:
    scenarios: tuple[str, ...]
    per_scenario: int = 1
    multi: int = 0
    seed: int = 0
    split: str = "train"
    map: MapSpec | None = None  # every route on this map rather than the split's pool


def generate_routes(cfg: GenerateConfig, map_cache: Path, progress=None) -> list[RouteFile]:
    """All routes of a configuration, in a stable order: per type then the multi-scenario ones."""
    return list(iter_routes(cfg, map_cache, progress))


def iter_routes(cfg: GenerateConfig, map_cache: Path, progress=None) -> Iterator[RouteFile]:
    """The routes of `generate_routes` one at a time, so a large set is written as it is made
    rather than held in memory until the end.

    On the split's pool a type that cannot be placed is an error (the pool is made to host every
    type); on a map of the user's own (`cfg.map`) it is skipped: a real town need not have a
    motorway merge."""
    for name in cfg.scenarios:
        for k in range(cfg.per_scenario):
            try:
                route = catalogue_route(name, cfg.split, k, cfg.seed, map_cache, cfg.map)
            except GenerationError:
                if cfg.map is None:
                    raise
                break
            yield route
            if progress:
                progress()
    counts = dict.fromkeys(cfg.scenarios, 0)
    for k in range(cfg.multi):
        rid = f"multi-{cfg.split}-{k:04d}"
        seed = route_seed(cfg.split, cfg.seed, rid)
        try:
            route = multi_route(cfg.scenarios, counts, rid, seed, cfg.split, map_cache, cfg.map)
        except GenerationError:
            if cfg.map is None:
                raise
            return
        for t in route.scenario_types:
            counts[t] += 1
        yield route
        if progress:
            progress()


def catalogue_route(
    name: str, split: str, k: int, seed: int, map_cache: Path, on: MapSpec | None = None
) -> RouteFile:
    """Route `k` of scenario type `name`, as `datagen routes --split SPLIT --seed SEED` makes it (a
    test or a bench rebuilds one route of a set without the rest)."""
    rid = f"{name}-{split}-{k:04d}"
    return single_route(SCENARIOS[name], rid, route_seed(split, seed, rid), split, map_cache, on)


def single_route(
    cls: type[Scenario], rid: str, seed: int, split: str, map_cache: Path, on: MapSpec | None = None
) -> RouteFile:
    """A route centred on one scenario of type `cls`, on a map of the split's pool (or on `on`)."""
    rng = random.Random(seed)
    for _ in range(ATTEMPTS):
        spec = rng.choice([on] if on else map_pool(split, rng.choice(cls.worlds)))
        roadmap = load_roadmap(build_map(spec, map_cache).net_file)
        walk = _walk(roadmap, rng, 900.0)
        if walk is None:
            continue
        pre, post = rng.uniform(*cls.pre_distance), rng.uniform(*cls.post_distance)
        found = [(max(lo, pre), min(hi, walk.length - post)) for lo, hi in cls.candidates(walk, roadmap)]
        found = [(lo, hi) for lo, hi in found if lo <= hi]
        if not found:
            continue
        trigger = rng.uniform(*rng.choice(found))
        cut = _cut(roadmap, walk, trigger - pre, trigger + post, [trigger])
        if cut is None:
            continue
        route, roads, lane, start_s, end_s, (t,) = cut
        if not SINGLE_LENGTH[0] <= route.length <= SINGLE_LENGTH[1] or not _fits(cls, route, roadmap, t):
            continue
        return _route_file(
            rid,
            split,
            seed,
            rng,
            spec,
            roads,
            lane,
            start_s,
            end_s,
            route,
            [ScenarioSpec(cls.name, round(t, 2), cls.draw_params(rng))],
        )
    raise GenerationError(
        f"could not place {cls.name} on {on.name if on else f'any {split} map'} in {ATTEMPTS} attempts"
    )


def multi_route(
    names: tuple[str, ...],
    counts: dict[str, int],
    rid: str,
    seed: int,
    split: str,
    map_cache: Path,
    on: MapSpec | None = None,
) -> RouteFile:
    """Three scenarios on one route; the types used least so far go first, to keep counts balanced."""
    rng = random.Random(seed)
    classes = [
        SCENARIOS[n] for n in names if SCENARIOS[n].pre_distance[1] > 0
    ]  # not ParkingExit: it starts a route
    for _ in range(ATTEMPTS):
        family = rng.choice(sorted({w for c in classes for w in c.worlds}))
        spec = rng.choice([on] if on else map_pool(split, family))
        roadmap = load_roadmap(build_map(spec, map_cache).net_file)
        walk = _walk(roadmap, rng, 1600.0)
        if walk is None:
            continue
        options = [c for c in classes if family in c.worlds]
        rng.shuffle(options)
        options.sort(key=lambda c: counts.get(c.name, 0))
        chosen: list[tuple[float, type[Scenario]]] = []
        for cls in options:
            for lo, hi in cls.candidates(walk, roadmap):
                s = (
                    rng.uniform(max(lo, cls.pre_distance[0]), hi)
                    if hi >= max(lo, cls.pre_distance[0])
                    else None
                )
                if s is not None and all(abs(s - t) >= MULTI_SPACING for t, _ in chosen):
                    chosen.append((s, cls))
                    break
            if len(chosen) == 3:
                break
        if len(chosen) < 3:
            continue
        chosen.sort(key=lambda c: c[0])
        first, last = chosen[0], chosen[-1]
        s0 = first[0] - rng.uniform(*first[1].pre_distance)
        s1 = last[0] + rng.uniform(*last[1].post_distance)
        if s0 < 0 or s1 > walk.length:
            continue
        cut = _cut(roadmap, walk, s0, s1, [s for s, _ in chosen])
        if cut is None:
            continue
        route, roads, lane, start_s, end_s, triggers = cut
        if not MULTI_LENGTH[0] <= route.length <= MULTI_LENGTH[1]:
            continue
        if not all(_fits(cls, route, roadmap, t) for t, (_, cls) in zip(triggers, chosen, strict=True)):
            continue
        scenarios = [
            ScenarioSpec(cls.name, round(t, 2), cls.draw_params(rng))
            for t, (_, cls) in zip(triggers, chosen, strict=True)
        ]
        return _route_file(rid, split, seed, rng, spec, roads, lane, start_s, end_s, route, scenarios)
    raise GenerationError(f"could not place three scenarios of {', '.join(names)} on a {split} route")


def _fits(cls: type[Scenario], route: Route, roadmap: RoadMap, trigger: float) -> bool:
    """The cut route still offers the type its place (within a metre of where the walk had it)."""
    return any(lo - 1.0 <= trigger <= hi + 1.0 for lo, hi in cls.candidates(route, roadmap))


def _walk(roadmap: RoadMap, rng: random.Random, length: float) -> Route | None:
    """A random drive through the road graph, no U-turns and no road twice, of about `length` metres."""
    roads = sorted({ln.road for ln in roadmap.driving_lanes() if ln.junction is None})
    road = rng.choice(roads)
    walk, total = [road], roadmap.lanes[road_lanes(roadmap, road)[0]].length
    while total < length:
        back = reverse_road(roadmap, walk[-1])
        options = sorted(r for r in next_roads(roadmap, walk[-1]) if r not in walk and r != back)
        if not options:
            break
        walk.append(rng.choice(options))
        total += roadmap.lanes[road_lanes(roadmap, walk[-1])[0]].length
    if len(walk) < 2:
        return None
    starts = sorted(connections(roadmap, walk[0], walk[1]))
    try:
        return plan_route(roadmap, tuple(walk), rng.choice(starts))
    except InputError:  # a walk the planner cannot follow (a lane-level dead end): draw another
        return None


def _cut(roadmap: RoadMap, walk: Route, s0: float, s1: float, marks: list[float]):
    """The part of `walk` from s0 to s1 as a route of its own: (route, roads, start lane, start_s,
    end_s, the marks' positions on it). Ends inside a junction move back to the lane before it."""
    i0, i1 = walk.index_at(max(s0, 0.0)), walk.index_at(min(s1, walk.length))
    while i0 > 0 and roadmap.lanes[walk.lanes[i0]].junction is not None:
        i0 -= 1
    while i1 > i0 and roadmap.lanes[walk.lanes[i1]].junction is not None:
        i1 -= 1
    start_lane, end_lane = walk.lanes[i0], walk.lanes[i1]
    start_s = lane_position(roadmap, start_lane, walk.points[i0])
    # End well before the stop line at the lane's end: the route must not finish with the ego's
    # front over a line it had no reason to stop at.
    end_s = min(
        lane_position(roadmap, end_lane, walk.points[i1]), roadmap.lanes[end_lane].length - END_BEFORE_LINE
    )
    if start_s >= roadmap.lanes[start_lane].length - 1.0 or end_s < 1.0:
        return None
    roads: list[str] = []
    for lane_id in walk.lanes[i0 : i1 + 1]:
        lane = roadmap.lanes[lane_id]
        if lane.junction is None and (not roads or roads[-1] != lane.road):
            roads.append(lane.road)
    if roads[-1] != roadmap.lanes[end_lane].road:
        return None
    try:
        route = plan_route(roadmap, tuple(roads), start_lane, start_s, end_s)
    except InputError:
        return None
    offset = float(walk.s[i0])
    return route, tuple(roads), start_lane, start_s, end_s, [max(0.0, m - offset) for m in marks]


def _route_file(rid, split, seed, rng, spec, roads, lane, start_s, end_s, route, scenarios) -> RouteFile:
    highway = spec.kind == "highway"
    traffic = TrafficSpec(
        vehicles=rng.randint(20, 45) if highway else rng.randint(25, 60),
        walkers=0 if highway else rng.randint(20, 50),
    )
    return RouteFile(
        id=rid,
        split=split,
        seed=seed,
        weather=rng.choice(WEATHERS),
        map=spec,
        roads=roads,
        start_lane=lane,
        start_s=round(start_s, 3),
        end_s=round(end_s, 3),
        traffic=traffic,
        scenarios=tuple(scenarios),
        length_m=round(route.length, 1),
    )
