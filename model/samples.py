"""The sample table: per row of the bucket index, everything a training sample needs but its pixels.

At dataset scale a loader worker draws frames from all over the index: with 15,000 shards nearly
every draw is another shard than the last. Parsing a shard's labels on each visit (~15 ms for a
200-frame route) or keeping every shard's labels once parsed (memory growing with the shards a
worker has seen) are both out. Instead the labels are parsed once, for the whole index, into one
fixed-width record per row: the label points in the front camera's frame and in the augmented
camera's (moved as the reader always moved them, then stored as float32, so samples are the same
bits as before), speed, acceleration, and the file offset and length of each JPEG the sample may
need (front, augmented, rear, and the previous frame's front and augmented view). A record is 592
bytes; 3M rows are 1.8 GB on disk, and a sample reads its row alone (SampleTable.record), through
the page cache the workers of a node share. Records are rows, not columns: one sample is one read.
(Storing both cameras' points costs 256 bytes a row and keeps samples bit for bit what the reader
gave when it moved the points per shard from the labels' float64 values.)

A table for the trainer lives in RUN/samples.npy (written atomically, with RUN/samples.json naming
the index it belongs to) and is reused by a resumed run; a Dataset made without one builds it in
memory (tests, benches). The build is parallel over processes: ~17,000 frames/s per core.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from datagen import atomic
from datagen.camera.augment import to_frames
from datagen.camera.weather import WEATHERS, Weather
from datagen.errors import InputError
from datagen.shards.reader import ShardReader

LAYOUT = 2  # changes whenever SAMPLE does: a table of another layout is rebuilt, never misread
FRONT, AUGMENTED, REAR = "/camera/front", "/camera/front_aug", "/camera/rear"
NIGHT = frozenset(w for w in WEATHERS if Weather.preset(w).night)
# The label points of a frame, stacked so that one to_frames call moves them all.
POINTS = {"target_points": slice(0, 2), "path": slice(2, 22), "waypoints": slice(22, 32)}
# The images of a record, by slot: the frame's three views, then the previous recorded frame's two
# front views (C1T2; the frame itself at a route's start).
SLOT_TOPICS = (FRONT, AUGMENTED, REAR, FRONT, AUGMENTED)
FRONT_SLOT, AUGMENTED_SLOT, REAR_SLOT, PREVIOUS_FRONT_SLOT, PREVIOUS_AUGMENTED_SLOT = range(5)
# A shard's image topics as bits (SampleTable.topics), for checking a configuration once per shard.
TOPIC_BITS = {FRONT: 1, AUGMENTED: 2, REAR: 4}
SAMPLE = np.dtype(
    [
        ("shard", "<u4"),  # code into SampleTable.shards
        ("frame", "<u4"),
        ("points", "<f4", (2, 32, 2)),  # POINTS in the front camera's frame, then the augmented one's
        ("speed", "<f4"),
        ("accel", "<f4"),  # the ego's longitudinal acceleration over the frame's last interval (m/s²)
        ("offset", "<u8", (len(SLOT_TOPICS),)),  # of each slot's JPEG in the shard file
        ("size", "<u4", (len(SLOT_TOPICS),)),  # its length; 0 where the shard lacks the view
        ("night", "?"),  # the route's weather is a night preset
        ("shift_changed", "?"),  # the augmented camera's shift differs from the previous frame's
    ],
    align=True,
)
_SHARDS_PER_TASK = 16


class SampleTable:
    """One SAMPLE record per index row, in memory or in a file. A sample's record is read from the
    file with one pread of its 592 bytes (`record`), not through a mapping: on this machine's kernel
    a fault on a mapped file maps a whole large folio of the page cache (~1.4 MB a sample), so each
    loader worker's resident memory grew towards the table's 1.8 GB; read, it stays the worker's
    own heap, and POSIX_FADV_RANDOM keeps the kernel from reading ahead around each row. A pickled
    table carries its path, not its rows."""

    def __init__(
        self, shards: list[str], topics: np.ndarray, fingerprint: str, rows: np.ndarray | None = None,
        path: Path | None = None,
    ) -> None:  # fmt: skip
        self.shards, self.topics, self.fingerprint = shards, topics, fingerprint
        self.path = path
        self._rows = rows
        self._file: tuple[int, int, int] | None = None  # (descriptor, rows, offset of row 0)

    @property
    def rows(self) -> np.ndarray:
        """All records (memory-mapped where the table is a file: for whole-table work, not samples)."""
        if self._rows is None:
            self._rows = np.load(self.path, mmap_mode="r")
        return self._rows

    def record(self, i: int) -> np.void:
        """Row i's record."""
        if self.path is None:
            return self._rows[i]
        fd, count, offset = self._file or self._open()
        if not 0 <= i < count:
            raise IndexError(f"row {i} of a sample table of {count}")
        return np.frombuffer(os.pread(fd, SAMPLE.itemsize, offset + i * SAMPLE.itemsize), SAMPLE)[0]

    def _open(self) -> tuple[int, int, int]:
        header = np.load(self.path, mmap_mode="r")  # numpy reads the .npy header
        fd = os.open(self.path, os.O_RDONLY)
        if hasattr(os, "posix_fadvise"):
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_RANDOM)
        self._file = (fd, len(header), header.offset)
        return self._file

    def __len__(self) -> int:
        return len(self._rows) if self._rows is not None else (self._file or self._open())[1]

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        if self.path is not None:  # a memmap would pickle as a copy of the whole table
            state["_rows"] = state["_file"] = None
        return state

    def first_without(self, topic: str) -> str | None:
        """The first shard (relative path) that has no `topic`, or None."""
        lacking = np.flatnonzero((self.topics & TOPIC_BITS[topic]) == 0)
        return self.shards[lacking[0]] if len(lacking) else None

    @classmethod
    def build(cls, index: pa.Table, data: Path, processes: int = 1) -> SampleTable:
        """The table of `index` (whose shard paths are relative to `data`), in memory."""
        rows_of = IndexRows(index)
        rows = np.zeros(len(rows_of.frames), SAMPLE)
        topics = _fill(rows, rows_of, data, processes)
        return cls(rows_of.shards, topics, rows_of.fingerprint, rows=rows)

    @classmethod
    def prepare(cls, index: pa.Table, data: Path, path: Path, processes: int = 1) -> SampleTable:
        """The table of `index` at `path` (RUN/samples.npy): reused where the one there belongs to
        this index and layout, else built there (atomically: a crash leaves no table claiming it)."""
        rows_of = IndexRows(index)
        meta = path.with_suffix(".json")
        try:
            stored = json.loads(meta.read_text())
            if stored["fingerprint"] == rows_of.fingerprint:
                table = cls(rows_of.shards, np.array(stored["topics"]), rows_of.fingerprint, path=path)
                if len(table) == len(rows_of.frames):
                    return table
        except (OSError, ValueError, KeyError):
            pass  # none there, or not ours: build it
        meta.unlink(missing_ok=True)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = atomic.temporary(path)
        rows = np.lib.format.open_memmap(tmp, mode="w+", dtype=SAMPLE, shape=(len(rows_of.frames),))
        topics = _fill(rows, rows_of, data, processes)
        rows.flush()
        del rows
        os.replace(tmp, path)
        atomic.write_text(meta, json.dumps({"fingerprint": rows_of.fingerprint, "topics": topics.tolist()}))
        return cls(rows_of.shards, topics, rows_of.fingerprint, path=path)


