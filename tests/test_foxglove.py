"""A shard as the Foxglove app reads it: every channel's schema by Foxglove's rules and every message
decoded against it, every image's frame placed in `world` by `/tf` at the image's time, a `/scene`
box projected through the published calibration onto the pixels the renderer drew, the log times'
base, and the layout in docs/ naming only what a shard has."""

from __future__ import annotations

import json
import math
from collections import defaultdict
from datetime import datetime, timezone
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import controlled_lane
from foxglove_rules import FoxgloveError, decode_json, parse_json_schema, protobuf_class
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.reader import make_reader
from schema_v2 import LABEL_SCHEMA_V2

from datagen.camera.augment import CameraShift
from datagen.camera.render import Renderer
from datagen.collect import CollectConfig, collect_route, scene_update
from datagen.routes.file import SPLITS, RouteFile
from datagen.shards.cameras import (
    WORLD,
    calibration,
    calibration_topic,
    frame_id,
    quaternion,
    stamped,
    transforms,
)
from datagen.shards.clock import DAY_S, ROUTE_TYPES, SLOT_S, route_start_ns
from datagen.shards.labels import LABEL_SCHEMA, STATE_SCHEMA
from expert.geometry import point_along
from expert.world import Actors, EgoState, StaticObstacle, WorldView

LAYOUT = Path(__file__).resolve().parent.parent / "docs" / "foxglove_layout.json"
CONFIG = CollectConfig(rear=True)  # every camera a shard can have


@pytest.fixture(scope="module")
def shard(routes, map_cache, tmp_path_factory) -> Path:
    data = tmp_path_factory.mktemp("foxglove")
    return Path(collect_route(routes / "HardBrake-train-0000.toml", data, map_cache, CONFIG)["shard"])


@pytest.fixture(scope="module")
def messages(shard) -> dict[str, list]:
    """Every message of the shard decoded from the schemas the file carries: topic -> [(log time,
    decoded)] in log-time order."""
    out: dict[str, list] = defaultdict(list)
    with open(shard, "rb") as f:
        reader = make_reader(f)
        classes = {}
        for schema in reader.get_summary().schemas.values():
            if schema.encoding == "jsonschema":
                parse_json_schema(json.loads(schema.data))
            else:
                classes[schema.id] = protobuf_class(schema.name, schema.data)
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            if schema.encoding == "jsonschema":
                decoded = decode_json(message.data, json.loads(schema.data))
            else:
                decoded = classes[schema.id].FromString(message.data)
                assert decoded.SerializeToString() == message.data  # no field the schema lacks
            out[channel.topic].append((message.log_time, decoded))
    return dict(out)


def rotation(q) -> np.ndarray:
    x, y, z, w = q.x, q.y, q.z, q.w
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


def pose(translation, orientation) -> np.ndarray:
    """The 4x4 transform of a pose (child -> parent)."""
    m = np.eye(4)
    m[:3, :3] = rotation(orientation)
    m[:3, 3] = translation.x, translation.y, translation.z
    return m


def to_world(frame: str, tree: dict[str, FrameTransform]) -> np.ndarray:
    """`frame` -> world through the transforms of one instant, by child frame (KeyError where a link
    is missing)."""
    m = np.eye(4)
    while frame != WORLD:
        tf = tree[frame]
        m = pose(tf.translation, tf.rotation) @ m
        frame = tf.parent_frame_id
    return m


# --- the rules ----------------------------------------------------------------------------------------


def test_the_rules_refuse_what_foxglove_refused_in_schema_2():
    with pytest.raises(FoxgloveError, match="waypoints: .*nested arrays"):
        parse_json_schema(LABEL_SCHEMA_V2)
    no_points = {**LABEL_SCHEMA_V2, "properties": {"leading": {"type": "object"}}}
    with pytest.raises(FoxgloveError, match="leading: an object without properties"):
        parse_json_schema(no_points)
    parse_json_schema(LABEL_SCHEMA)
    parse_json_schema(STATE_SCHEMA)
    with pytest.raises(FoxgloveError, match="not JSON"):
        decode_json(b'{"time": NaN}', STATE_SCHEMA)
    with pytest.raises(FoxgloveError, match="does not describe"):
        decode_json(b'{"time": 1.0, "extra": 2}', STATE_SCHEMA)


@pytest.mark.e2e
def test_every_channel_parses_by_foxglove_rules_and_every_message_decodes(shard, messages):
    topics = {"/scene", "/tf", "/ego/state", "/expert/labels"}
    for topic in CONFIG.cameras(CameraShift()):
        topics |= {topic, calibration_topic(topic)}
    assert set(messages) == topics
    frames = len(messages["/expert/labels"])
    assert frames > 50 and all(len(messages[t]) == frames for t in topics - {"/tf"})
    assert len(messages["/tf"]) == frames * 4  # world -> ego, ego -> each of the three cameras
    label = messages["/expert/labels"][0][1]
    assert set(label["leading"]) == set(LABEL_SCHEMA["properties"]["leading"]["properties"])
    assert label["path"][1] == {"x": 1.0, "y": 0.0}


# --- where the cameras are ----------------------------------------------------------------------------


