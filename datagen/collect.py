"""`drivebuckets datagen collect`: the expert drives each route and every route becomes one shard.

Per route, in one worker process: the episode runs at 20 Hz; every 1/fps seconds a frame is
recorded (the camera images rendered and JPEG-encoded at once, the expert's plan, the ego state, the
scene); a frame's labels need the next 2.5 s of the ego's own trajectory, so recorded frames wait in
a short window and are written as soon as their future is known. Frames at the end of a route that
never get a full future are dropped. Complete shards are skipped on a rerun; partial ones are
dropped and redone; a route whose worker dies is retried, then reported as failed. DATA/dataset.json
(datagen/manifest.py) says after every route what DATA holds and how far the collect is.
"""

from __future__ import annotations

import json
import logging
import math
import multiprocessing as mp
import time
import traceback
from collections import deque
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field
from importlib.metadata import version
from pathlib import Path

import cv2
import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from datagen.camera.augment import SEGMENT_FRAMES, CameraShift, draw_shift
from datagen.camera.camera import REAR_CAMERA, CameraSpec
from datagen.camera.render import Renderer
from datagen.drive import Agent, Tick, drive_route
from datagen.errors import InputError, describe_error
from datagen.manifest import CollectionLog
from datagen.routes.file import RouteFile
from datagen.scoring import RouteScore
from datagen.shards.cameras import WORLD, calibration, calibration_topic, transforms
from datagen.shards.clock import log_time_ns, route_start_ns
from datagen.shards.labels import WAYPOINT_DT, WAYPOINTS, PendingFrame
from datagen.shards.reader import ShardReader, is_complete
from datagen.shards.writer import ShardWriter, partial_path
from expert.agents import ExpertAgent
from expert.timebase import RECORD_HZ
from expert.world import WorldView

RETRIES = 2


@dataclass(frozen=True)
class CollectConfig:
    fps: float = RECORD_HZ
    camera: CameraSpec = field(default_factory=CameraSpec)  # 512x256, 110°, at (-1.5, 0, 2.0)
    augmented: bool = True  # a second front view from a shifted, turned camera (TF++/CarLLaVA)
    rear: bool = False  # a low-resolution rear view (the C2T1 configuration)
    jpeg_quality: int = 90

    @property
    def rear_camera(self) -> CameraSpec:
        return REAR_CAMERA

    def cameras(self, shift: CameraShift) -> dict[str, CameraSpec]:
        """Every recorded camera by its topic; a frame renders them together (they share its face
        table), the augmented one shifted and turned by the frame's `shift`."""
        cameras = {"/camera/front": self.camera}
        if self.augmented:
            cameras["/camera/front_aug"] = shift.camera(self.camera)
        if self.rear:
            cameras["/camera/rear"] = self.rear_camera
        return cameras


def shard_path(data: Path, route: RouteFile) -> Path:
    return data / route.scenario / f"{route.id}.mcap"


class Recorder:
    """The observer `drive_route` calls every tick: records frames, finishes their labels."""

    def __init__(self, agent: Agent, writer: ShardWriter, cfg: CollectConfig, weather: str, seed: int):
        self.agent, self.writer, self.cfg, self.weather, self.seed = agent, writer, cfg, weather, seed
        self.renderer: Renderer | None = None
        self.every = 0
        self.trajectory: dict[int, tuple[float, float]] = {}
        self.pending: deque[PendingFrame] = deque()
        self.frames = 0
        self.encode = [int(cv2.IMWRITE_JPEG_QUALITY), cfg.jpeg_quality]
        self.topics = tuple(cfg.cameras(CameraShift()))
        self.segment: tuple[int, CameraShift, tuple[CameraSpec, ...]] | None = None

    def __call__(self, tick: Tick) -> None:
        view, ep = tick.view, tick.episode
        if self.renderer is None:
            self.renderer = Renderer(ep.map, camera=self.cfg.camera)
            self.every = max(1, round(1.0 / (self.cfg.fps * view.dt)))
            self.stride = round(WAYPOINT_DT / view.dt)
        self.trajectory[view.step] = (view.ego.x, view.ego.y)
        if view.step % self.every == 0:
            self.pending.append(self._record(view, tick, ep))
        while self.pending and self.pending[0].step + self.stride * WAYPOINTS <= view.step:
            frame = self.pending.popleft()
            future = np.array(
                [self.trajectory[frame.step + self.stride * k] for k in range(1, WAYPOINTS + 1)]
            )
            self.writer.add(frame, frame.labels(future))
            oldest = self.pending[0].step if self.pending else view.step
            for step in [s for s in self.trajectory if s < oldest]:
                del self.trajectory[step]

    def _cameras(self) -> tuple[CameraShift | None, tuple[CameraSpec, ...]]:
        """This frame's augmented-camera shift (None without that view) and cameras: a new shift
        every SEGMENT_FRAMES frames, drawn from the route's seed and the segment."""
        segment = self.frames // SEGMENT_FRAMES
        if self.segment is None or self.segment[0] != segment:
            shift = draw_shift(self.seed, segment)
            self.segment = (segment, shift, tuple(self.cfg.cameras(shift).values()))
        _, shift, cameras = self.segment
        return (shift if self.cfg.augmented else None), cameras

    def _record(self, view: WorldView, tick: Tick, ep) -> PendingFrame:
        shift, cameras = self._cameras()
        rendered = self.renderer.render_views(view, self.weather, cameras)
        images = {topic: self._jpeg(image) for topic, image in zip(self.topics, rendered, strict=True)}
        stamp = log_time_ns(self.writer.start_ns, view.time)
        specs = dict(zip(self.topics, cameras, strict=True))
        frame = PendingFrame(
            frame=self.frames,
            step=view.step,
            time=view.time,
            log_time=stamp,
            ego=view.ego,
            control=tick.control,
            plan=self.agent.plan,
            target_points=ep.route.next_target_points(ep.ego_s),
            route_s=ep.ego_s,
            lateral=ep.lateral,
            camera_shift=shift,
            images=images,
            messages=[
                ("/scene", scene_update(view, stamp)),
                *[("/tf", tf) for tf in transforms(view, specs, stamp)],
                *[(calibration_topic(t), calibration(t, spec, stamp)) for t, spec in specs.items()],
            ],
        )
        self.frames += 1
        return frame

    def _jpeg(self, image: np.ndarray) -> bytes:
        ok, buf = cv2.imencode(".jpg", image, self.encode)
        return buf.tobytes()