class IndexRows:
    """An index's rows as the table needs them: shard codes, frames, night flags, and the
    fingerprint that ties a stored table to exactly these rows."""

    def __init__(self, index: pa.Table) -> None:
        # Codes into the sorted shard names: the same whether the column was read as strings or as
        # a dictionary (the trainer's), and in whatever order the rows come.
        column = index.column("shard")
        self.shards: list[str] = sorted(pc.unique(column).to_pylist())
        self.codes = pc.index_in(column, value_set=pa.array(self.shards)).to_numpy().astype(np.uint32)
        self.frames = index.column("frame").to_numpy().astype(np.uint32)
        self.night = np.isin(index.column("weather").to_numpy(zero_copy_only=False), sorted(NIGHT))
        digest = hashlib.sha1(f"samples layout {LAYOUT}\n{json.dumps(self.shards)}".encode())
        for part in (self.codes, self.frames, self.night):
            digest.update(part.tobytes())
        # The index's shard stamps: shards collected again under the same names make another table.
        digest.update((index.schema.metadata or {}).get(b"shards", b""))
        self.fingerprint = digest.hexdigest()

    def groups(self) -> list[tuple[int, np.ndarray]]:
        """(shard code, the rows of that shard) for every shard, in code order."""
        order = np.argsort(self.codes, kind="stable")
        ends = np.cumsum(np.bincount(self.codes, minlength=len(self.shards)))
        return [(c, order[s:e]) for c, (s, e) in enumerate(zip([0, *ends[:-1]], ends, strict=True))]


def _fill(rows: np.ndarray, rows_of: IndexRows, data: Path, processes: int) -> np.ndarray:
    """Write every shard's records into `rows` (on `processes` processes where it pays); the
    shards' topic bits."""
    groups = rows_of.groups()
    tasks = [
        [
            (code, data / rows_of.shards[code], rows_of.frames[positions])
            for code, positions in groups[k : k + _SHARDS_PER_TASK]
        ]
        for k in range(0, len(groups), _SHARDS_PER_TASK)
    ]
    topics = np.zeros(len(groups), np.uint8)
    with _pool(min(processes, len(tasks))) as pool:
        for result in pool.map(_task, tasks) if pool is not None else map(_task, tasks):
            for code, records, bits in result:
                positions = groups[code][1]
                records["shard"] = code
                records["night"] = rows_of.night[positions]
                rows[positions] = records
                topics[code] = bits
    return topics