def test_quaternions_turn_as_their_matrices_with_w_not_negative():
    rng = np.random.default_rng(0)
    turns = [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])]
    for q in rng.normal(size=(500, 4)):  # uniform rotations, and the half turns where w is 0
        x, y, z, w = q / np.linalg.norm(q)
        turns.append(rotation(Quaternion(x=x, y=y, z=z, w=w)))
    for m in turns:
        x, y, z, w = quaternion(m)
        assert w >= 0 and rotation(Quaternion(x=x, y=y, z=z, w=w)) == pytest.approx(m)


def test_a_stamped_message_is_the_bytes_of_the_message_with_that_timestamp():
    unstamped = CameraCalibration(frame_id="front", width=512, K=[1.0] * 9).SerializeToString()
    for stamp in (0, 1, 10**9, 1_735_732_800_123_456_789, 2**62):
        message = CameraCalibration.FromString(unstamped)
        message.timestamp.FromNanoseconds(stamp)
        assert stamped(unstamped, stamp) == message.SerializeToString()


@pytest.mark.e2e
def test_every_image_frame_reaches_world_through_tf_at_the_images_time(shard, messages):
    """At each image's stamp the tree holds world -> ego -> its frame, and that frame is the renderer's
    camera pose: the ego's recorded pose carrying the mount (the augmented one shifted as the labels
    say); the calibration of the same stamp names the same frame and the image's size."""
    trees: dict[int, dict[str, FrameTransform]] = defaultdict(dict)
    for log_time, tf in messages["/tf"]:
        assert tf.timestamp.ToNanoseconds() == log_time
        trees[log_time][tf.child_frame_id] = tf
    states = dict(messages["/ego/state"])
    labels = dict(messages["/expert/labels"])
    checked = 0
    for topic, spec in CONFIG.cameras(CameraShift()).items():
        calibrations = dict(messages[calibration_topic(topic)])
        for k, (log_time, image) in enumerate(messages[topic]):
            assert image.timestamp.ToNanoseconds() == log_time and image.frame_id == frame_id(topic)
            cal = calibrations[log_time]
            assert cal.frame_id == image.frame_id and cal.timestamp.ToNanoseconds() == log_time
            if k % 25 == 0:
                decoded = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_COLOR)
                assert decoded.shape[:2] == (cal.height, cal.width)
            camera = to_world(image.frame_id, trees[log_time])
            st, shift = states[log_time], labels[log_time].get("camera_shift")
            mount = CameraShift(shift["lateral"], shift["yaw"]).camera(spec) if "_aug" in topic else spec
            expected = mount.pose(st["x"], st["y"], st["yaw"])
            assert camera[:3, 3] == pytest.approx(expected.position, abs=1e-6)
            assert camera[:3, :3] == pytest.approx(expected.rotation.T, abs=1e-6)
            checked += 1
    assert checked == 3 * len(messages["/expert/labels"])


def _box_view(roadmap, ego: EgoState, obstacles) -> WorldView:
    signals = {tid: "r" * len(tl.links) for tid, tl in roadmap.traffic_lights.items()}
    return WorldView(0.0, 0, 0.05, ego, Actors.empty(), Actors.empty(), tuple(obstacles), signals, roadmap)


@pytest.mark.e2e
def test_a_scene_box_projected_through_the_calibration_lands_where_the_renderer_drew_it(light_world):
    """Boxes ahead (seen by the front and the shifted, turned augmented camera) and behind (the rear
    camera), turned against the lane: each box's /scene cube, moved into each camera's frame by /tf
    and projected with the published P, covers the pixels its rendering changed, edge for edge
    within 2 pixels (its shadow reaches 4 % past its footprint)."""
    roadmap = light_world.map
    lane = roadmap.lanes[controlled_lane(roadmap, roadmap.lane_signals)]
    (x, y), yaw = point_along(lane.centre, 60.0)
    ego = EgoState(float(x), float(y), yaw, 0.0, 0.0, 0.0, 0.0, 4.6, 1.9, 1.5)
    c, s = math.cos(yaw), math.sin(yaw)

    def box(forward: float, left: float, turn: float) -> StaticObstacle:
        at = (x + forward * c - left * s, y + forward * s + left * c)
        return StaticObstacle("crate", "box", *at, yaw + turn, 2.4, 1.4, 1.6)

    cameras = CONFIG.cameras(CameraShift(0.8, math.radians(12)))
    renderer = Renderer(roadmap)
    bare = renderer.render_views(_box_view(roadmap, ego, []), "clear", tuple(cameras.values()))
    stamp = 1_000_000_000
    seen = set()
    for obstacle in (box(11.0, 1.2, 0.5), box(-9.0, -0.8, -0.3)):
        view = _box_view(roadmap, ego, [obstacle])
        drawn = renderer.render_views(view, "clear", tuple(cameras.values()))
        [entity] = SceneUpdate.FromString(scene_update(view, stamp)).entities
        [cube] = entity.cubes
        half = np.array([cube.size.x, cube.size.y, cube.size.z]) / 2
        signs = np.array(list(np.ndindex(2, 2, 2))) * 2 - 1
        corners = np.hstack([signs * half, np.ones((8, 1))])
        world = pose(cube.pose.position, cube.pose.orientation) @ corners.T
        tree = {
            tf.child_frame_id: tf for tf in map(FrameTransform.FromString, transforms(view, cameras, stamp))
        }
        for (topic, spec), image, plain in zip(cameras.items(), drawn, bare, strict=True):
            cal = CameraCalibration.FromString(calibration(topic, spec, stamp))
            in_camera = np.linalg.inv(to_world(cal.frame_id, tree)) @ world
            if (in_camera[2] <= 0).any():
                continue  # the box is behind this camera
            uvw = np.array(cal.P).reshape(3, 4) @ in_camera
            uv = (uvw[:2] / uvw[2]).T
            changed = np.abs(image.astype(int) - plain.astype(int)).sum(axis=2) > 0
            rows, cols = np.nonzero(changed)
            drawn_box = (cols.min(), rows.min(), cols.max(), rows.max())
            projected = (*uv.min(axis=0), *uv.max(axis=0))
            assert np.abs(np.subtract(drawn_box, projected)).max() <= 2.0, (topic, drawn_box, projected)
            hull = np.zeros(changed.shape, np.uint8)
            cv2.fillConvexPoly(hull, cv2.convexHull(np.round(uv).astype(np.int32)), 1)
            overlap = (hull.astype(bool) & changed).sum() / (hull.astype(bool) | changed).sum()
            assert overlap > 0.85, (topic, overlap)
            seen.add(topic)
    assert seen == set(cameras)


