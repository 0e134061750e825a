"""Writing one route as one MCAP shard that Foxglove opens as it is.

Layout, for training: images go into uncompressed chunks of about 1 MiB (JPEG does not compress
further, and an uncompressed chunk is the cheapest random read); after each such chunk, the states
and labels of the same frames go into a zstd chunk of their own, and their scene, transforms and
calibrations into another, so reading all labels never touches an image or the scene and one
frame's image is one chunk read.

The shard is written as `<name>.mcap.partial` and renamed to `<name>.mcap` only once it is complete,
closed and synced: a file named `.mcap` is always whole.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

from datagen.shards.cameras import calibration_topic, frame_id
from datagen.shards.clock import START_KEY
from datagen.shards.labels import (
    FEATURE_ATTACHMENT,
    LABEL_SCHEMA,
    SCHEMA_VERSION,
    STATE_SCHEMA,
    PendingFrame,
    encode_features,
    encode_labels,
    features,
)

IMAGE_CHUNK = 1 << 20
# The JSON messages are trees built fresh per frame, with no cycle to look for: skipping json's
# check for one makes encoding a frame's state and labels a fifth faster (the same bytes).
_JSON = json.JSONEncoder(check_circular=False)
PARTIAL = ".partial"
IMAGE_TOPICS = ("/camera/front", "/camera/front_aug", "/camera/rear")


def partial_path(final: Path) -> Path:
    return final.with_name(final.name + PARTIAL)


class ShardWriter:
    def __init__(
        self,
        final: Path,
        route_meta: dict[str, str],
        dataset_meta: dict[str, str],
        image_topics: tuple[str, ...] = IMAGE_TOPICS[:2],
        start_ns: int = 0,
    ) -> None:
        """`start_ns`: the log time of the route's start (datagen.shards.clock.route_start_ns)."""
        self.final = final
        self.start_ns = start_ns
        self.tmp = partial_path(final)
        self.tmp.parent.mkdir(parents=True, exist_ok=True)
        self.stream = open(self.tmp, "wb")  # noqa: SIM115 - closed in close()/abort()
        # The writer never cuts chunks itself: _flush_images decides where images end.
        self.mcap = Writer(self.stream, chunk_size=1 << 30, compression=CompressionType.NONE)
        self.mcap.start(profile="", library=f"drivebuckets shards v{SCHEMA_VERSION}")
        self.channels: dict[str, int] = {}
        self.schemas: dict[str, int] = {}
        for topic in image_topics:
            self._proto_channel(topic, CompressedImage)
        for topic in image_topics:
            self._proto_channel(calibration_topic(topic), CameraCalibration)
        self._proto_channel("/scene", SceneUpdate)
        self._proto_channel("/tf", FrameTransform)
        self._json_channel("/ego/state", STATE_SCHEMA)
        self._json_channel("/expert/labels", LABEL_SCHEMA)
        self.mcap.add_metadata("route", route_meta)
        self.mcap.add_metadata(
            "dataset", {**dataset_meta, "schema_version": str(SCHEMA_VERSION), START_KEY: str(start_ns)}
        )
        self.pending_labels: list[tuple[str, int, bytes]] = []  # (topic, log time, message)
        self.pending_scene: list[tuple[str, int, bytes]] = []
        self.features: list[dict] = []
        self.image_bytes = 0
        self.frames = 0

    def _proto_channel(self, topic: str, message) -> None:
        name = message.DESCRIPTOR.full_name
        if name not in self.schemas:  # one schema record per message type, however many channels
            descriptors = build_file_descriptor_set(message).SerializeToString()
            self.schemas[name] = self.mcap.register_schema(name, "protobuf", descriptors)
        self.channels[topic] = self.mcap.register_channel(topic, "protobuf", self.schemas[name])

    def _json_channel(self, topic: str, schema: dict) -> None:
        sid = self.mcap.register_schema(schema["title"], "jsonschema", json.dumps(schema).encode())
        self.channels[topic] = self.mcap.register_channel(topic, "json", sid)

    def add(self, frame: PendingFrame, labels: dict) -> None:
        """One finished frame: its images now, its small messages with the next zstd chunks."""
        t = frame.log_time
        for topic, jpeg in frame.images.items():
            msg = CompressedImage(frame_id=frame_id(topic), data=jpeg, format="jpeg")
            msg.timestamp.FromNanoseconds(t)
            data = msg.SerializeToString()
            self.mcap.add_message(
                self.channels[topic], log_time=t, publish_time=t, data=data, sequence=frame.frame
            )
            self.image_bytes += len(data)
        self.pending_labels += [
            ("/ego/state", t, _JSON.encode(frame.state()).encode()),
            ("/expert/labels", t, _JSON.encode(encode_labels(labels)).encode()),
        ]
        self.pending_scene += [(topic, t, data) for topic, data in frame.messages]
        self.features.append(features(labels))
        self.frames += 1
        if self.image_bytes >= IMAGE_CHUNK:
            self._flush_images()

    def _flush_images(self) -> None:
        """Close the image chunk, then write the small messages of its frames as two zstd chunks:
        their states and labels, then their scene, transforms and calibrations (which only a viewer
        reads: a pass over the labels skips that chunk whole).

        The mcap writer takes one compression for a whole file; it is switched for the small chunks
        only (a private attribute: tests/test_collect.py checks the chunk layout, so a change in
        mcap shows there)."""
        self.mcap.flush()
        self.mcap._Writer__compression = CompressionType.ZSTD  # noqa: SLF001
        for pending in (self.pending_labels, self.pending_scene):
            for topic, t, data in pending:
                self.mcap.add_message(self.channels[topic], log_time=t, publish_time=t, data=data)
            self.mcap.flush()
        self.mcap._Writer__compression = CompressionType.NONE  # noqa: SLF001
        self.pending_labels, self.pending_scene, self.image_bytes = [], [], 0

    def close(self, result: dict[str, str]) -> Path:
        """Finish with the route's result, sync, and only then give the file its final name."""
        self._flush_images()
        self.mcap.add_attachment(0, 0, FEATURE_ATTACHMENT, "application/vnd.apache.arrow.stream",
                                 encode_features(self.features))  # fmt: skip
        self.mcap.add_metadata("result", result)
        self.mcap.finish()
        self.stream.flush()
        os.fsync(self.stream.fileno())
        self.stream.close()
        os.replace(self.tmp, self.final)
        return self.final

    def abort(self) -> None:
        self.stream.close()
        self.tmp.unlink(missing_ok=True)