class _pool:
    """A forked process pool, or None for one process. Forked, not spawned: a spawned child imports
    the caller's main module again (a script without a main guard would start over) and every
    module it needs (~1 s); the children only parse labels (no OpenCV pool, no CUDA, no torch)."""

    def __init__(self, processes: int) -> None:
        self.processes = processes
        self.executor: ProcessPoolExecutor | None = None

    def __enter__(self) -> ProcessPoolExecutor | None:
        if self.processes > 1:
            self.executor = ProcessPoolExecutor(self.processes, mp_context=mp.get_context("fork"))
        return self.executor

    def __exit__(self, *exc) -> None:
        if self.executor is not None:
            self.executor.shutdown(cancel_futures=True)


def _task(shards: list[tuple[int, Path, np.ndarray]]) -> list[tuple[int, np.ndarray, int]]:
    return [(code, *shard_samples(path, frames)) for code, path, frames in shards]


def shard_samples(path: Path, frames: np.ndarray) -> tuple[np.ndarray, int]:
    """The records of `frames` (in that order) of one shard, and its topic bits. InputError names
    the shard where its labels or images are not what a sample needs."""
    with ShardReader(path) as reader:
        labels = reader.labels()
        spans = {topic: reader.image_spans(topic) for topic in TOPIC_BITS if topic in reader.topics}
        log_times = [reader.log_time(lab["time"]) for lab in labels]  # the image messages' log times
    points, shift = _label_points(path, labels, AUGMENTED in spans)
    position = {int(lab["frame"]): k for k, lab in enumerate(labels)}
    here = np.array([position.get(int(f), -1) for f in frames], dtype=np.int64)
    if (here < 0).any():
        raise InputError(f"{path}: no frame {frames[np.argmax(here < 0)]} (an index of another version?)")
    before = np.maximum(here - 1, 0)
    out = np.zeros(len(frames), SAMPLE)
    out["frame"] = frames
    out["points"][:, 0] = points[here]
    out["points"][:, 1] = (
        points[here] if shift is None else to_frames(points, shift[:, :1], shift[:, 1:])[here]
    )
    out["speed"] = [labels[k]["speed"] for k in here]
    out["accel"] = interval_accel(
        np.array([lab["speed"] for lab in labels], dtype=float), np.array([lab["time"] for lab in labels])
    )[here]
    if shift is not None:
        out["shift_changed"] = (shift[before] != shift[here]).any(axis=1)
    for slot, topic in enumerate(SLOT_TOPICS):
        if topic in spans:
            frames_of_slot = before if slot >= PREVIOUS_FRONT_SLOT else here
            times = [log_times[k] for k in frames_of_slot]
            out["offset"][:, slot], out["size"][:, slot] = _spans_of(path, topic, spans[topic], times)
    return out, sum(TOPIC_BITS[t] for t in spans)


def interval_accel(speeds: np.ndarray, times: np.ndarray) -> np.ndarray:
    """The ego's acceleration over the interval before each recorded frame, (v_t - v_t-1) / (t - t-1),
    and 0 at a route's first frame (every route starts at rest): the model's acceleration input, as
    the learned agent measures it between two predictions. Not the labels' `accel`, the last 50 ms
    tick's: the controller's pedals pulse tick by tick (2.9 m/s² on a tick of throttle, -0.1 on the
    next), so one tick's value says little of the second ahead. Driving on at the interval's
    acceleration misses the expert's position at 1 s by 0.25 m while moving, at the tick's by 0.33 m
    (the demo's data)."""
    out = np.zeros(len(speeds))
    if len(speeds) > 1:
        out[1:] = np.diff(speeds) / np.maximum(np.diff(times), 1e-6)
    return out


def _spans_of(
    path: Path, topic: str, spans: dict[int, tuple[int, int]] | None, times: list[int]
) -> np.ndarray:
    """(offsets, lengths) of the `topic` JPEGs at the log times `times`."""
    if spans is None:
        raise InputError(f"{path}: {topic} in compressed chunks (not a ShardWriter shard; collect it again)")
    try:
        return np.array([spans[t] for t in times], dtype=np.int64).reshape(-1, 2).T
    except KeyError as exc:
        raise InputError(f"{path}: no {topic} image at log time {exc.args[0]} ns") from None


def _label_points(path: Path, labels: list[dict], augmented: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """The labels' points (n, 32, 2), and the augmented camera's (lateral, yaw) per frame where the
    shard has that view."""
    try:
        points = np.array([[*lab["target_points"], *lab["path"], *lab["waypoints"]] for lab in labels])
    except (KeyError, ValueError) as exc:
        raise InputError(
            f"{path}: labels without 2 target points, 20 path points, 10 waypoints ({exc})"
        ) from None
    if points.shape[1:] != (32, 2):
        raise InputError(f"{path}: labels without 2 target points, 20 path points, 10 waypoints")
    if not augmented:
        return points, None
    try:
        shift = np.array([[lab["camera_shift"]["lateral"], lab["camera_shift"]["yaw"]] for lab in labels])
    except (KeyError, TypeError):
        raise InputError(f"{path}: {AUGMENTED} without a camera_shift in every frame's labels") from None
    return points, shift
