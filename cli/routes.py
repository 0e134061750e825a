"""`drivebuckets datagen routes` and `datagen check`."""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path

from tqdm import tqdm

from cli.summary import table
from datagen.errors import InputError
from datagen.maps import MapSpec
from datagen.routes.file import RouteFile
from datagen.routes.generate import GenerateConfig, GenerationError, iter_routes
from datagen.scenarios import CORE_SCENARIOS, SCENARIOS
from datagen.worlds.highway_scenes import KINDS


def scenario_names(arg: str, catalogue=SCENARIOS) -> tuple[str, ...]:
    """The scenario types `--scenarios` names, from the SUMO catalogue or highway-env's KINDS:
    `all`, `core` (the demo's and the driving benches' set) or a comma-separated list."""
    if arg == "all":
        return tuple(catalogue)
    if arg == "core" and catalogue is SCENARIOS:
        return CORE_SCENARIOS
    names = tuple(n.strip() for n in arg.split(",") if n.strip())
    unknown = [n for n in names if n not in catalogue]
    if unknown or not names:
        raise InputError(
            f"--scenarios: unknown scenario type {unknown[0] if unknown else arg!r} "
            f"(see `drivebuckets datagen routes --help`)"
        )
    return names


# Route ids number the routes of a type with four digits; a larger count is also hours of work
# before the first file would be of use.
MAX_PER_TYPE = 9999


@dataclass(frozen=True)
class Written:
    """What the summary and routes.json need of a route once its file is written (the routes
    themselves are not kept: a large set streams through)."""

    id: str
    scenarios: list[str]
    length_m: float
    map: str
    weather: str

    def entry(self) -> dict:
        """The route's line in OUT/routes.json."""
        return {**asdict(self), "file": f"{self.id}.toml", "length_m": round(self.length_m, 1)}


def generate(args: argparse.Namespace) -> int:
    for flag, value in (("--per-scenario", args.per_scenario), ("--multi", args.multi)):
        if not 0 <= value <= MAX_PER_TYPE:
            raise InputError(
                f"{flag} must be in [0, {MAX_PER_TYPE}], got {value} (route ids have four digits)"
            )
    if args.seed < 0:
        raise InputError(f"--seed must not be negative, got {args.seed}")
    highway = args.world == "highway"
    if highway and args.multi:
        raise InputError("--multi: highway-env routes hold one scenario each (its environment)")
    if highway and args.map:
        raise InputError("--map: highway-env routes have no SUMO map (their scene is the environment)")
    names = scenario_names(args.scenarios, KINDS if highway else SCENARIOS)
    on = MapSpec.load(args.map) if args.map else None
    cfg = GenerateConfig(names, args.per_scenario, args.multi, args.seed, args.split, on)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    total = len(cfg.scenarios) * cfg.per_scenario + cfg.multi
    written: list[Written] = []
    with tqdm(total=total, desc="routes", unit="route", leave=False) as bar:
        if highway:
            from datagen.routes.highway import iter_highway_routes

            routes = iter_highway_routes(names, cfg.per_scenario, cfg.seed, cfg.split, progress=bar.update)
        else:
            routes = iter_routes(cfg, out / "maps", progress=bar.update)
        try:
            for route in routes:
                route.save(out / f"{route.id}.toml")
                written.append(_written(route))
        except GenerationError as exc:
            raise InputError(f"--scenarios: {exc}") from None
    placed = {t for w in written for t in w.scenarios}
    if on is not None and not placed:
        raise InputError(f"--map: {args.map}: none of {', '.join(names)} fits on that map")
    (out / "routes.json").write_text(
        json.dumps({"split": cfg.split, "seed": cfg.seed, "routes": [w.entry() for w in written]}, indent=1)
    )
    print(summary(written))
    missing = [n for n in names if n not in placed]
    if on is not None and missing:
        print(f"\nNo room on {on.name} for: {', '.join(missing)}")
    print(f"\nWrote {len(written)} route files to {out}")
    return 0


def _written(route: RouteFile) -> Written:
    place = route.highway.env if route.highway else route.map.name
    return Written(route.id, route.scenario_types, route.length_m, place, route.weather)


def summary(routes: list[Written]) -> str:
    per_type: dict[str, list[float]] = defaultdict(list)
    for route in routes:
        for t in route.scenarios:
            per_type[t].append(route.length_m)
    rows = [
        (name, f"{len(v):3d} routes, mean length {sum(v) / len(v):5.0f} m") for name, v in per_type.items()
    ]
    return table(rows) if rows else "  (no routes)"


def route_paths(paths: list[Path]) -> list[Path]:
    files = []
    for p in paths:
        if p.is_dir():
            files += sorted(p.glob("*.toml"))
        elif p.exists():
            files.append(p)
        else:
            raise InputError(f"{p}: no such file or folder")
    if not files:
        raise InputError(f"{paths[0]}: no route files (*.toml) there")
    return files


def load_routes(paths: list[Path], world: str | None) -> list[RouteFile]:
    """Every route file loaded (and so checked) before any driving starts; with `world`, each must be
    for that simulator."""
    routes = [RouteFile.load(path) for path in paths]
    for path, route in zip(paths, routes, strict=True):
        if world is not None and route.world != world:
            raise InputError(f"{path}: a {route.world} route, but --world {world}")
    return routes


def check(args: argparse.Namespace) -> int:
    from datagen.episode import Episode

    files = route_paths(args.routes)
    maps = args.maps or (files[0].parent / "maps")
    rows = []
    for path in files:
        route_file = RouteFile.load(path)
        episode = Episode(route_file, maps, source=str(path))
        rows.append(
            (
                route_file.id,
                f"{episode.route.length:6.1f} m, {len(episode.route.target_points)} target points, "
                f"{', '.join(route_file.scenario_types) or 'no scenario'}, {route_file.weather}",
            )
        )
    print(table(rows))
    print(f"\n{len(files)} route files valid")
    return 0
