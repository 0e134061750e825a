"""Training at dataset scale: 10,000 shards / 3M frames through a DataLoader with 2 workers under
`ulimit -n 512`, open files and memory per worker watched batch by batch.

The dataset is synthesised with the real writer (datagen/shards/writer.py: ShardWriter.add, the
same chunk layout, feature attachment and metadata records as a collect), not rendered: per frame
a front and an augmented JPEG of 64x32 px (~900 bytes, drawn from a pool of pre-encoded noise
images), labels drawn from a pool of bench/index.py's realistic label records with the frame, its
time and its segment's camera shift set, and a small ego state; per shard a scenario type and a
weather in turn. Then, as the trainer does it: the index (buckets.index.build_index), the sample
table (model.samples, built on every core), the trainer's bucket sampler over the index
(model.train_data.make_sampler), and a slice of its first epoch through ShardDataset (camera
"mixed") and a DataLoader of 2 workers, batch 32. The open-files limit is lowered to 512 before
the workers start; the workers' descriptors and resident memory are read from /proc after every
batch. The last line:

  scale: shards S frames F fds_peak N rss_peak_mb M samples_per_s X

(peaks per worker: the higher of the two). The run passes where it finishes with fds_peak below
512 and the peak resident memory of the second half of the batches within 10 % of the first
half's. The synthetic data lies in a temporary folder (on /tmp unless --keep-data) and is deleted
after the run. Needs ~8 GB of free disk for the default size.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import torch
from index import label  # bench/index.py, this script's neighbour: realistic label records
from torch.utils.data import DataLoader

from buckets.definitions import BucketConfig
from buckets.index import build_index
from buckets.sampler import KeyedDraws
from cli.report import machine
from datagen.camera.augment import SEGMENT_FRAMES, draw_shift
from datagen.camera.camera import CameraSpec
from datagen.camera.weather import WEATHERS
from datagen.scenarios import SCENARIOS
from datagen.shards.clock import log_time_ns
from datagen.shards.writer import ShardWriter
from model.dataset import DatasetConfig, ShardDataset, collate, worker_init_fn
from model.distributed import Ranks, cores
from model.samples import SampleTable
from model.train import TrainConfig
from model.train_data import make_sampler, read_index

FILES = 512  # the open-files limit the loader runs under
BATCH = 32
POOL = 997  # label records to draw from (prime: shards do not repeat each other's sequence)
BYTES_PER_FRAME = 2600  # on disk, shards and sample table together (measured: ~2,300 + 592)


@dataclass
class SyntheticFrame:
    """What ShardWriter.add reads of a PendingFrame (no scene, transforms or calibrations)."""

    frame: int
    log_time: int
    images: dict[str, bytes]
    state_record: dict
    messages: list[tuple[str, bytes]] = field(default_factory=list)

    def state(self) -> dict:
        return self.state_record


def jpegs(count: int, seed: int) -> list[bytes]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        noise = cv2.GaussianBlur((rng.random((32, 64, 3)) * 255).astype(np.uint8), (5, 5), 2)
        out.append(cv2.imencode(".jpg", noise, [cv2.IMWRITE_JPEG_QUALITY, 50])[1].tobytes())
    return out


def write_shards(task: tuple[Path, range, int]) -> int:
    """Shards `numbers` of `frames` frames each under `data`; the frames written."""
    data, numbers, frames = task
    rng = np.random.default_rng(numbers.start)
    pool = [label(k, rng) for k in range(POOL)]
    images = jpegs(32, numbers.start)
    scenarios, camera = sorted(SCENARIOS), json.dumps(asdict(CameraSpec()))
    for n in numbers:
        scenario, weather = scenarios[n % len(scenarios)], WEATHERS[n // len(scenarios) % len(WEATHERS)]
        start = n * 10**12  # each route's own log-time base, as a collect's (datagen/shards/clock.py)
        writer = ShardWriter(
            data / scenario / f"{scenario}-scale-{n:05d}.mcap",
            {"id": f"{scenario}-scale-{n:05d}", "scenario": scenario, "weather": weather, "seed": str(n)},
            {"package_version": "bench", "fps": "5.0", "camera": camera, "rear": "False"},
            start_ns=start,
        )
        shifts = [draw_shift(n, s) for s in range(-(-frames // SEGMENT_FRAMES))]
        for k in range(frames):
            shift = shifts[k // SEGMENT_FRAMES]
            labels = dict(pool[(n * 31 + k) % POOL], frame=k, time=round(0.2 * k, 4))
            labels["camera_shift"] = {"lateral": shift.lateral, "yaw": shift.yaw}
            front, augmented = images[(n + k) % 32], images[(n + 3 * k + 1) % 32]
            record = {"frame": k, "time": labels["time"], "speed": labels["speed"]}
            views = {"/camera/front": front, "/camera/front_aug": augmented}
            writer.add(SyntheticFrame(k, log_time_ns(start, labels["time"]), views, record), labels)
        writer.close(
            {
                "status": "Completed",
                "route_completion": "100",
                "infraction_penalty": "1",
                "driving_score": "100",
                "driving_score_b2d": "100",
                "frames": str(frames),
                "infractions": "[]",
            }
        )
    return len(numbers) * frames


def synthesise(data: Path, shards: int, frames: int) -> float:
    """Write the dataset on every core; seconds taken."""
    started = time.perf_counter()
    per_task = 50
    tasks = [(data, range(s, min(s + per_task, shards)), frames) for s in range(0, shards, per_task)]
    with ProcessPoolExecutor(cores()) as pool:
        written = sum(pool.map(write_shards, tasks))
    assert written == shards * frames
    return time.perf_counter() - started


@dataclass
class Watch:
    """The loader workers' open descriptors and resident memory (MB: all of it, and the anonymous
    part, the heap, without the mapped pages of the sample table and the shards), after every batch."""

    fds: dict[int, list[int]] = field(default_factory=dict)
    rss: dict[str, dict[int, list[float]]] = field(default_factory=lambda: {"VmRSS": {}, "RssAnon": {}})

    def sample(self) -> None:
        for pid in children():
            try:
                fds = len(os.listdir(f"/proc/{pid}/fd"))
                status = dict(
                    line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines()
                )
            except FileNotFoundError:  # gone between the listing and the read
                continue
            self.fds.setdefault(pid, []).append(fds)
            for key, series in self.rss.items():
                series.setdefault(pid, []).append(int(status[key].split()[0]) / 1024)

    def halves(self, key: str = "VmRSS") -> tuple[float, float]:
        """The workers' peak memory over the first and the second half of the batches."""
        first = max(max(r[: len(r) // 2]) for r in self.rss[key].values())
        second = max(max(r[len(r) // 2 :]) for r in self.rss[key].values())
        return first, second


def children() -> list[int]:
    """This process's forked children: the loader workers (not multiprocessing's resource tracker,
    which runs another command line)."""
    me, out = str(os.getpid()), []
    command = Path("/proc/self/cmdline").read_bytes()
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
                same = Path(f"/proc/{entry}/cmdline").read_bytes() == command
            except OSError:
                continue
            if same and stat.rsplit(")", 1)[1].split()[1] == me:
                out.append(int(entry))
    return out


def run_slice(dataset: ShardDataset, sampler, batches: int, watch: Watch) -> float:
    """`batches` batches of the sampler's epoch through 2 workers; samples/s after the first."""
    loader = DataLoader(
        dataset,
        batch_size=BATCH,
        sampler=KeyedDraws(sampler),
        num_workers=2,
        collate_fn=collate,
        worker_init_fn=worker_init_fn,
        drop_last=True,
    )
    batch_iter = iter(loader)
    next(batch_iter)
    watch.sample()
    started, seen = time.perf_counter(), 0
    for _ in range(batches - 1):
        seen += len(next(batch_iter)["row"])
        watch.sample()
    rate = seen / (time.perf_counter() - started)
    del batch_iter
    return rate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--shards", type=int, default=10_000)
    ap.add_argument("--frames", type=int, default=300, help="frames per shard (10,000 x 300 = 3M)")
    ap.add_argument("--batches", type=int, default=400, help="batches of the epoch slice (at least 200)")
    ap.add_argument("--keep-data", type=Path, help="synthesise into (or reuse) this folder and keep it")
    ap.add_argument("--slice", type=Path, help=argparse.SUPPRESS)  # the loader's own process
    args = ap.parse_args()
    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    if args.slice is not None:
        epoch_slice(args.slice, args.batches)
        return
    print(machine())
    root = args.keep_data or Path(tempfile.mkdtemp(prefix="scale", dir="/tmp"))
    try:
        prepare(root, args)
        # The loader runs in a process of its own, as in `drivebuckets train`: what a worker holds
        # is the trainer's index, sampler and Dataset, not this process's synthesis and build.
        subprocess.run(
            [sys.executable, __file__, "--slice", str(root), "--batches", str(args.batches)], check=True
        )
    finally:
        if args.keep_data is None:
            shutil.rmtree(root, ignore_errors=True)


def prepare(root: Path, args: argparse.Namespace) -> None:
    """The shards, the index and the sample table under `root` (what is there already is kept)."""
    root.mkdir(parents=True, exist_ok=True)
    data, total = root / "data", args.shards * args.frames
    need, free = total * BYTES_PER_FRAME, shutil.disk_usage(root).free
    if not (data / "index.parquet").exists():
        if free < need * 1.1:
            disk = f"{free / 1e9:.1f} GB free, {need / 1e9:.1f} GB needed"
            print(f"bench/scale.py: {root}: {disk}", file=sys.stderr)
            sys.exit(2)
        seconds = synthesise(data, args.shards, args.frames)
        rate = f"{total / seconds:,.0f} frames/s"
        print(f"synthesised {args.shards:,} shards, {total:,} frames in {seconds:.0f} s ({rate})")
        started = time.perf_counter()
        table, _ = build_index(data, data / "index.parquet", BucketConfig())
        print(f"index: {table.num_rows:,} rows in {time.perf_counter() - started:.1f} s")
    started = time.perf_counter()
    samples = SampleTable.prepare(pq.read_table(data / "index.parquet"), data, root / "samples.npy", cores())
    print(
        f"sample table: {len(samples):,} rows in {time.perf_counter() - started:.1f} s on {cores()} processes"
    )
    shards_gb = sum(p.stat().st_size for p in data.rglob("*.mcap")) / 1e9
    table_gb = (root / "samples.npy").stat().st_size / 1e9
    print(f"on disk: shards {shards_gb:.2f} GB, sample table {table_gb:.2f} GB")


def epoch_slice(root: Path, batches: int) -> None:
    """The loader's process: the open-files limit lowered first, then the index, sample table,
    sampler and Dataset as the trainer makes them, and `batches` batches through 2 workers."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (FILES, hard))
    data = root / "data"
    table = read_index(data / "index.parquet")  # the trainer's columns of it
    samples = SampleTable.prepare(table, data, root / "samples.npy")  # the one there, reused
    cfg = TrainConfig(index=data / "index.parquet", out=root / "run")
    sampler = make_sampler(table, cfg, np.ones(table.num_rows, dtype=bool), Ranks())
    dataset = ShardDataset(table, data, DatasetConfig(), samples)
    watch = Watch()
    rate = run_slice(dataset, sampler, batches, watch)
    fds = max(max(f) for f in watch.fds.values())
    first, second = watch.halves()
    heap = watch.halves("RssAnon")
    print(
        f"epoch slice: {batches} batches of {BATCH} from an epoch of {sampler.epoch_size:,} draws, "
        f"2 workers, open files limit {FILES}, at most {dataset.config.open_shards} shards open per worker"
    )
    print(f"  peak open files per worker {fds} (limit {FILES}); {'below' if fds < FILES else 'NOT below'} it")
    print(
        f"  peak resident MB per worker: first half {first:.0f}, second half {second:.0f} "
        f"({second / first:.3f}: {'flat' if second <= 1.1 * first else 'GROWING'}); of which anonymous "
        f"(the heap, without mapped pages) {heap[0]:.0f} and {heap[1]:.0f} ({heap[1] / heap[0]:.3f})"
    )
    figures = f"fds_peak {fds} rss_peak_mb {max(first, second):.0f} samples_per_s {rate:.0f}"
    print(f"scale: shards {len(samples.shards)} frames {table.num_rows} {figures}")


if __name__ == "__main__":
    main()
