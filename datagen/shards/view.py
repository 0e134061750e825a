"""`drivebuckets view`: a shard as a human checks it, the camera beside a top-down view of the same
moment with the expert's path and waypoints drawn in, and a caption with the commentary and speeds.

Everything comes from the shard itself: the map is rebuilt from the route TOML in its `route`
metadata (into a map cache; a build takes well under a second), the route is planned on it again,
the actors are the `/scene` cubes, the ego is `/ego/state`. The labels' path and waypoints are in the
ego frame of their frame and go through the ego pose to the world frame the top-down draws in.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from datagen.camera.contact import contact_sheet
from datagen.camera.topdown import render_topdown
from datagen.episode import route_map
from datagen.errors import InputError
from datagen.routes.file import RouteFile
from datagen.routes.plan import plan_route
from datagen.shards.reader import ShardReader
from datagen.toml_io import parse_toml
from datagen.worlds.ego import VehicleParams
from expert.geometry import frame_to_world
from expert.timebase import RECORD_HZ
from expert.world import ActorKind, Actors, EgoState, RoadMap, StaticObstacle, WorldView

SUFFIXES = (".mp4", ".png")
TOPDOWN_HEIGHT_M = 55.0  # the top-down panel shows this many metres from top to bottom, north up
CAPTION = 28  # pixels of caption bar under the two panels
CAPTION_BG = (24, 24, 24)
CAPTION_FG = (235, 235, 235)
SHEET_FRAMES = 12
SHEET_COLUMNS = 3
WALKER_SIZE = 1.0  # a cube shorter and narrower than this (metres) is a walker
OBSTACLE_RGB = (1.0, 0.55, 0.0)  # datagen.collect.scene_update's colour for static obstacles


@dataclass(frozen=True)
class _Frame:
    time: float
    log_time: int
    state: dict
    labels: dict
    scene: bytes


class _Scene:
    """What the top-down needs besides the per-frame messages: the map, the route, the lights."""

    def __init__(self, reader: ShardReader, map_cache: str | Path) -> None:
        meta = reader.metadata["route"]
        source = f"{reader.path}: route metadata"
        if "toml" not in meta:
            raise InputError(f"{source}: no route TOML")
        doc = parse_toml(meta["toml"], source)
        route_file = RouteFile.from_dict(doc, source)
        self.map: RoadMap = route_map(route_file, map_cache)
        route = plan_route(
            self.map,
            route_file.roads,
            route_file.start_lane,
            route_file.start_s,
            route_file.end_s,
            source=source,
        )
        self.route = route.points
        # The shard records no signal states: every light shows as off ('o'), one letter per link.
        self.signals = {
            lid: "o" * (max((lk.index for lk in light.links), default=-1) + 1)
            for lid, light in self.map.traffic_lights.items()
        }


def _frames(reader: ShardReader) -> list[_Frame]:
    """Every recorded frame's small messages, joined by log time (images are read on demand)."""
    small: dict[str, dict[int, bytes]] = {}
    for topic in ("/ego/state", "/expert/labels", "/scene"):
        small[topic] = {m.log_time: m.data for m in reader.messages(topic)}
    out = []
    for t in sorted(small["/expert/labels"]):
        if t not in small["/ego/state"]:
            continue
        labels = reader.decode_labels(small["/expert/labels"][t])
        out.append(
            _Frame(labels["time"], t, json.loads(small["/ego/state"][t]), labels, small["/scene"].get(t, b""))
        )
    return out


def _yaw(q) -> float:
    return 2.0 * math.atan2(q.z, q.w)


def _actors(rows: list[tuple], kind: ActorKind) -> Actors:
    if not rows:
        return Actors.empty()
    a = np.array([r[1:] for r in rows], dtype=float)  # x, y, yaw, length, width, height
    n = len(rows)
    z = np.zeros(n)
    return Actors(
        ids=tuple(r[0] for r in rows),
        kinds=(kind,) * n,
        xy=a[:, 0:2],
        yaw=a[:, 2],
        speed=z,
        accel=z,
        length=a[:, 3],
        width=a[:, 4],
        height=a[:, 5],
        braking=np.zeros(n, bool),
        signals=np.zeros(n, int),
    )


