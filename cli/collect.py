"""`drivebuckets datagen collect`: routes in, one MCAP shard per route out."""

from __future__ import annotations

import argparse
import json
import time
from collections import defaultdict
from pathlib import Path

from tqdm import tqdm

from cli.routes import load_routes, route_paths
from datagen.collect import CollectConfig, collect, collect_on_ray
from datagen.errors import InputError


def run(args: argparse.Namespace) -> int:
    if args.workers < 1:
        raise InputError("--workers must be at least 1")
    paths = route_paths(args.routes)
    load_routes(paths, args.world)
    data: Path = args.out
    data.mkdir(parents=True, exist_ok=True)
    cfg = CollectConfig(rear=args.rear, augmented=not args.no_augmented)
    start = time.perf_counter()
    with tqdm(total=len(paths), desc="collect", unit="route", leave=False) as bar:
        frames = 0

        def progress(row: dict) -> None:
            nonlocal frames
            frames += row.get("frames", 0)
            bar.set_postfix(frames=frames)
            bar.update()

        if args.ray:
            rows = collect_on_ray(paths, data, cfg, args.ray, progress=progress)
        else:
            rows = collect(paths, data, cfg, workers=args.workers, progress=progress)
    report = {
        "routes": rows,
        "per_scenario": per_scenario(rows),
        "throughput": throughput(rows, time.perf_counter() - start),
    }
    (data / "collect_report.json").write_text(json.dumps(report, indent=1))
    print(format_report(report))
    failed = [r for r in rows if r["status"] == "failed"]
    for row in failed:
        print(f"route {row['id']} failed:\n{row.get('error', '')}")
    print(f"\n{written_line(rows)} under {data}, and {data / 'collect_report.json'}")
    return 1 if failed else 0


def written_line(rows: list[dict]) -> str:
    """What this run did, told apart: a rerun that skipped complete shards did not write them."""
    collected = sum(r["status"] == "collected" for r in rows)
    skipped = sum(r["status"] == "skipped" for r in rows)
    line = f"Wrote {collected} shard{'s' * (collected != 1)}"
    return line + (f", kept {skipped} already complete" if skipped else "")


def per_scenario(rows: list[dict]) -> dict:
    groups: dict[str, list[dict]] = defaultdict(list)
    for row in rows:
        for t in row.get("scenarios") or ["(unknown)"]:
            groups[t].append(row)
    out = {}
    for name, group in sorted(groups.items()):
        done = [r for r in group if r["status"] != "failed"]
        out[name] = {
            "routes": len(group),
            "frames": sum(r["frames"] for r in done),
            "driving_score": sum(r["driving_score"] for r in done) / len(done) if done else 0.0,
            "failed": len(group) - len(done),
        }
    return out


def throughput(rows: list[dict], wall: float) -> dict:
    """How fast this run recorded: frames of the routes collected now (not those skipped) over the
    wall time, and over the routes' own seconds (one worker's rate: what sizes a collection)."""
    done = [r for r in rows if r["status"] == "collected"]
    frames = sum(r["frames"] for r in done)
    worker = sum(r["seconds"] for r in done)
    return {
        "frames": frames,
        "wall_seconds": wall,
        "frames_per_second": frames / wall if wall > 0 else 0.0,
        "worker_seconds": worker,
        "frames_per_worker_second": frames / worker if worker > 0 else 0.0,
    }


def format_report(report: dict) -> str:
    rows = report["per_scenario"]
    if not rows:
        return "  (no routes)"
    width = max(map(len, rows))
    lines = [f"  {'scenario':<{width}}  routes  frames  expert DS  failed"]
    for name, r in rows.items():
        cells = f"{r['routes']:6d}  {r['frames']:6d}  {r['driving_score']:9.1f}  {r['failed']:6d}"
        lines.append(f"  {name:<{width}}  {cells}")
    t = report["throughput"]
    if t["frames"]:
        lines.append(
            f"\n  recorded {t['frames']:,} frames in {t['wall_seconds']:.1f} s: {t['frames_per_second']:.1f}"
            f" frames/s, {t['frames_per_worker_second']:.1f} per worker (start-ups included)"
        )
    return "\n".join(lines)
