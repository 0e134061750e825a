"""Index build speed, re-bucketing speed, and the public CARLA way of tagging, side by side.

Writes its own dataset of label-only shards (realistic label records, no images), then prints:
- build: frames/s of `buckets.index.build_index` (read labels, smooth, filter, tag, write Parquet),
  target >= 300,000 per core;
- re-bucketing: seconds to recompute all bucket columns of a 3M-row index from the features alone,
  target <= 1 s;
- peer: the public CARLA code's layout (one gzipped JSON file per frame, scanned and tagged), as a
  ratio to ours.
"""

from __future__ import annotations

import argparse
import gzip
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa

from buckets.definitions import BucketConfig, tag
from buckets.index import build_index, rebucket
from datagen.maps.spec import MapSpec
from datagen.routes.file import RouteFile
from datagen.shards.labels import SCHEMA_VERSION, encode_labels, features
from datagen.shards.writer import ShardWriter

FRAMES_PER_SHARD = 250


def label(k: int, rng: np.random.Generator) -> dict:
    return {
        "schema_version": SCHEMA_VERSION,
        "frame": k,
        "time": round(0.2 * k, 4),
        "waypoints": np.round(rng.normal(size=(10, 2)), 3).tolist(),
        "path": np.round(rng.normal(size=(20, 2)), 3).tolist(),
        "path_original": np.round(rng.normal(size=(20, 2)), 3).tolist(),
        "changed_route": bool(rng.random() < 0.05),
        "target_points": [[30.0, 1.0], [120.0, -3.0]],
        "command": "follow_lane",
        "next_command": "left",
        "speed": float(abs(rng.normal(6, 3))),
        "target_speed": 8.0,
        "speed_limit": 13.9,
        "accel": 0.0,
        "steer": 0.0,
        "throttle": 0.3,
        "brake": 0.0,
        "leading": {
            "type": ["none", "vehicle", "walker", "red_light"][k % 4],
            "id": "bg.1",
            "distance": 12.0,
            "relative_yaw": float(rng.uniform(-3.1, 3.1)),
            "speed": 3.0,
        },
        "hazards": {"walker": False},
        "commentary": "Follow the route. Maintain your current speed.",
        "route_s": k * 1.0,
    }


def write_dataset(root: Path, frames: int) -> None:
    rng = np.random.default_rng(0)
    route = RouteFile(
        id="bench",
        split="train",
        seed=1,
        weather="clear",
        map=MapSpec(),
        roads=("a",),
        start_lane="a_1",
        start_s=0.0,
        end_s=100.0,
    )
    result = {
        "status": "Completed",
        "route_completion": "100",
        "driving_score": "100",
        "driving_score_b2d": "100",
        "infraction_penalty": "1",
        "frames": str(FRAMES_PER_SHARD),
        "infractions": "[]",
    }
    for s in range(frames // FRAMES_PER_SHARD):
        writer = ShardWriter(
            root / "bench" / f"s{s:05d}.mcap",
            {"toml": route.to_toml(), "id": f"s{s}", "scenario": "HardBrake", "weather": "clear"},
            {},
            image_topics=(),
        )
        channel = writer.channels["/expert/labels"]
        for k in range(FRAMES_PER_SHARD):
            t = int(0.2e9 * k)
            lab = label(k, rng)
            data = json.dumps(encode_labels(lab)).encode()
            writer.mcap.add_message(channel, log_time=t, publish_time=t, data=data)
            writer.features.append(features(lab))  # what ShardWriter.add collects for the attachment
        writer.frames = FRAMES_PER_SHARD
        writer.close(result)


def carla_style(root: Path, frames: int) -> float:
    """One gzipped JSON per frame, as the public CARLA datasets store measurements; seconds to tag."""
    rng = np.random.default_rng(1)
    folder = root / "carla"
    folder.mkdir()
    for k in range(frames):
        with gzip.open(folder / f"{k:07d}.json.gz", "wt") as f:
            json.dump(label(k, rng), f)
    t = time.perf_counter()
    feats = {
        c: []
        for c in (
            "speed",
            "target_speed",
            "lateral",
            "travel",
            "leading_type",
            "leading_distance",
            "leading_yaw",
        )
    }
    for path in sorted(folder.iterdir()):
        with gzip.open(path, "rt") as f:
            lab = json.load(f)
        feats["speed"].append(lab["speed"])
        feats["target_speed"].append(lab["target_speed"])
        feats["lateral"].append(abs(lab["waypoints"][-1][1]))
        feats["travel"].append(float(np.hypot(*lab["waypoints"][-1])))
        feats["leading_type"].append(lab["leading"]["type"])
        feats["leading_distance"].append(lab["leading"]["distance"])
        feats["leading_yaw"].append(lab["leading"]["relative_yaw"])
    n = len(feats["speed"])
    cols = {k: np.asarray(v) for k, v in feats.items()}
    cols.update(
        accel=np.gradient(cols["speed"]) / 0.2, changed_route=np.zeros(n, bool), usable=np.ones(n, bool)
    )
    tag(cols)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--peer-frames", type=int, default=50_000, help="frames for the one-file-per-frame peer")
    args = ap.parse_args()
    cfg = BucketConfig()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        write_dataset(root / "data", args.frames)
        t = time.perf_counter()
        table, _ = build_index(root / "data", root / "index.parquet", cfg)
        build = time.perf_counter() - t
        peer = carla_style(root, args.peer_frames)
    big = pa.concat_tables([table] * max(1, -(-3_000_000 // table.num_rows)))
    big = big.slice(0, 3_000_000)
    t = time.perf_counter()
    rebucket(big, cfg)
    rebucket_s = time.perf_counter() - t
    ours = table.num_rows / build
    theirs = args.peer_frames / peer
    print(f"dataset: {table.num_rows:,} frames in {table.num_rows // FRAMES_PER_SHARD} label-only shards")
    print(f"index build:               {ours:12,.0f} frames/s   target >= 300,000")
    print(f"re-bucketing {big.num_rows:,} rows: {rebucket_s:8.2f} s         target <= 1 s")
    print(f"peer, gzipped JSON per frame ({args.peer_frames:,} frames): {theirs:,.0f} frames/s")
    print(f"ratio ours / peer: {ours / theirs:.1f}")


if __name__ == "__main__":
    main()
