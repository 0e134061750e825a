"""`drivebuckets datagen routes` and `datagen check`."""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

from tqdm import tqdm

from cli.summary import table
from datagen.errors import InputError
from datagen.routes.file import RouteFile
from datagen.routes.generate import GenerateConfig, GenerationError, generate_routes
from datagen.scenarios import SCENARIOS
from datagen.worlds.highway_scenes import KINDS


def scenario_names(arg: str, catalogue=SCENARIOS) -> tuple[str, ...]:
    """The scenario types `--scenarios` names, from the SUMO catalogue or highway-env's KINDS."""
    if arg == "all":
        return tuple(catalogue)
    names = tuple(n.strip() for n in arg.split(",") if n.strip())
    unknown = [n for n in names if n not in catalogue]
    if unknown or not names:
        raise InputError(
            f"--scenarios: unknown scenario type {unknown[0] if unknown else arg!r} "
            f"(see `drivebuckets datagen routes --help`)"
        )
    return names


def generate(args: argparse.Namespace) -> int:
    if args.per_scenario < 0 or args.multi < 0 or args.seed < 0:
        raise InputError("--per-scenario, --multi and --seed must not be negative")
    highway = args.world == "highway"
    if highway and args.multi:
        raise InputError("--multi: highway-env routes hold one scenario each (its environment)")
    names = scenario_names(args.scenarios, KINDS if highway else SCENARIOS)
    cfg = GenerateConfig(names, args.per_scenario, args.multi, args.seed, args.split)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    total = len(cfg.scenarios) * cfg.per_scenario + cfg.multi
    with tqdm(total=total, desc="routes", unit="route", leave=False) as bar:
        if highway:
            from datagen.routes.highway import highway_routes

            routes = highway_routes(names, cfg.per_scenario, cfg.seed, cfg.split, progress=bar.update)
        else:
            try:
                routes = generate_routes(cfg, out / "maps", progress=bar.update)
            except GenerationError as exc:
                raise InputError(f"--scenarios: {exc}") from None
    for route in routes:
        route.save(out / f"{route.id}.toml")
    index = [
        {
            "id": r.id,
            "file": f"{r.id}.toml",
            "scenarios": r.scenario_types,
            "length_m": round(r.length_m, 1),
            "map": r.highway.env if r.highway else f"{r.map.kind}-{r.map.seed}",
            "weather": r.weather,
        }
        for r in routes
    ]
    (out / "routes.json").write_text(
        json.dumps({"split": cfg.split, "seed": cfg.seed, "routes": index}, indent=1)
    )
    print(summary(routes))
    print(f"\nWrote {len(routes)} route files to {out}")
    return 0


def summary(routes: list[RouteFile]) -> str:
    per_type: dict[str, list[float]] = defaultdict(list)
    for route in routes:
        for t in route.scenario_types:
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
