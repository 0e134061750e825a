"""Route files: one human-readable TOML file per route, from which a run is fully reproducible.

A file holds the map's parameters, the seed, the roads and where the ego starts and stops, the
traffic density, the weather, and each scenario with its trigger and jittered parameters. It does
not hold what can be derived (the lane-level path, commands, target points): those come from the
map and the roads on load, so a file can never disagree with its map.

`world` says which simulator runs it. A SUMO route has a [map] table and [traffic]; a highway-env
route has a [highway] table instead, the environment's gymnasium id and the configuration it is made
with (`env.reset` gets the route's seed), and one [[scenarios]] entry naming the scenario type
(datagen.worlds.highway_scenes), whose parameters are that configuration.

`RouteFile.load` validates everything that needs no map (fields, types, ranges, scenario names);
`Episode` then plans the route on the map, which reports roads that do not connect. Either way a bad
file is one InputError naming the file and the field.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tomli_w

from datagen.camera.weather import WEATHERS
from datagen.errors import InputError
from datagen.maps.spec import MapSpec
from datagen.scenarios import SCENARIOS, ScenarioSpec
from datagen.toml_io import parse_toml, read_toml
from datagen.validate import is_integer, is_number, refuse_unknown_keys, suggestion
from datagen.worlds.highway_scenes import SIM_HZ, TYPES, HighwayScene
from datagen.worlds.traffic import TrafficSpec

SCHEMA = 1
SPLITS = ("train", "eval")
WORLDS = ("sumo", "highway")
TOP_KEYS = ("schema", "id", "split", "seed", "world", "weather", "length_m", "map", "highway", "ego",
            "traffic", "scenarios")  # fmt: skip
EGO_KEYS = ("roads", "start_lane", "start_s", "end_s", "start_speed")
# The generator's ids, <type>-<split>-<number>: such an id names its split.
_ID_SPLIT = re.compile(r".+-(?P<split>train|eval)-\d+")


@dataclass(frozen=True)
class RouteFile:
    id: str
    split: str
    seed: int
    weather: str
    map: MapSpec | None  # SUMO routes; None on highway-env routes, whose scene is `highway`
    roads: tuple[str, ...]
    start_lane: str
    start_s: float
    end_s: float
    start_speed: float = 0.0
    traffic: TrafficSpec = TrafficSpec()
    scenarios: tuple[ScenarioSpec, ...] = ()
    world: str = "sumo"
    length_m: float = 0.0  # derived (the planned route's length), written for the reader
    highway: HighwayScene | None = None

    @property
    def scenario_types(self) -> list[str]:
        return [s.type for s in self.scenarios]

    @property
    def scenario(self) -> str:
        """The route's scenario type, or "multi" for a route of several: its shard's folder."""
        return self.scenario_types[0] if len(self.scenarios) == 1 else "multi"

    def to_toml(self) -> str:
        doc = {
            "schema": SCHEMA,
            "id": self.id,
            "split": self.split,
            "seed": self.seed,
            "world": self.world,
            "weather": self.weather,
            "length_m": round(self.length_m, 1),
            **({"map": self.map.to_dict()} if self.map is not None else {}),
            **(
                {"highway": {"env": self.highway.env, "config": dict(self.highway.config)}}
                if self.highway
                else {}
            ),
            "ego": {
                "roads": list(self.roads),
                "start_lane": self.start_lane,
                "start_s": round(self.start_s, 3),
                "end_s": round(self.end_s, 3),
                "start_speed": self.start_speed,
            },
            **(
                {"traffic": {"vehicles": self.traffic.vehicles, "walkers": self.traffic.walkers}}
                if self.highway is None
                else {}
            ),
            "scenarios": [
                {"type": s.type, "trigger_s": round(s.trigger_s, 2), "params": dict(s.params)}
                for s in self.scenarios
            ],
        }
        header = f"# drivebuckets route file, schema {SCHEMA}: `drivebuckets datagen collect` drives it.\n"
        return header + tomli_w.dumps(doc)

    def save(self, path: Path) -> None:
        """Write atomically: a reader never sees half a file."""
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(self.to_toml())
        tmp.replace(path)

    @classmethod
    def load(cls, path: str | Path) -> RouteFile:
        return cls.from_dict(read_toml(path), str(path))

    @classmethod
    def from_dict(cls, doc: dict[str, Any], source: str) -> RouteFile:
        f = _Fields(doc, source, known=TOP_KEYS)
        if f.integer("schema", 1, SCHEMA) != SCHEMA:
            raise InputError(f"{source}: schema must be {SCHEMA}")
        ego = _Fields(f.table("ego"), source, "ego.", EGO_KEYS)
        world = f.choice("world", WORLDS)
        for key in ("map", "traffic") if world == "highway" else ("highway",):
            if key in doc:
                raise InputError(f"{source}: {key} does not apply to a {world} route (remove it)")
        highway = _highway_scene(f, source) if world == "highway" else None
        if highway is None:
            traffic = _Fields(f.table("traffic"), source, "traffic.", ("vehicles", "walkers"))
            traffic_spec = TrafficSpec(
                vehicles=traffic.integer("vehicles", 0, 1000), walkers=traffic.integer("walkers", 0, 1000)
            )
        roads = ego.list_of_str("roads")
        scenarios = []
        types = tuple(TYPES) if highway else tuple(SCENARIOS)
        for k, raw in enumerate(f.array_of_tables("scenarios")):
            sc = _Fields(raw, source, f"scenarios[{k}].", ("type", "trigger_s", "params"))
            name = sc.choice("type", types)
            params = sc.table("params", required=False)
            for key, value in params.items():
                if highway or key not in SCENARIOS[name].defaults:
                    hint = "it takes none" if highway else suggestion(key, SCENARIOS[name].defaults)
                    raise InputError(
                        f"{source}: scenarios[{k}].params.{key} is not a parameter of {name} ({hint})"
                    )
                if not is_number(value) or value < 0:
                    raise InputError(f"{source}: scenarios[{k}].params.{key} must be a non-negative number")
            scenarios.append(ScenarioSpec(name, sc.number("trigger_s", 0.0, 10_000.0), dict(params)))
        if highway and [s.type for s in scenarios] != [highway.kind.type]:
            raise InputError(
                f"{source}: scenarios must be one entry of type {highway.kind.type} for {highway.env}"
            )
        route_id, split = f.string("id"), f.choice("split", SPLITS)
        named = _ID_SPLIT.fullmatch(route_id)
        if named and named["split"] != split:
            raise InputError(
                f"{source}: split is {split!r} but the id {route_id!r} says {named['split']} "
                f"(a route belongs to one split: fix the one that is wrong)"
            )
        return cls(
            id=route_id,
            split=split,
            seed=f.integer("seed", 0, 2**31 - 1),  # SUMO takes a C int
            weather=f.choice("weather", WEATHERS),
            world=world,
            length_m=f.number("length_m", 0.0, 100_000.0, required=False) or 0.0,
            map=None if highway else MapSpec.from_dict(f.table("map"), f"{source}: map", Path(source).parent),
            highway=highway,
            roads=tuple(roads),
            start_lane=ego.string("start_lane"),
            start_s=ego.number("start_s", 0.0, 10_000.0),
            end_s=ego.number("end_s", 0.0, 10_000.0),
            start_speed=ego.number("start_speed", 0.0, 40.0, required=False) or 0.0,
            traffic=TrafficSpec() if highway else traffic_spec,
            scenarios=tuple(scenarios),
        )


def _highway_scene(f: _Fields, source: str) -> HighwayScene:
    """The [highway] table: a known environment, made at the project's tick and driven at it."""
    table = _Fields(f.table("highway"), source, "highway.", ("env", "config"))
    env = table.choice("env", tuple(k.env for k in TYPES.values()))
    config = table.table("config")
    for key in ("simulation_frequency", "policy_frequency"):
        if config.get(key) != SIM_HZ:
            raise InputError(
                f"{source}: highway.config.{key} must be {SIM_HZ} (the 20 Hz tick), got {config.get(key)!r}"
            )
    return HighwayScene(env, dict(config))


