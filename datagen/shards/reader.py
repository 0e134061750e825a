"""Reading shards: metadata, all labels of a route (small chunks only), one frame's image.

Keep a reader open per worker: opening reads the summary section once (~0.25 ms for a label-only
shard); after that a label pass touches only the zstd chunks and one image is one view of its own
~30 KB message in the mapped file.

Images sit in uncompressed chunks, so a message's bytes lie in the file as they are: on the first
image of a topic the reader reads that topic's message index records once (their offsets are
relative to the chunk's records, which start a fixed header length into the chunk record) and from
then on reads a frame's Message record straight at its file offset. mcap's own `iter_messages`
would read and walk the whole 1 MiB chunk per frame (~0.4 ms). A topic with any compressed chunk
(a shard not written by ShardWriter) is read through `iter_messages`.
"""

from __future__ import annotations

import json
import mmap
import os
import struct
import threading
import zlib
from pathlib import Path

import zstandard
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.summary import Summary

from datagen.errors import InputError, describe_error
from datagen.shards.clock import log_time_ns, shard_start_ns
from datagen.shards.labels import (
    FEATURE_ATTACHMENT,
    READABLE,
    decode_features,
    decode_labels,
    encode_features,
    features,
)

# A Chunk record: opcode, record length, start time, end time, uncompressed size, crc, then the
# compression string (4-byte length + text) and the 8-byte length of the records that follow.
_CHUNK_HEADER = 1 + 8 + 8 + 8 + 8 + 4 + 4 + 8
# A Message record: opcode, record length, channel id, sequence, log time, publish time, data.
_MESSAGE_HEADER = 1 + 8 + 2 + 4 + 8 + 8
_RECORD = struct.Struct("<BQ")
_INDEX_HEAD = struct.Struct("<HI")  # a MessageIndex record's channel id and records length
COMPRESSED_IMAGE_DATA = CompressedImage.DESCRIPTOR.fields_by_name["data"].number
_MAGIC = b"\x89MCAP0\r\n"
_FOOTER = struct.Struct("<BQQQI")  # opcode, length, summary start, summary offset start, summary crc
_U32, _U64 = struct.Struct("<I"), struct.Struct("<Q")
_INDEX_ENTRY = struct.Struct("<QQ")  # a metadata or attachment index's record offset and length
_ENDS = 1 << 14  # bytes read at each end of a shard: its magic, metadata, summary and footer


def protobuf_field(message: memoryview, number: int) -> memoryview:
    """The bytes of length-delimited field `number` of a serialised protobuf message, as a view (the
    protobuf runtime would copy them out); empty where it is absent, as protobuf reads it."""
    start, stop = protobuf_span(message, number)
    return message[start:stop]


def protobuf_span(message: memoryview, number: int) -> tuple[int, int]:
    """Where `protobuf_field` finds its bytes: (start, stop) within `message`, (0, 0) where absent."""
    pos = 0
    while pos < len(message):
        key, pos = _varint(message, pos)
        wire = key & 7
        if wire == 2:
            size, pos = _varint(message, pos)
            if key >> 3 == number:
                return pos, pos + size
            pos += size
        elif wire == 0:
            pos = _varint(message, pos)[1]
        elif wire in (1, 5):
            pos += 8 if wire == 1 else 4
        else:
            raise KeyError(f"protobuf wire type {wire}")
    return 0, 0