def _quat(yaw: float, q) -> None:
    """A turn by `yaw` about z, into a fresh quaternion message (x and y keep proto3's default 0)."""
    q.z, q.w = math.sin(yaw / 2), math.cos(yaw / 2)


_VEHICLE_COLOUR = Color(r=0.2, g=0.5, b=0.9, a=0.8)
_WALKER_COLOUR = Color(r=0.9, g=0.3, b=0.3, a=0.8)
_OBSTACLE_COLOUR = Color(r=1.0, g=0.55, b=0.0, a=0.9)


def _cube(
    cube, x: float, y: float, height: float, yaw: float, length: float, width: float, colour: Color
) -> None:
    """One box standing on the ground, filled in place (each nested message looked up once)."""
    pose = cube.pose
    position = pose.position
    position.x, position.y, position.z = x, y, height / 2
    _quat(yaw, pose.orientation)
    size = cube.size
    size.x, size.y, size.z = length, width, height
    cube.color.CopyFrom(colour)


def scene_update(view: WorldView, stamp: int) -> bytes:
    """Boxes for every vehicle, walker and obstacle (Foxglove's 3D panel draws them in "world")."""
    update = SceneUpdate()
    entity = update.entities.add()
    entity.frame_id, entity.id = WORLD, "actors"
    entity.timestamp.FromNanoseconds(stamp)
    add = entity.cubes.add
    # Columns as Python floats once: a busy town has a few hundred actors, and the per-element
    # numpy indexing was most of the cost.
    for actors, colour in ((view.vehicles, _VEHICLE_COLOUR), (view.walkers, _WALKER_COLOUR)):
        if not len(actors):
            continue
        columns = (actors.xy[:, 0], actors.xy[:, 1], actors.height, actors.yaw, actors.length, actors.width)
        for x, y, height, yaw, length, width in zip(*(c.tolist() for c in columns), strict=True):
            _cube(add(), x, y, height, yaw, length, width, colour)
    for o in view.obstacles:
        _cube(add(), o.x, o.y, o.height, o.yaw, o.length, o.width, _OBSTACLE_COLOUR)
    return update.SerializeToString()


def collect_route(route_path: Path, data: Path, map_cache: Path, cfg: CollectConfig) -> dict:
    """Drive and record one route; a row of the collect report (with the seconds it took, where
    it was collected now)."""
    start = time.perf_counter()
    cv2.setNumThreads(1)
    route = RouteFile.load(route_path)
    final = shard_path(data, route)
    if final.exists() and is_complete(final):
        with ShardReader(final) as reader:
            result = reader.metadata["result"]
        return {
            "id": route.id,
            "scenarios": route.scenario_types,
            "status": "skipped",
            "shard": str(final),
            "frames": int(result["frames"]),
            "driving_score": float(result["driving_score"]),
        }
    score, frames = record_route(route, route_path, final, map_cache, cfg, ExpertAgent())
    return {
        "id": route.id,
        "scenarios": route.scenario_types,
        "status": "collected",
        "shard": str(final),
        "frames": frames,
        "driving_score": score.driving_score,
        "seconds": time.perf_counter() - start,
    }