class _Fields:
    """Typed access to one TOML table; every problem names the file and the dotted field."""

    def __init__(
        self, table: dict[str, Any], source: str, prefix: str = "", known: tuple[str, ...] = ()
    ) -> None:
        """`known`: the table's keys; any other is refused (a typo must not fall back to a default)."""
        refuse_unknown_keys(table, known, source, prefix)
        self.t, self.source, self.prefix = table, source, prefix

    def _get(self, key: str, required: bool = True):
        if key not in self.t:
            if required:
                raise InputError(f"{self.source}: missing field {self.prefix}{key}")
            return None
        return self.t[key]

    def _bad(self, key: str, what: str):
        return InputError(f"{self.source}: {self.prefix}{key} must be {what}, got {self.t[key]!r}")

    def string(self, key: str) -> str:
        v = self._get(key)
        if not isinstance(v, str) or not v:
            raise self._bad(key, "a non-empty string")
        return v

    def choice(self, key: str, options: tuple[str, ...]) -> str:
        v = self._get(key)
        if v not in options:
            raise self._bad(key, f"one of {', '.join(options)}")
        return v

    def integer(self, key: str, lo: int, hi: int) -> int:
        v = self._get(key)
        if not is_integer(v) or not lo <= v <= hi:
            raise self._bad(key, f"an integer in [{lo}, {hi}]")
        return v

    def number(self, key: str, lo: float, hi: float, required: bool = True) -> float | None:
        v = self._get(key, required)
        if v is None:
            return None
        if not is_number(v) or not lo <= v <= hi:
            raise self._bad(key, f"a number in [{lo:g}, {hi:g}]")
        return float(v)

    def table(self, key: str, required: bool = True) -> dict[str, Any]:
        v = self._get(key, required)
        if v is None:
            return {}
        if not isinstance(v, dict):
            raise self._bad(key, "a table")
        return v

    def array_of_tables(self, key: str) -> list[dict[str, Any]]:
        v = self._get(key, required=False) or []
        if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
            raise self._bad(key, "an array of tables")
        return v

    def list_of_str(self, key: str) -> list[str]:
        v = self._get(key)
        if not isinstance(v, list) or not v or not all(isinstance(x, str) and x for x in v):
            raise self._bad(key, "a non-empty list of road ids")
        return v


def route_facts(meta: dict[str, str], path: Path) -> tuple[str, str, str]:
    """(route id, scenario type or "multi", weather) of a shard: from its route record, or from the
    route TOML it carries where an older shard lacks the plain fields."""
    if {"id", "scenario", "weather"} <= set(meta):
        return meta["id"], meta["scenario"], meta["weather"]
    route = RouteFile.from_dict(parse_toml(meta["toml"], str(path)), str(path))
    return route.id, route.scenario, route.weather