def _varint(data: memoryview, pos: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = data[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if byte < 0x80:
            return value, pos


def message_slots(stream, summary: Summary, topic: str) -> dict[int, tuple[int, int]] | None:
    """log_time -> (file offset of the Message record, bytes certain to hold it) for every message
    of `topic`, from the chunk indexes and message index records alone; None where a chunk holding
    the topic is compressed. The length bound is the distance to the next message of the chunk (of
    any channel) or to the end of its records; the record's own length is read with it."""
    ids = {cid for cid, c in summary.channels.items() if c.topic == topic}
    slots: dict[int, tuple[int, int]] = {}
    for chunk in summary.chunk_indexes:
        if not ids & set(chunk.message_index_offsets):
            continue
        if chunk.compression:
            return None
        start = chunk.chunk_start_offset + _CHUNK_HEADER + len(chunk.compression.encode())
        end = start + chunk.uncompressed_size
        mine, every = _message_index(stream, chunk, ids)
        bounds = dict(zip(every, [*every[1:], end - start], strict=True))
        for log_time, offset in mine:
            slots.setdefault(log_time, (start + offset, bounds[offset]))
    return slots


def message_payloads(stream, summary: Summary, topic: str) -> list[bytes] | None:
    """The data of every `topic` message in log-time order, read chunk by chunk: each chunk that
    holds the topic is read and decompressed once, and only the topic's records (found through its
    message index) are sliced out. mcap's `iter_messages` parses every record of those chunks, the
    scene boxes and transforms beside the labels: three times slower for a label pass. None where a
    chunk uses a compression other than zstd (the generic reader then reads it)."""
    ids = {cid for cid, c in summary.channels.items() if c.topic == topic}
    found: list[tuple[int, bytes]] = []
    for chunk in summary.chunk_indexes:
        if not ids & set(chunk.message_index_offsets):
            continue
        if chunk.compression not in ("", "zstd"):
            return None
        header = _CHUNK_HEADER + len(chunk.compression.encode())
        stream.seek(chunk.chunk_start_offset + header)
        records = stream.read(chunk.chunk_length - header)
        if chunk.compression:
            records = zstandard.decompress(records, max_output_size=chunk.uncompressed_size)
        for log_time, offset in _message_index(stream, chunk, ids)[0]:
            length = _RECORD.unpack_from(records, offset)[1]
            found.append((log_time, records[offset + _MESSAGE_HEADER : offset + _RECORD.size + length]))
    found.sort(key=lambda item: item[0])
    return [data for _, data in found]


def _message_index(stream, chunk, ids: set[int]) -> tuple[list[tuple[int, int]], list[int]]:
    """The (log_time, offset) entries of channels `ids` in one chunk, and every message offset of
    the chunk, sorted, from the chunk's message index records (one read)."""
    stream.seek(chunk.chunk_start_offset + chunk.chunk_length)
    data = stream.read(chunk.message_index_length)
    mine, every, pos = [], [], 0
    while pos < len(data):
        opcode, length = _RECORD.unpack_from(data, pos)
        if opcode == Opcode.MESSAGE_INDEX:
            channel, size = _INDEX_HEAD.unpack_from(data, pos + _RECORD.size)
            first = pos + _RECORD.size + _INDEX_HEAD.size
            entries = list(struct.iter_unpack("<QQ", data[first : first + size]))
            every += [offset for _, offset in entries]
            if channel in ids:
                mine += entries
        pos += _RECORD.size + length
    return mine, sorted(every)


def index_records(path: str | Path) -> tuple[dict[str, dict[str, str]], bytes] | None:
    """A shard's metadata records (as ShardReader.metadata) and its feature attachment's bytes:
    all the index build needs, read at the offsets the summary's indexes give, mostly from one read
    of each end of the file (~0.04 ms a label-only shard, where ShardReader, which parses every
    summary record with mcap's generic reader, takes ~0.25 ms).

    None where the file is anything but a whole shard of a readable schema version with a feature
    attachment first: unreadable, truncated, a summary whose CRC does not match (or none), missing
    metadata, another version. ShardReader(path) then reads it the generic way or says what is
    wrong, so every such file is treated as it always was.
    """
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        return _index_records(fd)
    except (struct.error, ValueError):  # a length or string past its record: not a whole shard
        return None
    finally:
        os.close(fd)


def _index_records(fd: int) -> tuple[dict[str, dict[str, str]], bytes] | None:
    size = os.fstat(fd).st_size
    head = os.pread(fd, min(size, _ENDS), 0)
    tail_start = max(0, size - _ENDS)
    tail = os.pread(fd, size - tail_start, tail_start)

    def read(offset: int, length: int) -> bytes:
        if offset >= tail_start:
            data = tail[offset - tail_start : offset - tail_start + length]
        elif offset + length <= len(head):
            data = head[offset : offset + length]
        else:
            data = os.pread(fd, length, offset)
        if len(data) != length:
            raise ValueError("a record past the end of the file")
        return data

    if size < 2 * len(_MAGIC) + _FOOTER.size or head[:8] != _MAGIC or tail[-8:] != _MAGIC:
        return None
    opcode, length, start, _, crc = _FOOTER.unpack_from(tail, len(tail) - len(_MAGIC) - _FOOTER.size)
    if opcode != Opcode.FOOTER or length != _FOOTER.size - _RECORD.size or not 0 < start < size or crc == 0:
        return None
    summary = read(start, size - len(_MAGIC) - _U32.size - start)  # the CRC covers up to its own field
    if zlib.crc32(summary) != crc:
        return None
    metadata_at, attachment_at, pos = [], None, 0
    footer = len(summary) - (_FOOTER.size - _U32.size)
    while pos < footer:
        opcode, length = _RECORD.unpack_from(summary, pos)
        if opcode == Opcode.METADATA_INDEX:
            metadata_at.append(_INDEX_ENTRY.unpack_from(summary, pos + _RECORD.size))
        elif opcode == Opcode.ATTACHMENT_INDEX and attachment_at is None:
            attachment_at = _INDEX_ENTRY.unpack_from(summary, pos + _RECORD.size)
        pos += _RECORD.size + length
    if pos != footer or attachment_at is None:
        return None
    metadata = {}
    for offset, length in metadata_at:
        record = read(offset, length)
        if _RECORD.unpack_from(record) != (Opcode.METADATA, length - _RECORD.size):
            return None
        name, pos = _string(record, _RECORD.size)
        end = pos + _U32.size + _U32.unpack_from(record, pos)[0]
        pos += _U32.size
        pairs = {}
        while pos < end:
            key, pos = _string(record, pos)
            pairs[key], pos = _string(record, pos)
        if pos != end:
            return None
        metadata[name] = pairs
    if not {"route", "result", "dataset"} <= set(metadata):
        return None
    if metadata["dataset"].get("schema_version") not in {str(v) for v in READABLE}:
        return None
    shard_start_ns(metadata["dataset"])  # raises ValueError where the start is not a number
    record = read(*attachment_at)
    if _RECORD.unpack_from(record) != (Opcode.ATTACHMENT, attachment_at[1] - _RECORD.size):
        return None
    name, pos = _string(record, _RECORD.size + 16)  # after the log and create times
    if name != FEATURE_ATTACHMENT:
        return None
    pos = _string(record, pos)[1]  # the media type
    data_size = _U64.unpack_from(record, pos)[0]
    data = record[pos + _U64.size : pos + _U64.size + data_size]
    return (metadata, data) if len(data) == data_size else None


def _string(record: bytes, pos: int) -> tuple[str, int]:
    """The length-prefixed UTF-8 string at `pos`, and the position after it."""
    size = _U32.unpack_from(record, pos)[0]
    raw = record[pos + _U32.size : pos + _U32.size + size]
    if len(raw) != size:
        raise ValueError("a string past the end of its record")
    return raw.decode(), pos + _U32.size + size


class ShardReader:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self.stream = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        except OSError as exc:
            raise InputError(f"{self.path}: cannot open the shard ({exc.strerror})") from None
        try:
            self.reader = make_reader(self.stream)
            self.summary = self.reader.get_summary()
            self.metadata = {m.name: dict(m.metadata) for m in self.reader.iter_metadata()}
        except (McapError, ValueError, EOFError, Exception) as exc:  # a truncated or foreign file
            self.stream.close()
            why = describe_error(exc)
            raise InputError(f"{self.path}: not a complete drivebuckets shard ({why})") from None
        if self.summary is None or not {"route", "result", "dataset"} <= set(self.metadata):
            self.stream.close()
            raise InputError(f"{self.path}: not a complete drivebuckets shard (no summary or metadata)")
        dataset = self.metadata["dataset"]
        try:
            self.version = int(dataset.get("schema_version", -1))
            self.start_ns = shard_start_ns(dataset)
        except ValueError as exc:  # a damaged record
            self.stream.close()
            why = f"its dataset record: {describe_error(exc)}"
            raise InputError(f"{self.path}: not a complete drivebuckets shard ({why})") from None
        if self.version not in READABLE:
            self.stream.close()
            raise InputError(
                f"{self.path}: label schema {self.version}, this version reads "
                f"{' and '.join(map(str, READABLE))} (collect the routes again with this version)"
            )
        self.topics = {c.topic for c in self.summary.channels.values()}
        self._slots: dict[str, dict[int, tuple[int, int]] | None] = {}
        self._map: mmap.mmap | None = None  # the file mapped read-only, on the first direct image read
        self._lock = threading.Lock()

    def messages(self, topic: str):
        for _, _, message in self.reader.iter_messages(topics=[topic], log_time_order=True):
            yield message

    def labels(self) -> list[dict]:
        """Every frame's labels, points as [x, y] pairs whatever the shard's schema version."""
        return [decode_labels(labels, self.version) for labels in self._json_messages("/expert/labels")]

    def decode_labels(self, data: bytes) -> dict:
        """One /expert/labels message of this shard as labels."""
        return decode_labels(json.loads(data), self.version)

    def log_time(self, time_s: float) -> int:
        """The log time (ns) of the frame whose labels say `time_s`: what `image` takes."""
        return log_time_ns(self.start_ns, time_s)

    def _json_messages(self, topic: str) -> list[dict]:
        """Every `topic` message parsed, in log-time order; a broken chunk or message is one line
        naming the shard."""
        try:
            with self._lock:  # decoding threads share the stream
                payloads = message_payloads(self.stream, self.summary, topic)
            if payloads is None:
                payloads = [m.data for m in self.messages(topic)]
            return [json.loads(data) for data in payloads]
        except (McapError, zstandard.ZstdError, struct.error, ValueError) as exc:  # a bit flipped, a cut
            raise InputError(f"{self.path}: a broken {topic} chunk ({describe_error(exc)})") from None

    def feature_table(self):
        """The index's features as an Arrow table, one row per frame: the shard's feature attachment
        (one small read), or derived from every frame's labels where a shard has none."""
        for attachment in self.reader.iter_attachments():
            if attachment.name == FEATURE_ATTACHMENT:
                return decode_features(attachment.data)
        return decode_features(encode_features([features(lab) for lab in self.labels()]))

    def states(self) -> list[dict]:
        return self._json_messages("/ego/state")

    def image(self, log_time_ns: int, topic: str = "/camera/front") -> bytes:
        """The JPEG bytes of the frame at `log_time_ns`: one read of its message (see the module
        docstring), or one chunk read where the topic's chunks are compressed."""
        return bytes(self.image_view(log_time_ns, topic))

    def image_view(self, log_time_ns: int, topic: str = "/camera/front") -> memoryview:
        """The same JPEG as a view into the file mapped in memory, valid while the reader is open:
        what a training loader decodes at once. A view of the mapped page-cache pages is neither a
        read system call nor a copy (a pread into a reused buffer cost ~0.1 ms of a ~0.8 ms read
        and decode at 512x256 on the loaded 2-core machine; fresh buffers cost more)."""
        slots = self._topic_slots(topic)
        if slots is None:
            with self._lock:  # the chunk path seeks the shared stream
                return memoryview(self._image_from_chunk(log_time_ns, topic))
        try:
            offset, bound = slots[log_time_ns]
        except KeyError:
            raise KeyError(f"{self.path}: no {topic} image at {log_time_ns}") from None
        start, stop = self._jpeg_span(offset, bound, topic, log_time_ns)
        return memoryview(self._map)[start:stop]

    def image_spans(self, topic: str) -> dict[int, tuple[int, int]] | None:
        """log_time -> (file offset, length) of the JPEG bytes of every `topic` message: what a reader
        that maps the file itself needs to take a frame's image without parsing anything (the training
        reader's sample table, model/samples.py). None where the topic's chunks are compressed."""
        slots = self._topic_slots(topic)
        if slots is None:
            return None
        spans = {}
        for log_time, (offset, bound) in slots.items():
            start, stop = self._jpeg_span(offset, bound, topic, log_time)
            spans[log_time] = (start, stop - start)
        return spans

    def _topic_slots(self, topic: str) -> dict[int, tuple[int, int]] | None:
        """The topic's message slots (see message_slots), read once, with the file mapped."""
        if topic not in self._slots or self._map is None:
            with self._lock:  # decoding threads share a reader: read its index and map it once
                if topic not in self._slots:
                    self._slots[topic] = message_slots(self.stream, self.summary, topic)
                if self._map is None:
                    self._map = mmap.mmap(self.stream.fileno(), 0, access=mmap.ACCESS_READ)
        return self._slots[topic]

    def _jpeg_span(self, offset: int, bound: int, topic: str, log_time_ns: int) -> tuple[int, int]:
        """(start, stop) in the file of the JPEG of the Message record at `offset` (within `bound`
        bytes): the record's opcode and length checked, then the CompressedImage's data field."""
        view = memoryview(self._map)[offset : offset + bound]
        opcode, length = _RECORD.unpack_from(view) if len(view) >= _RECORD.size else (None, 0)
        if opcode != Opcode.MESSAGE or _RECORD.size + length > len(view):
            raise InputError(f"{self.path}: no message record at offset {offset} ({topic}, {log_time_ns})")
        try:
            start, stop = protobuf_span(view[_MESSAGE_HEADER : _RECORD.size + length], COMPRESSED_IMAGE_DATA)
        except (IndexError, KeyError):
            raise InputError(f"{self.path}: a broken {topic} message at {log_time_ns}") from None
        return offset + _MESSAGE_HEADER + start, offset + _MESSAGE_HEADER + stop

    def _image_from_chunk(self, log_time_ns: int, topic: str) -> bytes:
        for _, _, message in self.reader.iter_messages(
            topics=[topic], starting_at=log_time_ns, ending_at=log_time_ns
        ):
            return CompressedImage.FromString(message.data).data
        raise KeyError(f"{self.path}: no {topic} image at {log_time_ns}")

    def close(self) -> None:
        if self._map is not None:
            try:
                self._map.close()
            except BufferError:  # a caller still holds an image view: the mapping goes with it
                pass
            self._map = None
        self.stream.close()

    def __enter__(self) -> ShardReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def is_complete(path: Path) -> bool:
    """Whether `path` is a whole shard of a readable schema version."""
    try:
        ShardReader(path).close()
        return True
    except InputError:
        return False