def record_route(
    route: RouteFile, route_path: Path, final: Path, map_cache: Path, cfg: CollectConfig, agent: Agent
) -> tuple[RouteScore, int]:
    """Drive `route` with `agent` (anything with a `plan` after each act: the expert, a learned
    agent) and record it as the shard `final`; the route's score and the frames recorded."""
    partial_path(final).unlink(missing_ok=True)
    final.unlink(missing_ok=True)  # a file with the final name that is not whole
    writer = ShardWriter(
        final,
        route_meta={
            "file": route_path.name,
            "id": route.id,
            "scenario": route.scenario,
            "weather": route.weather,
            "seed": str(route.seed),
            "toml": route.to_toml(),
        },
        dataset_meta={
            "package_version": version("drivebuckets"),
            "fps": str(cfg.fps),
            "camera": json.dumps(asdict(cfg.camera)),
            "rear": str(cfg.rear),
        },
        image_topics=tuple(cfg.cameras(CameraShift())),
        start_ns=route_start_ns(route),
    )
    recorder = Recorder(agent, writer, cfg, route.weather, route.seed)
    try:
        score = drive_route(route, agent, map_cache, source=str(route_path), observer=recorder)
    except BaseException:
        writer.abort()
        raise
    result = {
        "status": score.status,
        "route_completion": f"{score.route_completion:.3f}",
        "infraction_penalty": f"{score.infraction_penalty:.4f}",
        "driving_score": f"{score.driving_score:.3f}",
        "driving_score_b2d": f"{score.driving_score_b2d:.3f}",
        "frames": str(writer.frames),
        "infractions": json.dumps([asdict(i) for i in score.infractions]),
    }
    writer.close(result)
    return score, writer.frames


def _task(args) -> dict:
    route_path, data, cache, cfg = args
    try:
        return collect_route(route_path, data, cache, cfg)
    except Exception:
        return {"id": route_path.stem, "status": "failed", "error": traceback.format_exc(limit=4)}


def collect_on_ray(
    routes: list[Path],
    data: Path,
    cfg: CollectConfig,
    address: str,
    progress: Callable[[dict], None] | None = None,
) -> list[dict]:
    """The same per-route task on an existing Ray cluster (`address` as `ray.init` takes it). Every
    node must see DATA and the route files at the same paths (a shared file system). Ray re-runs a
    task whose worker died, up to RETRIES times."""
    try:
        import ray
    except ImportError:
        raise InputError("--ray: Ray is not installed (pip install 'drivebuckets[ray]')") from None
    try:
        # WARNING: Ray's INFO line on connecting is noise beside the progress bar and the summary.
        ray.init(
            address=address, ignore_reinit_error=True, log_to_driver=False, logging_level=logging.WARNING
        )
    except (ConnectionError, ValueError, RuntimeError) as exc:
        raise InputError(f"--ray {address}: no Ray cluster there ({describe_error(exc)})") from None
    task = ray.remote(num_cpus=1, max_retries=RETRIES)(_task)
    cache = data / "maps"
    log = CollectionLog(data, len(routes), then=progress)
    refs = {task.remote((p, data, cache, cfg)): p for p in routes}
    rows: dict[Path, dict] = {}
    while refs:
        done, _ = ray.wait(list(refs), num_returns=1)
        for ref in done:
            path = refs.pop(ref)
            try:
                rows[path] = ray.get(ref)
            except ray.exceptions.RayError as exc:
                rows[path] = {"id": path.stem, "status": "failed", "error": f"{type(exc).__name__}: {exc}"}
            log(rows[path])
    log.finish()
    return [rows[p] for p in routes]


def collect(
    routes: list[Path],
    data: Path,
    cfg: CollectConfig,
    workers: int = 1,
    progress: Callable[[dict], None] | None = None,
) -> list[dict]:
    """Collect every route; workers are processes (one simulation each). A worker that dies takes
    its route down with it: the route is retried RETRIES times on fresh workers, then failed."""
    cache = data / "maps"
    log = CollectionLog(data, len(routes), then=progress)
    rows: dict[str, dict] = {}
    todo = {p: 0 for p in routes}
    while todo:
        with ProcessPoolExecutor(max_workers=max(1, workers), mp_context=mp.get_context("spawn")) as pool:
            futures = {pool.submit(_task, (p, data, cache, cfg)): p for p in todo}
            try:
                for fut in as_completed(futures):
                    path = futures[fut]
                    row = fut.result()
                    rows[path.stem] = row
                    del todo[path]
                    log(row)
            except BrokenProcessPool:
                pass  # a worker died; the routes still in `todo` run again below
        for path in list(todo):
            todo[path] += 1
            if todo[path] > RETRIES:
                rows[path.stem] = {"id": path.stem, "status": "failed", "error": "worker crashed"}
                log(rows[path.stem])
                del todo[path]
    log.finish()
    return [rows[p.stem] for p in routes if p.stem in rows]
