"""`drivebuckets buckets build` and `buckets stats`."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import pyarrow.parquet as pq

from buckets.definitions import BucketConfig
from buckets.index import build_index, rebucket
from buckets.stats import bucket_stats, format_stats, plot_stats
from datagen import atomic
from datagen.errors import InputError
from datagen.manifest import MANIFEST, Manifest
from datagen.validate import output_file


def build(args: argparse.Namespace) -> int:
    data: Path = args.data
    if not data.is_dir():
        raise InputError(f"{data}: no such folder")
    cfg = BucketConfig.load(args.config)
    out = output_file(args.out or data / "index.parquet", "index.parquet")
    started = time.perf_counter()
    table, report = build_index(data, out, cfg, strict=args.strict)
    wall = time.perf_counter() - started
    usable = int(table.column("usable").to_numpy(zero_copy_only=False).sum())
    print(
        f"  indexed {len(report.indexed)} shards, reused {report.reused}, skipped {len(report.skipped)}: "
        f"{table.num_rows} frames, {usable} usable, in {wall:.1f} s"
    )
    for shard, why in report.skipped.items():
        print(f"  warning: skipped {shard}: {why}")
    print(format_stats(bucket_stats(table, cfg)))
    atomic.write_text(
        out.with_suffix(".report.json"),
        json.dumps({"indexed": report.indexed, "reused": report.reused, "skipped": report.skipped}, indent=1),
    )
    manifest = out.parent / MANIFEST  # DATA/dataset.json beside the default index; never outside --out
    Manifest.scan(data).write(manifest, "buckets build", _collection(manifest))
    print(f"\nWrote {out} and {manifest}")
    return 0


def _collection(manifest: Path) -> dict | None:
    """The progress of the last collect, from the manifest there (kept as it was)."""
    try:
        return json.loads(manifest.read_text()).get("collection")
    except (OSError, ValueError, AttributeError):
        return None


def stats(args: argparse.Namespace) -> int:
    index: Path = args.index
    if index.is_dir():  # the DATA folder `buckets build` wrote its index into
        index = index / "index.parquet"
    if not index.exists():
        raise InputError(f"{index}: no such file")
    try:
        table = pq.read_table(index)
    except Exception as exc:  # pyarrow raises several types for a file that is not Parquet
        raise InputError(f"{index}: not a Parquet index ({exc})") from None
    cfg = BucketConfig.load(args.config)
    if args.config:
        table = rebucket(table, cfg)  # other thresholds: from the index alone
    result = bucket_stats(table, cfg)
    print(format_stats(result))
    if args.plot:
        plot_stats(result, args.plot)
        print(f"\nWrote {args.plot}")
    return 0
