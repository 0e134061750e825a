"""The training reader: one sample per row of the bucket index, read from the MCAP shards.

Row i of the index (buckets/index.py) is sample i, so the BucketSampler's indices address the
Dataset directly. A sample is the front image (or the augmented camera's view, with its labels
moved into that frame's camera shift), optionally the previous recorded frame (C1T2; both seen from one
camera: where the augmented camera's shift changed in between, a mixed draw takes the front pair,
and `camera="augmented"` the frame itself as at a route's start) and the rear view (C2T1), and the
labels as tensors.

Everything but the pixels comes from the sample table (model/samples.py): one fixed-width record
per index row, built once (in the trainer RUN/samples.npy, read a row at a time), so a sample never
parses labels and its memory does not grow with the shards a worker has seen. The pixels are one
JPEG decode of a view into the shard's mapped file; a process keeps at most `open_shards` shards
mapped (model/shard_cache.py), least recently used out. The Dataset is pickled to DataLoader
workers (also with the spawn start method), so it holds only the table (by path where it is a
file) and plain arrays, and a forked worker closes whatever its parent had open.
"""

from __future__ import annotations

import operator
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import torch

from datagen.errors import InputError
from model.samples import (
    AUGMENTED,
    AUGMENTED_SLOT,
    FRONT,
    FRONT_SLOT,
    NIGHT,
    POINTS,
    PREVIOUS_AUGMENTED_SLOT,
    PREVIOUS_FRONT_SLOT,
    REAR,
    REAR_SLOT,
    SLOT_TOPICS,
    IndexRows,
    SampleTable,
)
from model.shard_cache import DEFAULT_CAP, ShardCache, window

__all__ = [  # FRONT, AUGMENTED, REAR and NIGHT live in model.samples and are read from here, too
    "AUGMENTED",
    "CAMERAS",
    "FRONT",
    "IMAGES",
    "NIGHT",
    "REAR",
    "DatasetConfig",
    "ShardDataset",
    "collate",
    "decode_rgb",
    "image_tensor",
    "uniform",
    "worker_init_fn",
]
IMAGES = ("image", "image_prev", "image_rear")  # the sample keys that hold images
CAMERAS = ("front", "augmented", "mixed")


@dataclass(frozen=True)
class DatasetConfig:
    camera: str = "mixed"  # "front", "augmented", or "mixed": augmented with aug_prob where a shard has it
    aug_prob: float = 0.5
    previous_frame: bool = False  # C1T2: also the previous recorded frame (the same frame at the start)
    rear: bool = False  # C2T1: also /camera/rear
    equalize_night: bool = False  # histogram equalisation of the luma of night-weather images
    seed: int = 0
    # Decode a batch's images on this many threads of the process that fetches it (OpenCV releases
    # the GIL): parallelism without worker processes' trip of every batch through shared memory.
    threads: int = 1
    open_shards: int = DEFAULT_CAP  # shards a process keeps mapped (model/shard_cache.py)

    def __post_init__(self) -> None:
        if self.threads < 1:
            raise InputError(f"threads {self.threads}: at least 1")
        if self.open_shards < 1:
            raise InputError(f"open_shards {self.open_shards}: at least 1")
        if self.camera not in CAMERAS:
            raise InputError(f"camera {self.camera!r}: one of {', '.join(CAMERAS)}")
        if not 0.0 <= self.aug_prob <= 1.0:
            raise InputError(f"aug_prob {self.aug_prob}: a probability in [0, 1]")


def uniform(seed: int, key: int) -> float:
    """A number in [0, 1) fixed by (seed, key): SplitMix64's finaliser over the pair, cheap enough
    to call per sample (a numpy Generator per draw costs more than the rest of the draw's logic)."""
    z = (seed * 0x9E3779B97F4A7C15 + key + 0x632BE59BD9B4E019) & 0xFFFFFFFFFFFFFFFF
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & 0xFFFFFFFFFFFFFFFF
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & 0xFFFFFFFFFFFFFFFF
    return ((z ^ (z >> 31)) >> 11) / float(1 << 53)


