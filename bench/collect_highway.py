"""Recorded frames per second on highway-env, side by side in one run:

1. our collector on highway-env routes (highway and merge): highway-env's simulation, the expert, two
   512x256 camera renders, JPEG and the shard writer, as `datagen collect` runs them;
2. highway-env's own loop on the same environments and configurations, with its own (top-down)
   rendering and an IDM ego, one rendered frame per 0.2 s (our 5 Hz) at the same 20 Hz simulation;
3. our SUMO collector on a comparable scene: our own HighwayMerge and HighwayCutIn routes.

The ratios say what our camera and recording cost over highway-env's own render loop, and how
highway-env compares with SUMO as a world for the collector. highway-env renders headless with
render_mode="rgb_array" as it is; SDL_VIDEODRIVER=dummy would make its frames black, so it is not set
(the mean pixel value printed shows the frames are drawn).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from datagen.collect import CollectConfig, collect_route
from datagen.routes.file import RouteFile
from datagen.routes.generate import GenerateConfig, generate_routes
from datagen.routes.highway import highway_routes

KINDS = ("highway", "merge")
SUMO_SCENARIOS = ("HighwayMerge", "HighwayCutIn")
FPS = 5


def collect_rate(paths: list[Path], data: Path) -> tuple[int, float]:
    """(frames, frames/s) of our collector over `paths`, after one warm-up route (maps, scenes)."""
    collect_route(paths[0], data / "warm", data / "maps", CollectConfig())
    frames, t = 0, time.perf_counter()
    for path in paths:
        frames += collect_route(path, data / "run", data / "maps", CollectConfig())["frames"]
    return frames, frames / (time.perf_counter() - t)


def highway_env_rate(routes: list[RouteFile], frames_each: list[int]) -> tuple[float, float]:
    """highway-env's own loop: env.step (policy at FPS, simulation at 20 Hz) and env.render, the ego
    an IDMVehicle; (frames/s, mean pixel value, to show the frames are not blank)."""
    from highway_env.vehicle.behavior import IDMVehicle

    from datagen.worlds.highway import make_env
    from datagen.worlds.highway_scenes import HighwayScene

    frames, seconds, brightness = 0, 0.0, []
    for route, n in zip(routes, frames_each, strict=True):
        config = {**route.highway.config, "policy_frequency": FPS}
        env = make_env(HighwayScene(route.highway.env, config), render_mode="rgb_array")
        env.reset(seed=route.seed)
        ego = IDMVehicle.create_from(env.vehicle)
        env.road.vehicles[env.road.vehicles.index(env.vehicle)] = ego
        env.vehicle = ego
        env.render()  # the viewer's set-up, as our warm-up route
        t = time.perf_counter()
        for _ in range(n):
            env.step(None)
            image = env.render()
        seconds += time.perf_counter() - t
        frames += n
        brightness.append(float(np.mean(image)))
        env.close()
    return frames / seconds, float(np.mean(brightness))


def main() -> None:
    cv2.setNumThreads(1)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        routes = highway_routes(KINDS, 1, 0, "eval")
        paths = []
        for route in routes:
            route.save(tmp / f"{route.id}.toml")
            paths.append(tmp / f"{route.id}.toml")
        frames, ours = collect_rate(paths, tmp / "hw")
        per_route = [
            collect_route(p, tmp / "hw" / "run", tmp / "hw" / "maps", CollectConfig())["frames"]
            for p in paths
        ]
        theirs, brightness = highway_env_rate(routes, per_route)
        sumo_routes = generate_routes(GenerateConfig(SUMO_SCENARIOS, 1, split="eval"), tmp / "sumo" / "maps")
        sumo_paths = []
        for route in sumo_routes:
            route.save(tmp / f"{route.id}.toml")
            sumo_paths.append(tmp / f"{route.id}.toml")
        sumo_frames, sumo = collect_rate(sumo_paths, tmp / "sumo")
    print(f"highway-env routes: {', '.join(r.id for r in routes)}; {frames} recorded frames at {FPS} Hz")
    print(f"SUMO routes: {', '.join(r.id for r in sumo_routes)}; {sumo_frames} recorded frames at {FPS} Hz")
    print(f"ours on highway-env (sim + expert + 2 renders 512x256 + JPEG + write): {ours:7.1f} frames/s")
    print(f"highway-env's own loop (IDM ego, env.step + its rgb_array render):    {theirs:7.1f} frames/s")
    print(f"ours on SUMO, comparable highway scenes:                              {sumo:7.1f} frames/s")
    print(f"ratio ours on highway-env / highway-env's own loop: {ours / theirs:5.2f}")
    print(f"ratio ours on highway-env / ours on SUMO:           {ours / sumo:5.2f}")
    print(f"highway-env frames' mean pixel value: {brightness:.0f} (0 would be blank frames)")


if __name__ == "__main__":
    main()
