"""The training reader: one sample per row of the bucket index, read from the MCAP shards.

Row i of the index (buckets/index.py) is sample i, so the BucketSampler's indices address the
Dataset directly. A sample is the front image (or the augmented camera's view, with its labels
moved into that frame's camera shift), optionally the previous recorded frame (C1T2; both seen from one
camera: where the augmented camera's shift changed in between, a mixed draw takes the front pair,
and `camera="augmented"` the frame itself as at a route's start) and the rear view (C2T1), and the
labels as tensors.

Readers are opened lazily, once per process and shard, and kept open: the Dataset is pickled to
DataLoader workers (also with the spawn start method), so `__init__` keeps only plain arrays, and a
forked worker drops whatever its parent had opened. On a shard's first use its labels are parsed
once into arrays (the label chunks are small), and an image is then one read of its message (see
datagen/shards/reader.py) and one JPEG decode.
"""

from __future__ import annotations

import operator
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from datagen.camera.augment import to_frames
from datagen.camera.weather import WEATHERS, Weather
from datagen.errors import InputError
from datagen.shards.reader import ShardReader

FRONT, AUGMENTED, REAR = "/camera/front", "/camera/front_aug", "/camera/rear"
IMAGES = ("image", "image_prev", "image_rear")  # the sample keys that hold images
CAMERAS = ("front", "augmented", "mixed")
NIGHT = frozenset(w for w in WEATHERS if Weather.preset(w).night)
# The label points of a frame, stacked so that one CameraShift.to_frame call moves them all.
POINTS = {"target_points": slice(0, 2), "path": slice(2, 22), "waypoints": slice(22, 32)}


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

    def __post_init__(self) -> None:
        if self.threads < 1:
            raise InputError(f"threads {self.threads}: at least 1")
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


@dataclass
class _Shard:
    """One shard as this process reads it: the open reader and its labels as arrays, by frame."""

    reader: ShardReader
    position: dict[int, int]  # frame -> position in the arrays (frames in recorded order)
    log_time: np.ndarray  # (n,) int64, the image messages' log time
    # (2, n, 32, 2) float32: the labels' points (POINTS), in the front camera's frame and the augmented one's
    points: np.ndarray
    speed: np.ndarray  # (n,) float32
    accel: np.ndarray  # (n,) float32, the ego's longitudinal acceleration (m/s²)
    augmented: bool  # whether the shard has /camera/front_aug
    shift: np.ndarray | None  # (n, 2): the augmented camera's lateral and yaw per frame, where it has one

    @classmethod
    def open(cls, path: Path, cfg: DatasetConfig) -> _Shard:
        reader = ShardReader(path)
        try:
            return cls._read(reader, path, cfg)
        except BaseException:
            reader.close()
            raise

    @classmethod
    def _read(cls, reader: ShardReader, path: Path, cfg: DatasetConfig) -> _Shard:
        augmented = AUGMENTED in reader.topics
        if cfg.camera == "augmented" and not augmented:
            raise InputError(f"{path}: no {AUGMENTED} (camera 'augmented' needs a shard collected with it)")
        if cfg.rear and REAR not in reader.topics:
            raise InputError(f"{path}: no {REAR} (the rear view needs a shard collected with --rear)")
        labels = reader.labels()
        try:
            points = np.array([[*lab["target_points"], *lab["path"], *lab["waypoints"]] for lab in labels])
        except (KeyError, ValueError) as exc:
            raise InputError(
                f"{path}: labels without 2 target points, 20 path points, 10 waypoints ({exc})"
            ) from None
        if points.shape[1:] != (32, 2):
            raise InputError(f"{path}: labels without 2 target points, 20 path points, 10 waypoints")
        moved, shift = points, None
        if augmented:
            try:
                shift = np.array(
                    [[lab["camera_shift"]["lateral"], lab["camera_shift"]["yaw"]] for lab in labels]
                )
            except (KeyError, TypeError):
                raise InputError(
                    f"{path}: {AUGMENTED} without a camera_shift in every frame's labels"
                ) from None
            moved = to_frames(points, shift[:, :1], shift[:, 1:])
        return cls(
            reader=reader,
            position={int(lab["frame"]): k for k, lab in enumerate(labels)},
            log_time=np.array([reader.log_time(lab["time"]) for lab in labels], dtype=np.int64),
            points=np.stack([points, moved]).astype(np.float32),
            speed=np.array([lab["speed"] for lab in labels], dtype=np.float32),
            accel=np.array([lab["accel"] for lab in labels], dtype=np.float32),
            augmented=augmented,
            shift=shift,
        )


