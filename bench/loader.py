"""Samples/s of the training reader (model.dataset.ShardDataset) through a DataLoader, beside bare JPEG
decoding of the same frames and beside the public CARLA layout of the same frames.

Collects its own dataset first: real routes driven by the expert and recorded by datagen.collect at
512x256 (front and augmented view), indexed by buckets.index. Then prints:
- ours: the Dataset (C1T1, camera "mixed") through a DataLoader, batch 32, random order, with 0, 1
  and 2 workers; steady state, after the first batch (worker start-up and shard opening are printed
  apart), the better of two epochs; target (issue 8) >= 1,000 samples/s per core, within 1.5x of bare decode;
- ours with the batch decoded on 2 threads of the main process (DatasetConfig.threads), no workers;
- bare decode: cv2.imdecode (to RGB) of the same front JPEGs held in memory, one core, best of three;
- the CARLA way: the same frames as one .jpg and one gzipped JSON of labels per frame on disk, read,
  decoded, gunzipped, parsed and turned into the same tensors, through the same DataLoader;
- with `--peer DIR` (another checkout, `git worktree add DIR REV`): the same DataLoader rates of
  this tree's Dataset and the peer's, each in a process of its own that imports its tree's packages,
  one epoch each in turn (ABBA rounds) over the same shards, and the median ratio this/peer per
  worker count.
"""

from __future__ import annotations

import argparse
import gzip
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, RandomSampler

from buckets.definitions import BucketConfig
from buckets.index import build_index
from datagen.collect import CollectConfig, collect
from datagen.routes.generate import GenerateConfig, generate_routes
from datagen.shards.reader import ShardReader
from model.dataset import DatasetConfig, ShardDataset, collate, decode_rgb, image_tensor, worker_init_fn

SCENARIOS = ("HardBrake", "StopSign", "PedestrianCrossing", "SignalizedJunctionStraight")
BATCH = 32
WORKERS = (0, 1, 2)
THREADS = 2  # DatasetConfig.threads: the batch decoded on this many threads of the main process


def collect_dataset(root: Path, per_scenario: int) -> Path:
    routes = generate_routes(GenerateConfig(SCENARIOS, per_scenario, split="train"), root / "maps")
    paths = []
    for route in routes:
        route.save(root / f"{route.id}.toml")
        paths.append(root / f"{route.id}.toml")
    data = root / "data"
    rows = collect(paths, data, CollectConfig(), workers=2)
    failed = [r["id"] for r in rows if r["status"] == "failed"]
    if failed:
        raise SystemExit(f"collect failed for {', '.join(failed)}")
    return data


def frames_in_memory(data: Path, index) -> list[tuple[bytes, dict]]:
    """The front JPEG and the labels of every index row, in row order."""
    out, shards, frames = [], index.column("shard").to_pylist(), index.column("frame").to_pylist()
    readers: dict[str, tuple[ShardReader, dict[int, dict]]] = {}
    for shard, frame in zip(shards, frames, strict=True):
        if shard not in readers:
            reader = ShardReader(data / shard)
            readers[shard] = (reader, {lab["frame"]: lab for lab in reader.labels()})
        reader, labels = readers[shard]
        lab = labels[frame]
        out.append((reader.image(reader.log_time(lab["time"])), lab))
    for reader, _ in readers.values():
        reader.close()
    return out


def loader_rate(dataset: Dataset, workers: int) -> tuple[float, float]:
    """(samples/s after the first batch, seconds to the first batch) over one random-order epoch, the
    better of two epochs (the machine is shared)."""
    return max(_epoch(dataset, workers) for _ in range(2))


def _epoch(dataset: Dataset, workers: int) -> tuple[float, float]:
    loader = DataLoader(
        dataset,
        batch_size=BATCH,
        sampler=RandomSampler(dataset, generator=torch.Generator().manual_seed(0)),
        num_workers=workers,
        collate_fn=collate,
        worker_init_fn=worker_init_fn if workers else None,
    )
    t0 = time.perf_counter()
    batches = iter(loader)
    next(batches)
    t1 = time.perf_counter()
    n = sum(len(batch["row"]) for batch in batches)
    return n / (time.perf_counter() - t1), t1 - t0


def bare_decode(jpegs: list[bytes]) -> float:
    """Samples/s of cv2.imdecode alone (to RGB, as the Dataset decodes), the best of three passes."""
    best = 0.0
    for _ in range(3):
        t = time.perf_counter()
        for jpeg in jpegs:
            cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR_RGB)
        best = max(best, len(jpegs) / (time.perf_counter() - t))
    return best


class CarlaFrames(Dataset):
    """The public CARLA layout (rgb/NNNN.jpg, measurements/NNNN.json.gz per frame) read into the same
    sample as ShardDataset's (front camera): read, decode, gunzip, parse, labels to tensors."""

    def __init__(self, root: Path, frames: list[tuple[bytes, dict]]) -> None:
        (root / "rgb").mkdir(parents=True)
        (root / "measurements").mkdir()
        for k, (jpeg, labels) in enumerate(frames):
            (root / "rgb" / f"{k:04d}.jpg").write_bytes(jpeg)
            with gzip.open(root / "measurements" / f"{k:04d}.json.gz", "wt") as f:
                json.dump(labels, f)
        self.root, self.n = root, len(frames)

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, k: int) -> dict[str, torch.Tensor]:
        image = decode_rgb((self.root / "rgb" / f"{k:04d}.jpg").read_bytes())
        with gzip.open(self.root / "measurements" / f"{k:04d}.json.gz", "rt") as f:
            labels = json.load(f)
        sample = {"image": image_tensor(image)}
        for name in ("target_points", "path", "waypoints"):
            sample[name] = torch.tensor(labels[name], dtype=torch.float32)
        sample["speed"] = torch.tensor(labels["speed"], dtype=torch.float32)
        sample["row"] = torch.tensor(k)
        return sample