# --- the clock ----------------------------------------------------------------------------------------


def _route(route_id: str, split: str, scenario: str) -> RouteFile:
    from datagen.scenarios import ScenarioSpec

    return RouteFile(route_id, split, 1, "clear", None, ("a",), "a_0", 0.0, 1.0,
                     scenarios=(ScenarioSpec(scenario, 0.0, {}),))  # fmt: skip


def test_a_route_starts_on_the_day_of_its_number_at_the_quarter_hour_of_its_type_and_split():
    start = route_start_ns(_route("HardBrake-train-0003", "train", "HardBrake"))
    utc = timezone.utc
    assert datetime.fromtimestamp(start / 1e9, utc) == datetime(2025, 1, 4, 6, 0, tzinfo=utc)
    eval_start = route_start_ns(_route("HardBrake-eval-0003", "eval", "HardBrake"))
    assert eval_start - start == SLOT_S * 10**9
    slots = {
        route_start_ns(_route(f"{kind}-{split}-0000", split, kind))
        for kind in ROUTE_TYPES[1:]
        for split in SPLITS
    }
    assert len(slots) == 2 * (len(ROUTE_TYPES) - 1)  # every type and split a slot of its own...
    assert max(slots) - min(slots) < DAY_S * 10**9  # ...within the day of its number
    assert 2 * len(ROUTE_TYPES) * SLOT_S <= DAY_S


@pytest.mark.e2e
def test_a_shard_logs_from_its_routes_start(routes, shard, messages):
    route = RouteFile.load(routes / "HardBrake-train-0000.toml")
    first_time, first = messages["/expert/labels"][0]
    assert first["time"] == 0.0 and first_time == route_start_ns(route)
    assert all(t == first_time + round(lab["time"] * 1e9) for t, lab in messages["/expert/labels"])


# --- the layout ---------------------------------------------------------------------------------------


def _field(schema: dict, path: str) -> dict:
    """The schema of a message path's field (`a.b[0].c`), as Foxglove's plot resolves it."""
    for part in path.split("."):
        name, _, index = part.partition("[")
        schema = schema["properties"][name]
        if index:
            schema = schema["items"]
    return schema


@pytest.mark.e2e
def test_the_layout_shows_only_topics_frames_and_fields_a_shard_has(shard, messages):
    layout = json.loads(LAYOUT.read_text())
    panels = layout["configById"]
    with open(shard, "rb") as f:
        summary = make_reader(f).get_summary()
    schemas = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    image = panels["Image!front"]["imageMode"]
    assert schemas[image["imageTopic"]].name == "foxglove.CompressedImage"
    assert schemas[image["calibrationTopic"]].name == "foxglove.CameraCalibration"
    assert panels["3D!topdown"]["followTf"] in {tf.child_frame_id for _, tf in messages["/tf"]}
    for panel in panels.values():
        assert set(panel.get("topics", {})) <= set(schemas)
    plots = [panel for name, panel in panels.items() if name.startswith("Plot!")]
    plotted = [path["value"] for panel in plots for path in panel["paths"]]
    wanted = ("speed", "target_speed", "waypoints[0].x", "waypoints[0].y")
    assert {f"/expert/labels.{field}" for field in wanted} <= set(plotted)
    for path in plotted:
        topic, _, field = path.partition(".")
        assert _field(json.loads(schemas[topic].data), field)["type"] == "number", path
    assert panels["RawMessages!labels"]["topicPath"] in schemas
    mosaic = json.dumps(layout["layout"])
    assert all(f'"{name}"' in mosaic for name in panels)
