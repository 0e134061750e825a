"""Reading shards: metadata, all labels of a route (small chunks only), one frame's image.

Keep a reader open per worker: opening reads the summary section once (~1 ms); after that a
label pass touches only the zstd chunks and one image costs one chunk read.
"""

from __future__ import annotations

import json
from pathlib import Path

from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from mcap.exceptions import McapError
from mcap.reader import make_reader

from datagen.errors import InputError
from datagen.shards.labels import (
    FEATURE_ATTACHMENT,
    SCHEMA_VERSION,
    decode_features,
    encode_features,
    features,
)


class ShardReader:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.stream = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        try:
            self.reader = make_reader(self.stream)
            self.summary = self.reader.get_summary()
            self.metadata = {m.name: dict(m.metadata) for m in self.reader.iter_metadata()}
        except (McapError, ValueError, EOFError, Exception) as exc:  # a truncated or foreign file
            self.stream.close()
            raise InputError(
                f"{self.path}: not a complete drivebuckets shard ({type(exc).__name__}: {exc})"
            ) from None
        if self.summary is None or not {"route", "result", "dataset"} <= set(self.metadata):
            self.stream.close()
            raise InputError(f"{self.path}: not a complete drivebuckets shard (no summary or metadata)")
        version = int(self.metadata["dataset"].get("schema_version", -1))
        if version != SCHEMA_VERSION:
            self.stream.close()
            raise InputError(f"{self.path}: label schema {version}, this version reads {SCHEMA_VERSION}")
        self.topics = {c.topic for c in self.summary.channels.values()}

    def messages(self, topic: str):
        for _, _, message in self.reader.iter_messages(topics=[topic], log_time_order=True):
            yield message

    def labels(self) -> list[dict]:
        return [json.loads(m.data) for m in self.messages("/expert/labels")]

    def feature_table(self):
        """The index's features as an Arrow table, one row per frame: the shard's feature attachment
        (one small read), or derived from every frame's labels where a shard has none."""
        for attachment in self.reader.iter_attachments():
            if attachment.name == FEATURE_ATTACHMENT:
                return decode_features(attachment.data)
        return decode_features(encode_features([features(lab) for lab in self.labels()]))

    def states(self) -> list[dict]:
        return [json.loads(m.data) for m in self.messages("/ego/state")]

    def image(self, log_time_ns: int, topic: str = "/camera/front") -> bytes:
        """The JPEG bytes of the frame at `log_time_ns` (one chunk read)."""
        for _, _, message in self.reader.iter_messages(
            topics=[topic], starting_at=log_time_ns, ending_at=log_time_ns
        ):
            return CompressedImage.FromString(message.data).data
        raise KeyError(f"{self.path}: no {topic} image at {log_time_ns}")

    def close(self) -> None:
        self.stream.close()

    def __enter__(self) -> ShardReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def is_complete(path: Path) -> bool:
    """Whether `path` is a whole, readable shard of this schema version."""
    try:
        ShardReader(path).close()
        return True
    except InputError:
        return False
