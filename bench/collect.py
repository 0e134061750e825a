"""Recorded frames per second of one collect worker, end to end: SUMO, the expert, the renders
(front and augmented front at 512x256), JPEG encoding and the shard writer; and bytes per frame.

Steady state: every map's static scene is built before the clock starts (a worker builds it once per
map and keeps it; the time is printed apart). Peer, in the same run: the same routes driven by the
expert without recording (simulation and expert only), so the ratio shows what recording costs.
The best of alternating passes of each is printed.
One more collect pass times SUMO's step and the JPEG encoder inside it: the part of a frame spent in
those libraries, and the frame rate they alone would allow, which no change of ours can pass and
which moves with the machine's speed as our figures do.
Target (issue 6): >= 100 frames/s per core.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import cv2
import libsumo

from datagen.camera.scene import static_scene
from datagen.collect import CollectConfig, collect_route
from datagen.drive import drive_route
from datagen.maps import build_map
from datagen.maps.roadmap import load_roadmap
from datagen.routes.file import RouteFile
from datagen.routes.generate import GenerateConfig, generate_routes
from expert.agents import ExpertAgent

SCENARIOS = ("PedestrianCrossing", "StopSign", "SignalizedJunctionStraight", "ParkedObstacle")


def bench_routes(tmp: Path, per_scenario: int = 1) -> list[RouteFile]:
    """The benchmark's town routes (eval split, fixed seeds), saved as tmp/<id>.toml."""
    routes = generate_routes(GenerateConfig(SCENARIOS, per_scenario, split="eval"), tmp / "maps")
    for route in routes:
        route.save(tmp / f"{route.id}.toml")
    return routes


@contextmanager
def timing(owner: object, name: str, totals: dict[str, float]) -> Iterator[None]:
    """`owner.name` wrapped, while inside, to add its run time to totals[name]."""
    inner = getattr(owner, name)

    def timed(*args, **kwargs):
        t = time.perf_counter()
        try:
            return inner(*args, **kwargs)
        finally:
            totals[name] += time.perf_counter() - t

    setattr(owner, name, timed)
    try:
        yield
    finally:
        setattr(owner, name, inner)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--per-scenario", type=int, default=1)
    ap.add_argument("--passes", type=int, default=3, help="alternating collect / drive-only passes")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        routes = bench_routes(tmp, args.per_scenario)
        paths = [tmp / f"{route.id}.toml" for route in routes]
        collect_route(paths[0], tmp / "warm", tmp / "maps", CollectConfig())  # imports, caches, one map
        # Every map's static scene, once: a worker builds it once per map and keeps it (a collection
        # of thousands of routes over the map pool pays it a handful of times), so it is printed apart.
        t = time.perf_counter()
        for route in routes:
            static_scene(load_roadmap(build_map(route.map, tmp / "maps").net_file))
        scenes = time.perf_counter() - t
        # Collect and drive-only passes alternate, the best of each kept: this machine's speed
        # swings +-15 % from one minute to the next, and a pair run back to back shares the phase.
        record = drive = float("inf")
        for k in range(args.passes):
            frames = size = 0
            t = time.perf_counter()
            for path in paths:
                row = collect_route(path, tmp / f"data{k}", tmp / "maps", CollectConfig())
                frames += row["frames"]
                size += Path(row["shard"]).stat().st_size
            record = min(record, time.perf_counter() - t)
            t = time.perf_counter()
            for path in paths:
                drive_route(RouteFile.load(path), ExpertAgent(), tmp / "maps")
            drive = min(drive, time.perf_counter() - t)
        spent = {"simulationStep": 0.0, "imencode": 0.0}
        with timing(libsumo, "simulationStep", spent), timing(cv2, "imencode", spent):
            t = time.perf_counter()
            for path in paths:
                collect_route(path, tmp / "timed", tmp / "maps", CollectConfig())
            timed_pass = time.perf_counter() - t
    print(f"routes: {len(paths)} town routes ({', '.join(SCENARIOS)}), {frames} recorded frames at 5 Hz")
    what = "collect (sim + expert + 2 renders 512x256 + JPEG + write)"
    print(f"{what}: {frames / record:7.1f} frames/s   target >= 100")
    print(f"drive only (sim + expert, peer):                          {frames / drive:7.1f} frames/s")
    print(f"ratio collect / drive only:                               {drive / record:7.2f}")
    sumo, jpeg = (spent[k] / frames * 1e3 for k in ("simulationStep", "imencode"))
    rest = timed_pass / frames * 1e3 - sumo - jpeg
    print(f"per recorded frame (one more pass, timed): SUMO step {sumo:.2f} ms, JPEG encode {jpeg:.2f} ms,")
    print(f"  the rest (expert, view, events, renders, labels, write) {rest:.2f} ms")
    print(f"SUMO step + JPEG alone would allow:                       {1e3 / (sumo + jpeg):7.1f} frames/s")
    print(f"static scenes of the other maps, once per worker: {scenes:.2f} s (outside the figures above)")
    print(f"bytes per frame: {size / frames:,.0f} (front + augmented JPEG q90, state, labels, scene, tf)")


if __name__ == "__main__":
    main()
