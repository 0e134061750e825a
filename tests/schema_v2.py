"""Schema 2 as it was written (up to commit 32553e0): its label schema, and an explicit encoder that
turns a shard of today's schema into one of schema 2, so the tests can show that the readers still
read the shards collected before schema 3. The schema lives in datagen/shards/labels.py; schema 2's
is derived from it here by what schema 3 changed.

Schema 2 differs from 3 in its encoding only: points are [x, y] pairs (which Foxglove's JSON-schema
parser refuses, as it does an object without properties), log times count from 0 (1 January 1970),
and the `dataset` record has no start time.
"""

from __future__ import annotations

import json
from pathlib import Path

from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from datagen.shards.clock import START_KEY
from datagen.shards.labels import FEATURE_ATTACHMENT, LABEL_SCHEMA, POINT_FIELDS, STATE_SCHEMA
from datagen.shards.reader import ShardReader

_PAIRS = {
    "type": "array",
    "items": {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2},
}
# Schema 2's labels: schema 3's fields, its points as pairs and its objects without properties.
LABEL_SCHEMA_V2 = {
    **LABEL_SCHEMA,
    "properties": {
        **LABEL_SCHEMA["properties"],
        **dict.fromkeys(POINT_FIELDS, _PAIRS),
        **{name: {"type": "object"} for name in ("leading", "hazards", "camera_shift")},
    },
}
IMAGE_TOPICS = ("/camera/front", "/camera/front_aug", "/camera/rear")


def write_v2(shard: Path, out: Path) -> Path:
    """`shard` (schema 3) re-encoded as schema 2 at `out`: its images, states and labels (points
    as pairs, `schema_version` 2), logged from 0, and its metadata and feature attachment."""
    with ShardReader(shard) as reader:
        start, labels, states = reader.start_ns, reader.labels(), reader.states()
        metadata = reader.metadata
        features = next(a.data for a in reader.reader.iter_attachments() if a.name == FEATURE_ATTACHMENT)
        images = [
            (channel.topic, message)
            for _, channel, message in reader.reader.iter_messages(topics=IMAGE_TOPICS, log_time_order=True)
        ]
    with open(out, "wb") as stream:
        writer = Writer(stream, compression=CompressionType.NONE)
        writer.start(profile="", library="drivebuckets shards v2")
        image_schema = writer.register_schema("foxglove.CompressedImage", "protobuf", _descriptor(shard))
        channels = {t: writer.register_channel(t, "protobuf", image_schema) for t in {t for t, _ in images}}
        for topic, schema in (("/ego/state", STATE_SCHEMA), ("/expert/labels", LABEL_SCHEMA_V2)):
            sid = writer.register_schema(schema["title"], "jsonschema", json.dumps(schema).encode())
            channels[topic] = writer.register_channel(topic, "json", sid)
        for topic, message in images:
            image = CompressedImage.FromString(message.data)
            image.timestamp.FromNanoseconds(message.log_time - start)
            t = message.log_time - start
            writer.add_message(channels[topic], t, image.SerializeToString(), t, message.sequence)
        for topic, rows in (("/ego/state", states), ("/expert/labels", labels)):
            for row in rows:
                t = round(row["time"] * 1e9)
                writer.add_message(channels[topic], t, json.dumps({**row, "schema_version": 2}).encode(), t)
        dataset = {k: v for k, v in metadata["dataset"].items() if k != START_KEY}
        writer.add_metadata("route", metadata["route"])
        writer.add_metadata("dataset", {**dataset, "schema_version": "2"})
        writer.add_attachment(0, 0, FEATURE_ATTACHMENT, "application/vnd.apache.arrow.stream", features)
        writer.add_metadata("result", metadata["result"])
        writer.finish()
    return out


def _descriptor(shard: Path) -> bytes:
    with open(shard, "rb") as f:
        schemas = make_reader(f).get_summary().schemas.values()
    return next(s.data for s in schemas if s.name == "foxglove.CompressedImage")
