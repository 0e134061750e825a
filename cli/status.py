"""`drivebuckets datagen status DATA`: the manifest of a data folder, one screen, from any shell
(while a collect writes it, too)."""

from __future__ import annotations

import argparse
import time

from datagen.manifest import read_manifest


def run(args: argparse.Namespace) -> int:
    print(format_status(read_manifest(args.data), str(args.data), time.time()))
    return 0


def format_status(doc: dict, data: str, now: float) -> str:
    age = _duration(max(0.0, now - doc["updated"]))
    lines = [
        f"{data}: {doc['shards']:,} shards, {doc['frames']:,} frames, {_size(doc['bytes'])} "
        f"(written by {doc['written_by']} {age} ago)"
    ]
    for title, groups in (("scenario", doc["scenarios"]), ("weather", doc["weathers"])):
        if groups:
            width = max(len(title), *map(len, groups))
            lines.append(f"  {title:<{width}}  {'shards':>7}  {'frames':>10}  {'size':>9}")
            for name, g in groups.items():
                lines.append(
                    f"  {name:<{width}}  {g['shards']:>7,}  {g['frames']:>10,}  {_size(g['bytes']):>9}"
                )
    for v in doc["versions"]:
        lines.append(
            f"  recorded by drivebuckets {v['package']}, label schema {v['schema']}: {v['shards']:,} shards"
        )
    for c in doc["cameras"]:
        lines.append(f"  camera {_camera(c)}: {c['shards']:,} shards")
    if doc["unreadable"]:
        lines.append(f"  {len(doc['unreadable'])} unreadable *.mcap files, first {doc['unreadable'][0]}")
    if "collection" in doc:
        lines.append(_collection(doc["collection"]))
    return "\n".join(lines)


def _collection(c: dict) -> str:
    state = "finished" if c["finished"] else "collecting"
    line = (
        f"collect ({state}): {c['done']:,} of {c['routes']:,} routes done ({c['collected']:,} collected, "
        f"{c['skipped']:,} kept, {c['failed']:,} failed); {c['frames']:,} frames in"
        f" {_duration(c['elapsed_s'])},"
        f" {c['frames_per_s']:.1f} frames/s"
    )
    if not c["finished"]:
        left = c["seconds_left"]
        line += "; time left unknown yet" if left is None else f"; about {_duration(left)} left"
    return line


def _camera(c: dict) -> str:
    spec = c["camera"] or {}
    view = f"{spec.get('width', '?')}x{spec.get('height', '?')}, {spec.get('fov', '?')} deg"
    mount = ", ".join(f"{spec.get(k, float('nan')):g}" for k in ("x", "y", "z"))
    rear = ", with the rear view" if c["rear"] else ""
    return f"{view} mounted at ({mount}) m, {c['fps']:g} fps{rear}"


def _size(n: int) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("KB", 1e3)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{n} B"


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    if seconds < 120:
        return f"{seconds} s"
    if seconds < 7200:
        return f"{seconds // 60} min"
    return f"{seconds // 3600} h {seconds % 3600 // 60:02d} min"