class ShardDataset(torch.utils.data.Dataset):
    """Sample i is row i of the bucket index; `data` is the root its `shard` column is relative to."""

    def __init__(
        self, index: pa.Table | str | Path, data: str | Path, config: DatasetConfig = DatasetConfig()
    ) -> None:
        table = _read_index(index)
        shards = table.column("shard").combine_chunks().dictionary_encode()
        self.data = Path(data)
        self.config = config
        self.shards: list[str] = shards.dictionary.to_pylist()
        self.shard = shards.indices.to_numpy().astype(np.int32)
        self.frame = table.column("frame").to_numpy().astype(np.int32)
        self.night = np.isin(table.column("weather").to_numpy(zero_copy_only=False), list(NIGHT))
        for rel in self.shards:
            if not (self.data / rel).is_file():
                raise InputError(f"{self.data / rel}: no such shard (named by the index)")
        self._local()

    def _local(self) -> None:
        """What belongs to one process: its open shards, the lock that guards opening them, and its
        decoding threads (started on the first batch)."""
        self._open: dict[int, _Shard] = {}
        self._lock = threading.Lock()
        self._pool: ThreadPoolExecutor | None = None
        self._pid = os.getpid()

    def __len__(self) -> int:
        return len(self.frame)

    def __getitem__(self, i: int | tuple[int, int]) -> dict[str, torch.Tensor]:
        """Sample of row i; or, for (row, draw) from buckets.sampler.KeyedDraws, of that row with
        the camera drawn per draw, so a frame drawn again is seen through the other camera half the
        time (a plain row index draws by the row: the same camera every time)."""
        cfg = self.config
        i, draw = (int(i[0]), int(i[1])) if isinstance(i, tuple) else (operator.index(i),) * 2
        code, frame = int(self.shard[i]), int(self.frame[i])
        shard = self._shard(code)
        k = shard.position.get(frame)
        if k is None:
            raise InputError(
                f"{self.data / self.shards[code]}: no frame {frame} (an index of another version?)"
            )
        augmented = shard.augmented and (
            cfg.camera == "augmented" or (cfg.camera == "mixed" and uniform(cfg.seed, draw) < cfg.aug_prob)
        )
        before = max(k - 1, 0)
        if cfg.previous_frame and augmented and (shard.shift[before] != shard.shift[k]).any():
            augmented = cfg.camera == "augmented"  # mixed: the front pair, seen from one camera
            before = before if not augmented else k  # augmented only: the frame itself, as at a start
        topic = AUGMENTED if augmented else FRONT
        equalize = cfg.equalize_night and bool(self.night[i])
        points = shard.points[int(augmented), k]
        sample = {"image": self._image(shard, code, k, topic, equalize)}
        if cfg.previous_frame:
            sample["image_prev"] = self._image(shard, code, before, topic, equalize)
        if cfg.rear:
            sample["image_rear"] = self._image(shard, code, k, REAR, equalize)
        sample.update({name: torch.from_numpy(points[rows].copy()) for name, rows in POINTS.items()})
        sample["speed"] = torch.tensor(shard.speed[k])
        sample["accel"] = torch.tensor(shard.accel[k])
        sample["augmented"] = torch.tensor(augmented)
        sample["row"] = torch.tensor(i, dtype=torch.int64)
        return sample

    def __getitems__(self, rows: list) -> list[dict[str, torch.Tensor]]:
        """A batch's samples (the DataLoader's batched fetch), on `threads` threads."""
        if self.config.threads <= 1 or len(rows) <= 1:
            return [self[i] for i in rows]
        if self._pid != os.getpid():
            self._local()
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.config.threads, thread_name_prefix="decode")
        return list(self._pool.map(self.__getitem__, rows))

    def _image(self, shard: _Shard, code: int, k: int, topic: str, equalize: bool) -> torch.Tensor:
        log_time = int(shard.log_time[k])
        try:
            return image_tensor(decode_rgb(shard.reader.image_view(log_time, topic), equalize))
        except ValueError:
            raise InputError(
                f"{self.data / self.shards[code]}: the {topic} image at {log_time} ns does not decode"
            ) from None

    def _shard(self, code: int) -> _Shard:
        """The shard open in this process (a forked worker starts afresh: its parent's readers
        share file offsets with it)."""
        if self._pid != os.getpid():
            self._local()
        shard = self._open.get(code)
        if shard is None:
            with self._lock:  # two decoding threads must not open (and parse) the same shard twice
                shard = self._open.get(code)
                if shard is None:
                    shard = self._open[code] = _Shard.open(self.data / self.shards[code], self.config)
        return shard

    def close(self) -> None:
        """Close this process's readers (they reopen on the next sample)."""
        for shard in self._open.values():
            shard.reader.close()
        self._open = {}
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in ("_open", "_lock", "_pool")}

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