def serve(data: Path) -> None:
    """Peer mode: this process's tree's Dataset over DATA; one epoch's rate for every worker count read."""
    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    dataset = ShardDataset(data / "index.parquet", data, DatasetConfig())
    print("ready", flush=True)
    for line in sys.stdin:
        print(_epoch(dataset, int(line))[0], flush=True)


def paired(data: Path, peer: Path, rounds: int) -> dict[int, tuple[float, float, float]]:
    """Per worker count: this tree's and the peer's median samples/s over `rounds` rounds of one
    epoch each in ABBA order, and the median of the rounds' ratios (what to read on a shared machine:
    each round's two trees ran side by side in time)."""
    trees = {"this tree": Path(__file__).resolve().parent.parent, "peer": peer.resolve()}
    servers = {
        name: subprocess.Popen(
            [sys.executable, __file__, "--serve", str(data)],
            cwd=root,
            env={**os.environ, "PYTHONPATH": str(root)},
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        for name, root in trees.items()
    }
    for server in servers.values():
        assert server.stdout.readline().strip() == "ready"

    def rate(name: str, workers: int) -> float:
        servers[name].stdin.write(f"{workers}\n")
        servers[name].stdin.flush()
        return float(servers[name].stdout.readline())

    out = {}
    for w in WORKERS:
        this, other, ratios = [], [], []
        for _ in range(rounds):
            a1, b1, b2, a2 = (rate(n, w) for n in ("this tree", "peer", "peer", "this tree"))
            this += [a1, a2]
            other += [b1, b2]
            ratios.append((a1 + a2) / (b1 + b2))
        out[w] = (statistics.median(this), statistics.median(other), statistics.median(ratios))
    for server in servers.values():
        server.stdin.close()
        server.wait()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--per-scenario", type=int, default=3, help="routes per scenario type (~130 frames each)")
    ap.add_argument("--peer", type=Path, help="another checkout: its Dataset beside this tree's")
    ap.add_argument("--rounds", type=int, default=5, help="--peer: ABBA rounds per worker count")
    ap.add_argument("--serve", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.serve:
        serve(args.serve)
        return
    if args.peer is not None and not (args.peer / "model" / "dataset.py").is_file():
        ap.error(f"{args.peer}: not a drivebuckets checkout (no model/dataset.py)")
    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        data = collect_dataset(root, args.per_scenario)
        index, _ = build_index(data, data / "index.parquet", BucketConfig())
        frames = frames_in_memory(data, index)
        dataset = ShardDataset(index, data, DatasetConfig())
        carla = CarlaFrames(root / "carla", frames)
        ours = {w: loader_rate(dataset, w) for w in WORKERS}
        threaded = loader_rate(ShardDataset(index, data, DatasetConfig(threads=THREADS)), 0)
        theirs = {w: loader_rate(carla, w)[0] for w in WORKERS}
        bare = bare_decode([jpeg for jpeg, _ in frames])
        pair = paired(data, args.peer, args.rounds) if args.peer is not None else None
    n_shards = len(set(index.column("shard").to_pylist()))
    print(
        f"dataset: {len(frames):,} frames of {n_shards} real routes collected at 512x256 (front + augmented)"
    )
    print("(2 cores shared with other work: the figures move with its load)")
    print(f"bare cv2.imdecode, JPEGs in memory, 1 core: {bare:7,.0f} samples/s")
    print(
        f"DataLoader, batch {BATCH}, random order: samples/s, per core, decode time x, CARLA way, ours/CARLA"
    )
    for w in WORKERS:
        rate, start = ours[w]
        per_core = rate / max(1, w)
        print(
            f"  {w} workers: {rate:6,.0f} {per_core:6,.0f} {bare / per_core:5.2f}x"
            f" {theirs[w]:6,.0f} {rate / theirs[w]:5.2f}   (first batch after {start:.2f} s)"
        )
    rate, start = threaded
    per_core = rate / THREADS
    print(
        f"  0 workers, {THREADS} decoding threads: {rate:6,.0f} {per_core:6,.0f} {bare / per_core:5.2f}x"
        f"   (first batch after {start:.2f} s)"
    )
    print("targets: >= 1,000 samples/s per core; decode time x <= 1.5 (bare decode / samples per core)")
    if pair is not None:
        print(
            f"this tree against {args.peer}, each in its own process, {args.rounds} ABBA rounds of an epoch:"
        )
        for w, (this, peer, ratio) in pair.items():
            rates = f"this {this:6,.0f}  peer {peer:6,.0f} samples/s (medians)"
            print(f"  {w} workers: {rates}; this/peer {ratio:5.2f}")


if __name__ == "__main__":
    main()