def worker_init_fn(worker_id: int) -> None:
    """For DataLoader(worker_init_fn=...): one OpenCV thread per worker, the workers are the
    parallelism (OpenCV's own pool would only contend with them)."""
    cv2.setNumThreads(1)


def decode_rgb(jpeg: bytes | memoryview, equalize: bool = False) -> np.ndarray:
    """A JPEG as uint8 (H, W, 3) RGB, decoded straight into RGB order (no channel shuffle after);
    with `equalize`, its luma histogram-equalised."""
    rgb = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR_RGB)
    if rgb is None:
        raise ValueError("not a decodable JPEG")
    if equalize:
        y, cr, cb = cv2.split(cv2.cvtColor(rgb, cv2.COLOR_RGB2YCrCb))
        rgb = cv2.cvtColor(cv2.merge([cv2.equalizeHist(y), cr, cb]), cv2.COLOR_YCrCb2RGB)
    return rgb


def image_tensor(rgb: np.ndarray) -> torch.Tensor:
    """(H, W, 3) uint8 to the (3, H, W) image a sample carries: a view with channels-last strides,
    not a copy (a transposing copy costs a quarter of a decode). `collate` stacks such views into
    a (B, 3, H, W) channels-last batch, which the model's uint8 resize also takes 2x faster."""
    return torch.from_numpy(rgb).permute(2, 0, 1)


