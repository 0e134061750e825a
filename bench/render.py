"""Camera render and JPEG encode time per frame, at 512x256 and 1024x512, on a busy town scene.

Scene: the 5x5 town of bench/world_step.py with 220 vehicles and 150 pedestrians; the ego drives
east along a two-lane street (A3 -> B3 -> C3) in traffic, and frames are taken at 5 Hz (the
recording rate) once traffic has built up. Measured on one core (cv2.setNumThreads(1)): the median
over all frames and repeats of `Renderer.render` (clear weather; every weather is reported too) and
of `cv2.imencode(".jpg", q90)`. Visible objects are counted with occlusion (an object counts when
at least 4 of its pixels show in the 512x256 image).

Targets (issue 5): <= 2 ms median render at 512x256, <= 6 ms at 1024x512.

Also printed: a collect frame's two views (front and augmented, 512x256, clear), rendered together
by `Renderer.render_views` (one shared face table) and, as the peer in the same run, one by one.

`--contact PATH` also writes a contact sheet of the frame with the most vehicles and walkers in
view, in every weather, with the augmented (shifted) and the rear view (docs/camera_contact.png is
made this way: `python bench/render.py --contact docs/camera_contact.png`).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from datagen.camera.augment import draw_shift
from datagen.camera.camera import FRONT_CAMERA, REAR_CAMERA, CameraSpec
from datagen.camera.contact import contact_sheet
from datagen.camera.render import Renderer
from datagen.camera.weather import WEATHERS, Weather
from datagen.maps import MapSpec, build_map
from datagen.worlds.sumo import EgoStart, SumoWorld
from datagen.worlds.traffic import TrafficSpec
from expert.world import Control, WorldView

SPEC = MapSpec(kind="grid", seed=0, size=5, block=150.0, lanes=(1, 2), speeds_kmh=(30.0, 60.0))
TRAFFIC = TrafficSpec(vehicles=220, walkers=150)
ROUTE = ("A3B3", "B3C3", "C3D3", "D3E3")
SIZES = ((512, 256, 2.0), (1024, 512, 6.0))  # width, height, target ms


def drive(view: WorldView) -> Control:
    """Creep along at ~6 m/s and stop behind anything in the lane ahead: enough to keep the ego in
    traffic without an expert."""
    ego = view.ego
    heading = np.array([np.cos(ego.yaw), np.sin(ego.yaw)])
    if len(view.vehicles):
        rel = view.vehicles.xy - (ego.x, ego.y)
        ahead = rel @ heading
        side = np.abs(rel @ np.array([-heading[1], heading[0]]))
        if np.any((ahead > 0) & (ahead < 12.0) & (side < 2.0)):
            return Control(brake=1.0)
    return Control(throttle=0.4) if ego.speed < 6.0 else Control(brake=0.1)


def frames(world: SumoWorld, lane: str, count: int, warmup: int, seed: int) -> list[WorldView]:
    view = world.reset(seed=seed, traffic=TRAFFIC, ego=EgoStart(route=ROUTE, lane=lane, s=30.0, speed=0.0))
    out = []
    for step in range(warmup + 4 * count):
        view = world.step(drive(view))
        if step >= warmup and (step - warmup) % 4 == 0:
            out.append(view)
    return out


def measure(renderer: Renderer, views: list[WorldView], weather: Weather, spec: CameraSpec, repeats: int):
    """Render and JPEG-encode times (ms), `repeats` renders and three encodes per frame."""
    renderer.render(views[0], weather, spec)  # per camera and weather caches: background, ground pass
    render_ms, encode_ms = [], []
    for view in views:
        for _ in range(repeats):
            t = time.perf_counter()
            img = renderer.render(view, weather, spec)
            render_ms.append((time.perf_counter() - t) * 1e3)
        for _ in range(3):
            t = time.perf_counter()
            cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
            encode_ms.append((time.perf_counter() - t) * 1e3)
    return render_ms, encode_ms


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=40, help="frames at 5 Hz to render")
    ap.add_argument("--repeats", type=int, default=10, help="renders per frame and size")
    ap.add_argument("--warmup", type=int, default=700, help="simulation steps before the first frame")
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--contact", type=Path, help="also write a contact sheet PNG of the busiest frame")
    args = ap.parse_args()
    cv2.setNumThreads(1)

    with tempfile.TemporaryDirectory() as cache:
        world = SumoWorld(build_map(SPEC, cache))
        lane = f"{ROUTE[0]}_1"
        t = time.perf_counter()
        renderer = Renderer(world.map)
        scene_s = time.perf_counter() - t
        views = frames(world, lane, args.frames, args.warmup, args.seed)
        world.close()

    visible = [renderer.visible_objects(v) for v in views]
    counts = [sum(c.values()) for c in visible]
    dynamic = [c.get("vehicle", 0) + c.get("walker", 0) + c.get("obstacle", 0) for c in visible]
    busiest = int(np.argmax(np.array(dynamic) * 1000 + np.array(counts)))
    print(
        f"scene: 5x5 town, {TRAFFIC.vehicles} vehicles and {TRAFFIC.walkers} pedestrians, ego on {ROUTE[0]}.."
    )
    print(f"       {len(views)} frames at 5 Hz; static scene built in {scene_s:.2f} s")
    print(
        f"visible objects per frame (occlusion counted): median {np.median(counts):.0f}, min {min(counts)}, "
        f"max {max(counts)}; vehicles + walkers + obstacles among them: median {np.median(dynamic):.0f}"
    )
    print(f"       busiest frame ({busiest}): {visible[busiest]}")

    print(f"\n{'size':>10} {'weather':>8} {'render median':>14} {'p90':>8} {'JPEG q90':>9}   target")
    for width, height, target in SIZES:
        spec = CameraSpec(width=width, height=height)
        for weather in WEATHERS:
            render_ms, encode_ms = measure(renderer, views, Weather.preset(weather), spec, args.repeats)
            med = float(np.median(render_ms))
            mark = f"<= {target:.0f} ms {'met' if med <= target else 'MISSED'}" if weather == "clear" else ""
            row = (
                f"{width:>5}x{height:<4} {weather:>8} {med:>11.2f} ms {np.percentile(render_ms, 90):>5.2f} ms"
            )
            print(f"{row} {np.median(encode_ms):>6.2f} ms   {mark}")

    shift = draw_shift(args.seed)
    cameras = (FRONT_CAMERA, shift.camera(FRONT_CAMERA))
    together, apart = [], []
    for _ in range(args.repeats):  # alternating, so both share the machine's phase
        for view in views:
            t = time.perf_counter()
            renderer.render_views(view, "clear", cameras)
            together.append((time.perf_counter() - t) * 1e3)
            t = time.perf_counter()
            for camera in cameras:
                renderer.render(view, "clear", camera)
            apart.append((time.perf_counter() - t) * 1e3)
    t_med, a_med = float(np.median(together)), float(np.median(apart))
    print(f"\nfront + augmented 512x256, one frame: together {t_med:.2f} ms, one by one {a_med:.2f} ms "
          f"(ratio {t_med / a_med:.2f})")  # fmt: skip

    if args.contact:
        view = views[busiest]
        tiles = [(f"{w} 512x256", renderer.render(view, w, FRONT_CAMERA)) for w in WEATHERS]
        tiles.append((f"augmented: {shift.lateral:+.2f} m, {np.degrees(shift.yaw):+.1f} deg",
                      renderer.render(view, "clear", shift.camera(FRONT_CAMERA))))  # fmt: skip
        tiles.append(("rear 256x128", renderer.render(view, "clear", REAR_CAMERA)))
        tiles.append(("front 1024x512 (scaled)", renderer.render(view, "clear", CameraSpec(1024, 512))))
        args.contact.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(args.contact), contact_sheet(tiles, columns=3))
        print(f"\nwrote {args.contact}")


if __name__ == "__main__":
    main()