def scene_actors(scene: bytes) -> tuple[Actors, Actors, tuple[StaticObstacle, ...]]:
    """Vehicles, walkers and obstacles from a serialised foxglove.SceneUpdate of a shard."""
    vehicles, walkers, obstacles = [], [], []
    update = SceneUpdate.FromString(scene)
    for entity in update.entities:
        for k, cube in enumerate(entity.cubes):
            p, s, c = cube.pose.position, cube.size, cube.color
            yaw = _yaw(cube.pose.orientation)
            if np.allclose((c.r, c.g, c.b), OBSTACLE_RGB, atol=0.02):
                obstacles.append(StaticObstacle(f"o{k}", "obstacle", p.x, p.y, yaw, s.x, s.y, s.z))
            elif s.x < WALKER_SIZE and s.y < WALKER_SIZE:
                walkers.append((f"w{k}", p.x, p.y, yaw, s.x, s.y, s.z))
            else:
                vehicles.append((f"v{k}", p.x, p.y, yaw, s.x, s.y, s.z))
    return _actors(vehicles, ActorKind.CAR), _actors(walkers, ActorKind.WALKER), tuple(obstacles)


def _topdown(scene: _Scene, frame: _Frame, dt: float, width: int, height: int) -> np.ndarray:
    st, lab = frame.state, frame.labels
    params = VehicleParams()
    ego = EgoState(
        x=st["x"],
        y=st["y"],
        yaw=st["yaw"],
        speed=st["speed"],
        accel=st["accel"],
        yaw_rate=st["yaw_rate"],
        steer_angle=st["steer_angle"],
        length=params.length,
        width=params.width,
        height=params.height,
    )
    vehicles, walkers, obstacles = scene_actors(frame.scene)
    view = WorldView(
        time=frame.time,
        step=int(st.get("frame", 0)),
        dt=dt,
        ego=ego,
        vehicles=vehicles,
        walkers=walkers,
        obstacles=obstacles,
        signals=scene.signals,
        map=scene.map,
    )
    ppm = height / TOPDOWN_HEIGHT_M
    img = render_topdown(
        view,
        pixels_per_metre=ppm,
        window=max(width, height) / ppm,
        route=scene.route,
        path=frame_to_world(lab["path"], st["x"], st["y"], st["yaw"]) if lab.get("path") else None,
        waypoints=frame_to_world(lab["waypoints"], st["x"], st["y"], st["yaw"])
        if lab.get("waypoints")
        else None,
    )
    # A square centred on the ego: keep the middle `height` x `width` of it.
    h, w = img.shape[:2]
    y0, x0 = max(0, (h - height) // 2), max(0, (w - width) // 2)
    img = img[y0 : y0 + height, x0 : x0 + width]
    if img.shape[:2] != (height, width):
        img = cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA)
    return img


def _caption(width: int, frame: _Frame) -> np.ndarray:
    bar = np.full((CAPTION, width, 3), CAPTION_BG, np.uint8)
    lab = frame.labels
    text = (
        f"t {frame.time:6.1f} s  speed {lab.get('speed', 0.0):5.1f} m/s  "
        f"target {lab.get('target_speed', 0.0):5.1f} m/s  {lab.get('commentary', '')}"
    )
    font, scale = cv2.FONT_HERSHEY_SIMPLEX, 0.45
    text = text.encode("ascii", "replace").decode()  # Hershey fonts are ASCII only
    if cv2.getTextSize(text, font, scale, 1)[0][0] > width - 12:
        while len(text) > 1 and cv2.getTextSize(text + "..", font, scale, 1)[0][0] > width - 12:
            text = text[:-1]
        text += ".."
    cv2.putText(bar, text, (6, CAPTION - 9), font, scale, CAPTION_FG, 1, cv2.LINE_AA)
    return bar