def collate(samples: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """default_collate for ShardDataset samples, with the images stacked in their stored (H, W, 3)
    layout (one plain copy, into shared memory in a worker) and handed out as (B, 3, H, W)
    channels-last views. default_collate works too, with a slower transposing copy."""
    stored = [{k: v.permute(1, 2, 0) if k in IMAGES else v for k, v in s.items()} for s in samples]
    batch = torch.utils.data.default_collate(stored)
    for key in IMAGES:
        if key in batch:
            batch[key] = batch[key].permute(0, 3, 1, 2)
    return batch


class ShardDataset(torch.utils.data.Dataset):
    """Sample i is row i of the bucket index; `data` is the root its `shard` column is relative to;
    `samples` the index's sample table (built here, in memory, where none is given)."""

    def __init__(
        self,
        index: pa.Table | str | Path,
        data: str | Path,
        config: DatasetConfig = DatasetConfig(),
        samples: SampleTable | None = None,
    ) -> None:
        table = _read_index(index)
        self.data = Path(data)
        self.config = config
        shards = pc.unique(table.column("shard")).to_pylist()
        for rel in shards:
            if not (self.data / rel).is_file():
                raise InputError(f"{self.data / rel}: no such shard (named by the index)")
        self.samples = samples if samples is not None else SampleTable.build(table, self.data)
        if samples is not None and samples.fingerprint != IndexRows(table).fingerprint:
            raise InputError(f"{samples.path or 'samples'}: the sample table of another index")
        for needed, topic in ((config.camera == "augmented", AUGMENTED), (config.rear, REAR)):
            lacking = self.samples.first_without(topic) if needed else None
            if lacking is not None:
                how = "camera 'augmented' needs" if topic == AUGMENTED else "the rear view needs"
                raise InputError(f"{self.data / lacking}: no {topic} ({how} a shard collected with it)")
        self.paths = [self.data / rel for rel in self.samples.shards]
        self._local()

    def _local(self) -> None:
        """What belongs to one process: its open shards and its decoding threads (started on the
        first batch)."""
        self._cache = ShardCache(self.paths, self.config.open_shards)
        self._pool: ThreadPoolExecutor | None = None
        self._pid = os.getpid()

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, i: int | tuple[int, int]) -> dict[str, torch.Tensor]:
        """Sample of row i; or, for (row, draw) from buckets.sampler.KeyedDraws, of that row with
        the camera drawn per draw, so a frame drawn again is seen through the other camera half the
        time (a plain row index draws by the row: the same camera every time)."""
        cfg = self.config
        i, draw = (int(i[0]), int(i[1])) if isinstance(i, tuple) else (operator.index(i),) * 2
        if self._pid != os.getpid():
            self._forked()
        record = self.samples.record(i)
        augmented = bool(record["size"][AUGMENTED_SLOT]) and (
            cfg.camera == "augmented" or (cfg.camera == "mixed" and uniform(cfg.seed, draw) < cfg.aug_prob)
        )
        here, before = (
            (AUGMENTED_SLOT, PREVIOUS_AUGMENTED_SLOT) if augmented else (FRONT_SLOT, PREVIOUS_FRONT_SLOT)
        )
        if cfg.previous_frame and augmented and record["shift_changed"]:
            augmented = cfg.camera == "augmented"  # mixed: the front pair, seen from one camera
            here, before = (
                (AUGMENTED_SLOT, AUGMENTED_SLOT) if augmented else (FRONT_SLOT, PREVIOUS_FRONT_SLOT)
            )
        equalize = cfg.equalize_night and bool(record["night"])
        points = record["points"][int(augmented)]
        sample = {"image": self._image(record, here, equalize)}
        if cfg.previous_frame:
            sample["image_prev"] = self._image(record, before, equalize)
        if cfg.rear:
            sample["image_rear"] = self._image(record, REAR_SLOT, equalize)
        sample.update({name: torch.from_numpy(points[rows].copy()) for name, rows in POINTS.items()})
        sample["speed"] = torch.tensor(record["speed"])
        sample["accel"] = torch.tensor(record["accel"])
        sample["augmented"] = torch.tensor(augmented)
        sample["row"] = torch.tensor(i, dtype=torch.int64)
        return sample

    def __getitems__(self, rows: list) -> list[dict[str, torch.Tensor]]:
        """A batch's samples (the DataLoader's batched fetch), on `threads` threads."""
        if self.config.threads <= 1 or len(rows) <= 1:
            return [self[i] for i in rows]
        if self._pid != os.getpid():
            self._forked()
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.config.threads, thread_name_prefix="decode")
        return list(self._pool.map(self.__getitem__, rows))

    def _image(self, record: np.void, slot: int, equalize: bool) -> torch.Tensor:
        """The image of one slot of a sample record: a view of its JPEG in the mapped shard, decoded."""
        code, offset, size = int(record["shard"]), int(record["offset"][slot]), int(record["size"][slot])
        with self._cache.use(code) as mapped, window(mapped, offset, size) as jpeg:
            try:
                return image_tensor(decode_rgb(jpeg, equalize))
            except ValueError:
                frame, topic = record["frame"], SLOT_TOPICS[slot]
                raise InputError(
                    f"{self.paths[code]}: the {topic} image of frame {frame} does not decode"
                ) from None

    def _forked(self) -> None:
        """In a forked worker: close the parent's shards (their descriptors are this process's
        copies; its own readers would share file state with the parent's) and start afresh."""
        self._cache.close()
        self._local()

    @property
    def open_shards(self) -> int:
        """Shards this process has mapped now (at most config.open_shards)."""
        return len(self._cache)

    def close(self) -> None:
        """Close this process's shards (they reopen on the next sample)."""
        self._cache.close()
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in ("_cache", "_pool")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._local()


def _read_index(index: pa.Table | str | Path) -> pa.Table:
    if not isinstance(index, pa.Table):
        try:
            index = pq.read_table(index, columns=["shard", "frame", "weather"])
        except (OSError, pa.ArrowInvalid) as exc:
            raise InputError(f"{index}: not a readable index ({exc})") from None
    missing = {"shard", "frame", "weather"} - set(index.column_names)
    if missing:
        raise InputError(f"the index has no column {', '.join(sorted(missing))}")
    return index
