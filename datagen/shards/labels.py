"""The label schema: what `/ego/state` and `/expert/labels` carry per recorded frame, in one place.

Messages are JSON (Foxglove plots and inspects them as they are) described by JSON schemas that
are written into every shard. Every point is in the ego frame of the frame it belongs to (x forward,
y left, metres). SCHEMA_VERSION changes whenever a field changes meaning or encoding; the index and
the reader check it, and read every version in READABLE.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING

import numpy as np

from expert.geometry import frame_to_world, world_to_frame
from expert.plan import Hazards, LeadingObject, LeadingType, Plan, Source
from expert.world import Control, EgoState

if TYPE_CHECKING:
    from datagen.camera.augment import CameraShift

# 3: points as {x, y} objects, every object's properties described; real log times; a vehicle
# crosses past 35 degrees of relative yaw (the expert's leading rule), not past 0.5 rad
SCHEMA_VERSION = 3
READABLE = (2, 3)  # the versions the reader decodes (2: points as [x, y] pairs, logged from 1970)
WAYPOINTS = 10  # future ego positions ...
WAYPOINT_DT = 0.25  # ... this many seconds apart (2.5 s in all)
HORIZON = WAYPOINTS * WAYPOINT_DT

# The schemas follow the rules of Foxglove's JSON-schema parser, which drops a topic whose schema
# breaks one: every object lists its properties, an array's items are never arrays, types are
# boolean, integer (read as uint32), number, string, object or array. So a point is an object.
_NUMBER = {"type": "number"}
_METRES = {"type": "number", "description": "metres"}
POINT = {
    "type": "object",
    "description": "a point in the frame's ego frame: x forward, y left, metres",
    "properties": {"x": _NUMBER, "y": _NUMBER},
}


def _points(description: str) -> dict:
    return {"type": "array", "description": description, "items": POINT}


STATE_SCHEMA = {
    "title": "drivebuckets.EgoState",
    "type": "object",
    "properties": {
        "schema_version": {"type": "integer"},
        "frame": {"type": "integer"},
        "time": {"type": "number", "description": "seconds since the route's start"},
        "x": _NUMBER,
        "y": _NUMBER,
        "yaw": _NUMBER,
        "speed": _NUMBER,
        "accel": _NUMBER,
        "yaw_rate": _NUMBER,
        "steer_angle": _NUMBER,
        "steer": _NUMBER,
        "throttle": _NUMBER,
        "brake": _NUMBER,
        "route_s": _NUMBER,
        "lateral": _NUMBER,
    },
}

LABEL_SCHEMA = {
    "title": "drivebuckets.ExpertLabels",
    "type": "object",
    "properties": {
        "schema_version": {"type": "integer"},
        "frame": {"type": "integer"},
        "time": {"type": "number", "description": "seconds since the route's start"},
        "waypoints": _points("10 future ego positions, 0.25 s apart"),
        "path": _points("20 points 1 m apart along the expert's adjusted path, the first the origin"),
        "path_original": _points("the same along the unswerved route"),
        "changed_route": {"type": "boolean"},
        "target_points": _points("the next two route target points"),
        "command": {"type": "string"},
        "next_command": {"type": "string"},
        "speed": _NUMBER,
        "target_speed": _NUMBER,
        "speed_limit": _NUMBER,
        "accel": _NUMBER,
        "steer": _NUMBER,
        "throttle": _NUMBER,
        "brake": _NUMBER,
        "leading": {
            "type": "object",
            "description": "the object that lowered the expert's target speed most",
            "properties": {
                "type": {"type": "string", "enum": [t.value for t in LeadingType]},
                "id": {"type": "string"},
                "distance": _METRES,
                "relative_yaw": {"type": "number", "description": "its heading minus the ego's, rad"},
                "speed": _NUMBER,
            },
        },
        "hazards": {
            "type": "object",
            "description": "which kinds of hazard shaped the plan",
            "properties": {f.name: {"type": "boolean"} for f in fields(Hazards)},
        },
        "commentary": {"type": "string"},
        "route_s": _METRES,
        "camera_shift": {
            "type": "object",
            "description": (
                "where the frame has /camera/front_aug: that camera's shift, into whose frame a reader "
                "moves the labels for that view (datagen/camera/augment.py)"
            ),
            "properties": {"lateral": _METRES, "yaw": {"type": "number", "description": "rad"}},
        },
    },
}
# The labels' point lists: [x, y] pairs in memory (what ShardReader.labels gives for either
# version), {x, y} objects in a message of schema 3.
POINT_FIELDS = tuple(k for k, v in LABEL_SCHEMA["properties"].items() if v.get("items") is POINT)


def encode_labels(labels: dict) -> dict:
    """A frame's labels as the /expert/labels message carries them: points as {x, y} objects."""
    return {**labels, **{k: [{"x": x, "y": y} for x, y in labels[k]] for k in POINT_FIELDS}}


def decode_labels(message: dict, version: int) -> dict:
    """A decoded /expert/labels message of schema `version` as labels (points as [x, y] pairs),
    changed in place."""
    if version >= 3:
        for k in POINT_FIELDS:
            message[k] = [[p["x"], p["y"]] for p in message[k]]
    return message


# The per-frame features the bucket index needs, also written once per shard as a columnar
# attachment, so indexing a dataset parses one small record per shard, not every frame's labels.
FEATURE_ATTACHMENT = "features.arrow"  # an Arrow IPC stream, one column per feature


