"""DATA/dataset.json, the manifest of a data folder: what it holds and, while a collect runs, how far
that collect is.

What it holds: shards, frames and bytes, per scenario type and per weather, and the package and
label-schema versions and the cameras the shards were recorded with (each with its count of
shards, so a folder collected by two versions says so). How far: routes done (collected, kept
because already complete, failed) of the routes given, frames recorded so far, frames/s and the
time left at that rate. `datagen collect` writes it at its start and after every route,
`buckets build` beside the index it writes; both atomically, so `drivebuckets datagen status
DATA` in another shell always reads a whole file.

Each shard's facts come from its metadata records (index_records: two reads at the ends of the
file, ~0.04 ms), so writing the manifest of 15,000 shards reads no frame.
"""

from __future__ import annotations

import json
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from datagen import atomic
from datagen.errors import InputError
from datagen.shards.reader import ShardReader, index_records

MANIFEST = "dataset.json"
VERSION = 1


@dataclass(frozen=True)
class ShardFacts:
    """One shard as the manifest counts it."""

    scenario: str
    weather: str
    frames: int
    bytes: int
    package_version: str
    schema_version: str
    camera: str  # the CameraSpec as the shard's `dataset` record has it (JSON)
    fps: float
    rear: bool

    @classmethod
    def read(cls, path: Path) -> ShardFacts | None:
        """The facts of a whole shard, None for anything else (a partial or foreign file)."""
        fast = index_records(path)
        if fast is not None:
            metadata = fast[0]
        else:
            try:
                with ShardReader(path) as reader:
                    metadata = reader.metadata
            except InputError:
                return None
        from datagen.routes.file import route_facts  # here: `datagen status` reads no route file

        dataset, result = metadata["dataset"], metadata["result"]
        try:
            _, scenario, weather = route_facts(metadata["route"], path)
            fps = float(dataset["fps"])
        except (InputError, KeyError, ValueError):
            return None
        return cls(
            scenario=scenario,
            weather=weather,
            frames=int(result.get("frames", 0)),
            bytes=path.stat().st_size,
            package_version=dataset.get("package_version", "(unknown)"),
            schema_version=dataset.get("schema_version", "(unknown)"),
            camera=dataset.get("camera", "null"),
            fps=fps,
            rear=dataset.get("rear") == "True",
        )


@dataclass
class Collection:
    """A collect as it runs: what `datagen status` reports while it goes on."""

    routes: int  # given to this collect
    started: float = field(default_factory=time.time)
    collected: int = 0
    skipped: int = 0  # complete shards from an earlier run, kept
    failed: int = 0
    frames: int = 0  # recorded by this collect
    finished: bool = False

    def record(self, row: dict) -> None:
        """One route's row of datagen.collect."""
        if row["status"] == "collected":
            self.collected += 1
            self.frames += row["frames"]
        elif row["status"] == "skipped":
            self.skipped += 1
        else:
            self.failed += 1

    def to_dict(self, now: float) -> dict:
        elapsed = max(now - self.started, 1e-9)
        done = self.collected + self.skipped + self.failed
        driven = self.collected + self.failed  # skipped routes take no time
        left = None
        if not self.finished and driven:
            left = (self.routes - done) * elapsed / driven
        return {
            **asdict(self),
            "done": done,
            "elapsed_s": round(elapsed, 1),
            "frames_per_s": round(self.frames / elapsed, 2),
            "seconds_left": None if left is None else round(left, 1),
        }


@dataclass
class Manifest:
    data: Path
    shards: dict[str, ShardFacts] = field(default_factory=dict)  # by path relative to DATA
    unreadable: set[str] = field(default_factory=set)  # *.mcap files that are not whole shards

    @classmethod
    def scan(cls, data: Path) -> Manifest:
        """The manifest of every shard under `data`."""
        manifest = cls(data)
        for path in sorted(data.rglob("*.mcap")):
            manifest.add(path)
        return manifest

    def add(self, path: Path) -> None:
        """Count the shard at `path` (again, where it was redone)."""
        rel = str(path.relative_to(self.data))
        facts = ShardFacts.read(path)
        if facts is None:
            self.shards.pop(rel, None)
            self.unreadable.add(rel)
        else:
            self.shards[rel] = facts
            self.unreadable.discard(rel)

    def to_dict(self, written_by: str, collection: dict | None) -> dict:
        facts = list(self.shards.values())
        doc = {"manifest": VERSION, "written_by": written_by, "updated": time.time(), **_totals(facts)}
        doc["scenarios"] = _grouped(facts, lambda f: f.scenario)
        doc["weathers"] = _grouped(facts, lambda f: f.weather)
        doc["versions"] = _counted(
            facts, lambda f: {"package": f.package_version, "schema": f.schema_version}
        )
        doc["cameras"] = _counted(
            facts, lambda f: {"camera": json.loads(f.camera), "fps": f.fps, "rear": f.rear}
        )
        doc["unreadable"] = sorted(self.unreadable)
        if collection is not None:
            doc["collection"] = collection
        return doc

    def write(self, out: Path, written_by: str, collection: dict | None = None) -> None:
        """The manifest at `out`, atomically; `collection`: the progress of a collect, where one
        runs or ran."""
        atomic.write_text(out, json.dumps(self.to_dict(written_by, collection), indent=1) + "\n")


def _totals(facts: list[ShardFacts]) -> dict:
    frames, size = sum(f.frames for f in facts), sum(f.bytes for f in facts)
    return {"shards": len(facts), "frames": frames, "bytes": size}


def _grouped(facts: list[ShardFacts], key) -> dict[str, dict]:
    groups: dict[str, list[ShardFacts]] = defaultdict(list)
    for f in facts:
        groups[key(f)].append(f)
    return {name: _totals(group) for name, group in sorted(groups.items())}


def _counted(facts: list[ShardFacts], key) -> list[dict]:
    """The distinct values of `key` among the shards, each with its count of shards."""
    counts: dict[str, int] = defaultdict(int)
    for f in facts:
        counts[json.dumps(key(f), sort_keys=True)] += 1
    return [{**json.loads(k), "shards": n} for k, n in sorted(counts.items())]


class CollectionLog:
    """The manifest a collect keeps up to date in DATA: the folder scanned at the start, then each
    route's shard counted as its row comes in (`then`: the caller's own progress callback)."""

    def __init__(self, data: Path, routes: int, then: Callable[[dict], None] | None = None) -> None:
        data.mkdir(parents=True, exist_ok=True)
        self.path, self.then = data / MANIFEST, then
        self.manifest = Manifest.scan(data)
        self.collection = Collection(routes)
        self._write()

    def __call__(self, row: dict) -> None:
        self.collection.record(row)
        if row["status"] != "failed":
            self.manifest.add(Path(row["shard"]))
        self._write()
        if self.then is not None:
            self.then(row)

    def finish(self) -> None:
        self.collection.finished = True
        self._write()

    def _write(self) -> None:
        self.manifest.write(self.path, "datagen collect", self.collection.to_dict(time.time()))


def read_manifest(data: Path) -> dict:
    """DATA/dataset.json, checked: one line naming the file where it is missing or not ours."""
    path = data / MANIFEST
    if not data.is_dir():
        raise InputError(f"{data}: no such folder")
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: no manifest (datagen collect and buckets build write one)") from None
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable manifest ({exc})") from None
    if not isinstance(doc, dict) or doc.get("manifest") != VERSION:
        raise InputError(f"{path}: not a drivebuckets manifest of version {VERSION}")
    return doc