def _compose(reader: ShardReader, scene: _Scene, frame: _Frame, dt: float) -> np.ndarray:
    jpeg = reader.image(frame.log_time)
    camera = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    if camera is None:
        raise InputError(f"{reader.path}: the /camera/front image at {frame.time:.2f} s does not decode")
    h, w = camera.shape[:2]
    panels = np.hstack([camera, _topdown(scene, frame, dt, w, h)])
    return np.vstack([panels, _caption(2 * w, frame)])


def _fps(reader: ShardReader) -> float:
    return float(reader.metadata["dataset"].get("fps", RECORD_HZ))


def _indices(count: int, every: int) -> list[int]:
    if every < 1:
        raise InputError(f"--every {every}: must be at least 1")
    return list(range(0, count, every))


def preview_frames(shard_path: str | Path, map_cache: str | Path, every: int = 1) -> Iterator[np.ndarray]:
    """One BGR image per recorded frame (every `every`-th): the front camera on the left, the
    top-down of the same size on the right, a caption bar below."""
    for _, image in _preview(shard_path, map_cache, lambda n: _indices(n, every)):
        yield image


def _preview(shard_path, map_cache, select) -> Iterator[tuple[_Frame, np.ndarray]]:
    with ShardReader(shard_path) as reader:
        scene = _Scene(reader, map_cache)
        frames = _frames(reader)
        dt = 1.0 / _fps(reader)
        for i in select(len(frames)):
            yield frames[i], _compose(reader, scene, frames[i], dt)


def write_preview(shard: str | Path, out_path: str | Path, map_cache: str | Path, every: int = 1) -> dict:
    """Write `out_path`: an .mp4 of every `every`-th frame at the shard's rate / `every`, or a .png
    contact sheet of about SHEET_FRAMES evenly spaced frames. Returns what was written."""
    out = Path(out_path)
    suffix = out.suffix.lower()
    if suffix not in SUFFIXES:
        raise InputError(f"{out}: unknown output type; accepted suffixes are {', '.join(SUFFIXES)}")
    if every < 1:
        raise InputError(f"--every {every}: must be at least 1")
    with ShardReader(shard) as reader:
        fps = _fps(reader)
    out.parent.mkdir(parents=True, exist_ok=True)
    # Beside the output (so the rename stays on one file system), ending in the output's suffix (so
    # OpenCV picks the container), and hidden: nothing half-written ever carries the final name.
    tmp = out.with_name(f".{out.stem}.{os.getpid()}.partial{out.suffix}")
    try:
        if suffix == ".mp4":
            frames = _write_video(shard, tmp, map_cache, every, fps / every)
        else:
            frames = _write_sheet(shard, tmp, map_cache)
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return {"path": out, "frames": frames, "fps": fps / every if suffix == ".mp4" else None}


def _write_video(shard, tmp: Path, map_cache, every: int, fps: float) -> int:
    writer = None
    count = 0
    try:
        for image in preview_frames(shard, map_cache, every):
            if writer is None:
                h, w = image.shape[:2]
                writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
                if not writer.isOpened():
                    raise RuntimeError(f"{tmp}: OpenCV cannot write mp4v video here")
            writer.write(image)
            count += 1
    finally:
        if writer is not None:
            writer.release()
    if count == 0:
        raise InputError(f"{shard}: the shard has no recorded frames to preview")
    return count


def _write_sheet(shard, tmp: Path, map_cache) -> int:
    def select(n: int) -> list[int]:
        return (
            sorted(set(np.linspace(0, n - 1, min(SHEET_FRAMES, n)).round().astype(int).tolist())) if n else []
        )

    images = [
        (f"t {frame.time:.1f} s  frame {frame.labels.get('frame', '?')}", image)
        for frame, image in _preview(shard, map_cache, select)
    ]
    if not images:
        raise InputError(f"{shard}: the shard has no recorded frames to preview")
    ok, buf = cv2.imencode(".png", contact_sheet(images, columns=SHEET_COLUMNS))
    if not ok:
        raise RuntimeError(f"{tmp}: PNG encoding failed")
    tmp.write_bytes(buf.tobytes())
    return len(images)