def encode_features(rows: list[dict]) -> bytes:
    """The features of all frames of a shard as one Arrow IPC stream."""
    import pyarrow as pa

    table = pa.table({k: [r[k] for r in rows] for k in (rows[0] if rows else {})})
    sink = pa.BufferOutputStream()
    with pa.ipc.new_stream(sink, table.schema) as writer:
        writer.write_table(table)
    return sink.getvalue().to_pybytes()


def decode_features(data: bytes):
    import pyarrow as pa

    return pa.ipc.open_stream(data).read_all()


@dataclass
class FrameFeatures:
    """The features of one frame, in the attachment's column order."""

    frame: int
    time: float
    speed: float  # m/s
    target_speed: float  # m/s, the expert's
    lateral: float  # m, |lateral offset| of the last waypoint (2.5 s ahead): how much the ego steers
    travel: float  # m, distance to the last waypoint: a standing frame with travel ahead is a start
    leading_type: str  # the expert's leading object (vehicle, walker, red_light, stop_sign, obstacle, none)
    leading_id: str
    leading_distance: float  # m
    leading_yaw: float  # rad, its heading relative to the ego's
    changed_route: bool  # the expert is swerving
    command: str


FRAME_FEATURES = tuple(f.name for f in fields(FrameFeatures))


def features(labels: dict) -> dict:
    """The features of one frame's labels, by name."""
    lead = labels["leading"]
    return vars(  # the record's own fields as a dict (asdict would deep-copy each value)
        FrameFeatures(
            frame=labels["frame"],
            time=labels["time"],
            speed=labels["speed"],
            target_speed=labels["target_speed"],
            lateral=abs(labels["waypoints"][-1][1]),
            travel=math.hypot(*labels["waypoints"][-1]),
            leading_type=lead["type"],
            leading_id=lead["id"],
            leading_distance=lead["distance"],
            leading_yaw=lead["relative_yaw"],
            changed_route=labels["changed_route"],
            command=labels["command"],
        )
    )


def to_ego(points: np.ndarray, ego: EgoState) -> np.ndarray:
    """World points (N, 2) in the ego frame of `ego`."""
    return world_to_frame(points, ego.x, ego.y, ego.yaw)


# Points of an ego frame back in the world, the pose as numbers (a recorded `/ego/state` works as
# well as an EgoState): the labels' name for it.
from_ego = frame_to_world


# The labels name a vehicle that leads for its forecast or its right of way by a prefix of its id.
_ID_PREFIX = {Source.FORECAST: "hazard:", Source.PRIORITY: "yield:"}


def _leading_id(leading: LeadingObject) -> str:
    if leading.type is LeadingType.VEHICLE:
        return _ID_PREFIX.get(leading.source, "") + leading.id
    return leading.id


def _r(points: np.ndarray) -> list[list[float]]:
    return np.round(np.asarray(points, dtype=float), 4).tolist()


@dataclass
class PendingFrame:
    """A recorded frame waiting for its future: labels are final once HORIZON seconds have passed."""

    frame: int
    step: int  # the simulation tick it was recorded at
    time: float  # seconds since the route's start
    log_time: int  # ns, its messages' log time and stamp (datagen.shards.clock)
    ego: EgoState
    control: Control
    plan: Plan
    target_points: np.ndarray  # world frame
    route_s: float
    lateral: float
    camera_shift: CameraShift | None  # the augmented camera's, where the frame has that view
    images: dict[str, bytes]  # topic -> JPEG
    messages: list[tuple[str, bytes]]  # (topic, serialised protobuf): the scene, transforms, calibrations

    def state(self) -> dict:
        e, c = self.ego, self.control
        return {
            "schema_version": SCHEMA_VERSION,
            "frame": self.frame,
            "time": round(self.time, 4),
            "x": e.x,
            "y": e.y,
            "yaw": e.yaw,
            "speed": e.speed,
            "accel": e.accel,
            "yaw_rate": e.yaw_rate,
            "steer_angle": e.steer_angle,
            "steer": c.steer,
            "throttle": c.throttle,
            "brake": c.brake,
            "route_s": self.route_s,
            "lateral": self.lateral,
        }

    def labels(self, future_xy: np.ndarray) -> dict:
        """The labels, given the ego's world positions at time + 0.25 k s for k = 1..10."""
        p, e, c = self.plan, self.ego, self.control
        return {
            "schema_version": SCHEMA_VERSION,
            "frame": self.frame,
            "time": round(self.time, 4),
            "waypoints": _r(to_ego(future_xy, e)),
            "path": _r(p.path),
            "path_original": _r(p.path_original),
            "changed_route": p.changed_route,
            "target_points": _r(to_ego(self.target_points, e)),
            "command": p.command.value,
            "next_command": p.next_command.value,
            "speed": e.speed,
            "target_speed": p.target_speed,
            "speed_limit": p.speed_limit,
            "accel": e.accel,
            "steer": c.steer,
            "throttle": c.throttle,
            "brake": c.brake,
            "leading": {
                "type": p.leading.type.value,
                "id": _leading_id(p.leading),
                "distance": round(p.leading.distance, 3),
                "relative_yaw": round(p.leading.relative_yaw, 4),
                "speed": round(p.leading.speed, 3),
            },
            "hazards": {k: bool(v) for k, v in vars(p.hazards).items()},  # not asdict: its copies cost
            "commentary": p.commentary,
            "route_s": round(self.route_s, 3),
            **(
                {"camera_shift": {"lateral": self.camera_shift.lateral, "yaw": self.camera_shift.yaw}}
                if self.camera_shift is not None
                else {}
            ),
        }
