"""The Parquet index of a dataset: one row per recorded frame, the features the bucket rules use,
one boolean column per bucket, and `usable`.

Built from the labels alone (each shard's feature attachment, or its label messages; no image is
decoded). Acceleration is the ego's speed through a Rauch-Tung-Striebel smoother (constant-
acceleration model at the true frame intervals, all routes at once), so a one-frame jolt does not
make a braking frame. `usable` is the route filter
(the expert's route scored DS 100, or RC > 94 with only minor infractions) and the glitch filter (a
leading vehicle within 10 m that vanishes from one frame to the next while the ego stands). A
route's first frames stay usable: every route starts at rest, and those starts are what teaches a
model to pull away (without them a model shown speed 0 learns to stay). A rebuild reads only
shards that are new or changed since the last one; re-bucketing with other thresholds or weights
works from the index alone.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from buckets.definitions import TAG_INPUTS, BucketConfig, tag
from datagen.errors import InputError
from datagen.routes.file import route_facts
from datagen.scoring import MINOR
from datagen.shards.clock import shard_start_ns
from datagen.shards.labels import FRAME_FEATURES, decode_features
from datagen.shards.reader import ShardReader, index_records
from expert.timebase import RECORD_HZ

GLITCH_DISTANCE = 10.0
# Every feature the index keeps: what the bucket rules read, and the command.
FEATURES = (*TAG_INPUTS, "command")
# The index's columns that come from a shard's feature attachment as they are (its time becomes
# log_time_ns; leading_id is read by the glitch filter only).
_ATTACHED = tuple(f for f in FRAME_FEATURES if f not in ("time", "leading_id"))


@dataclass
class BuildReport:
    indexed: list[str] = field(default_factory=list)
    reused: int = 0
    skipped: dict[str, str] = field(default_factory=dict)  # shard -> why


ACCEL_NOISE = 4.0  # variance of the white-noise acceleration (m/s²)² in the smoother's model
SPEED_NOISE = 0.05  # m/s, the speed observation's standard deviation


def smoothed_accel(series: list[tuple[np.ndarray, np.ndarray]]) -> list[np.ndarray]:
    """Acceleration from speed for many routes at once: a Kalman filter and Rauch-Tung-Striebel
    smoother over [v, a] (constant-acceleration model at each route's true frame intervals).

    The same equations as filterpy's KalmanFilter.batch_filter + rts_smoother with
    Q_discrete_white_noise (tests/test_index.py checks them against filterpy), run for all routes in
    one pass of numpy operations per frame index instead of one Python loop per route. Arrays are
    frame-first, so each frame's slice over all routes is contiguous (1.45x faster than route-first,
    the same bits).
    """
    if not series:
        return []
    lengths = np.array([len(v) for _, v in series])
    n, m = len(series), int(lengths.max()) if len(series) else 0
    dt = np.full((m, n), 1.0 / RECORD_HZ)  # one-frame routes and the padding
    z = np.zeros((m, n))
    for j, (t, v) in enumerate(series):
        z[: len(v), j] = v
        if len(t) > 1:
            dt[: len(t), j] = np.diff(t, prepend=t[0] - (t[1] - t[0]))
    F = np.zeros((m, n, 2, 2))
    F[..., 0, 0] = F[..., 1, 1] = 1.0
    F[..., 0, 1] = dt
    Q = ACCEL_NOISE * np.stack([np.stack([dt**4 / 4, dt**3 / 2], -1), np.stack([dt**3 / 2, dt**2], -1)], -2)
    x = np.stack([z[0], np.zeros(n)], axis=1)
    P = np.broadcast_to(np.diag([1.0, 25.0]), (n, 2, 2)).copy()
    xs, ps = np.zeros((m, n, 2)), np.zeros((m, n, 2, 2))
    for k in range(m):
        x = np.einsum("nij,nj->ni", F[k], x)
        P = F[k] @ P @ F[k].transpose(0, 2, 1) + Q[k]
        gain = P[:, :, 0] / (P[:, 0, 0] + SPEED_NOISE**2)[:, None]
        x = x + gain * (z[k] - x[:, 0])[:, None]
        P = P - gain[:, :, None] * P[:, None, 0, :]
        xs[k], ps[k] = x, P
    for k in range(m - 2, -1, -1):
        live = k + 1 < lengths  # routes still inside their own frames
        f, q = F[k + 1], Q[k + 1]
        prior = f @ ps[k] @ f.transpose(0, 2, 1) + q
        det = prior[:, 0, 0] * prior[:, 1, 1] - prior[:, 0, 1] * prior[:, 1, 0]
        inv = (
            np.stack(
                [
                    np.stack([prior[:, 1, 1], -prior[:, 0, 1]], -1),
                    np.stack([-prior[:, 1, 0], prior[:, 0, 0]], -1),
                ],
                -2,
            )
            / det[:, None, None]
        )
        gain = ps[k] @ f.transpose(0, 2, 1) @ inv
        dx = xs[k + 1] - np.einsum("nij,nj->ni", f, xs[k])
        new_x = xs[k] + np.einsum("nij,nj->ni", gain, dx)
        new_p = ps[k] + gain @ (ps[k + 1] - prior) @ gain.transpose(0, 2, 1)
        xs[k, live], ps[k, live] = new_x[live], new_p[live]
    return [xs[: lengths[j], j, 1] for j in range(n)]


def route_usable(result: dict[str, str]) -> bool:
    """The route filter: DS 100, or RC > 94 whose only infractions are minor ones."""
    if float(result["driving_score_b2d"]) >= 99.999:
        return True
    infractions = json.loads(result.get("infractions", "[]"))
    return float(result["route_completion"]) > 94.0 and all(i["type"] in MINOR for i in infractions)


@dataclass
class ShardPart:
    """What the index needs of one newly read shard: its features, one row per frame, and the
    facts that hold for all its frames."""

    shard: str  # relative path
    feats: pa.Table
    route_id: str
    scenario: str
    weather: str
    route_usable: bool
    start_ns: int  # the log time of the route's start (0 in a shard of schema 2)


def read_shard(path: Path, rel: str) -> ShardPart:
    """One shard's features and route facts (raises InputError for a truncated or foreign file).

    The metadata and feature attachment come straight from the offsets in the summary
    (index_records, ~0.04 ms); ShardReader, which parses the whole summary (~0.25 ms), reads only
    what that fast path turns down: a shard without the attachment, or a broken one, which it then
    reports as it always has."""
    fast = index_records(path)
    if fast is not None:
        metadata, data = fast
        feats = decode_features(data)
    else:
        with ShardReader(path) as reader:
            feats = reader.feature_table()
            metadata = reader.metadata
    if feats.num_rows == 0:
        raise InputError(f"{path}: no frames")
    route_id, scenario, weather = route_facts(metadata["route"], path)
    usable = route_usable(metadata["result"])
    return ShardPart(rel, feats, route_id, scenario, weather, usable, shard_start_ns(metadata["dataset"]))


def index_rows(parts: list[ShardPart]) -> pa.Table:
    """The index rows of newly read shards, in their order, without the bucket columns.

    Built column by column over all shards at once: per-shard Arrow columns and per-shard
    string-to-numpy conversions cost more than reading a shard does, and one chunk per column
    (not one per shard) makes re-bucketing and the Parquet write ~0.2 s per 1M rows faster."""
    counts = np.array([p.feats.num_rows for p in parts])
    ends = np.cumsum(counts)
    feats = pa.concat_tables([p.feats.select(_ATTACHED) for p in parts]).combine_chunks()
    times = [p.feats.column("time").to_numpy() for p in parts]
    speeds = [p.feats.column("speed").to_numpy() for p in parts]
    time = np.concatenate(times)
    usable = np.repeat([p.route_usable for p in parts], counts)
    usable &= ~_glitches(feats, parts, ends)
    shard_of_row = pa.array(np.repeat(np.arange(len(parts)), counts))
    columns = {
        "shard": pa.array([p.shard for p in parts]).take(shard_of_row),
        "log_time_ns": pa.array(
            np.round(time * 1e9).astype(np.int64) + np.repeat([p.start_ns for p in parts], counts)
        ),
        "route_id": pa.array([p.route_id for p in parts]).take(shard_of_row),
        "scenario": pa.array([p.scenario for p in parts]).take(shard_of_row),
        "weather": pa.array([p.weather for p in parts]).take(shard_of_row),
        "accel": pa.array(np.concatenate(smoothed_accel(list(zip(times, speeds, strict=True))))),
        "usable": pa.array(usable),
        **{name: feats.column(name) for name in _ATTACHED},
    }
    return pa.table(columns).select(_columns())


def _glitches(feats: pa.Table, parts: list[ShardPart], ends: np.ndarray) -> np.ndarray:
    """Frames next to a leading vehicle within 10 m that is gone in the next frame while the ego
    stands: the car vanished (a simulator glitch), not drove away. `feats` holds the shards' rows
    one after the other, shard k's ending before row ends[k]; a vanishing and its marked frames stay
    within one shard."""
    kind = feats.column("leading_type")
    vehicle = pc.fill_null(pc.equal(kind, "vehicle"), False).to_numpy()
    gone = pc.fill_null(pc.equal(kind, "none"), False).to_numpy()
    dist = feats.column("leading_distance").to_numpy()
    speeds = feats.column("speed").to_numpy()
    vanished = vehicle[:-1] & (dist[:-1] < GLITCH_DISTANCE) & (speeds[:-1] < 0.5) & gone[1:]
    vanished[ends[:-1] - 1] = False  # a shard's last frame and the next shard's first
    bad = np.zeros(feats.num_rows, dtype=bool)
    for i in np.flatnonzero(vanished):  # rare: compare the ids of these few frames only
        k = int(np.searchsorted(ends, i, side="right"))
        start = ends[k] - parts[k].feats.num_rows
        ids = parts[k].feats.column("leading_id")
        if ids[i - start].as_py() != ids[i - start + 1].as_py():
            bad[max(start, i - 2) : min(ends[k], i + 3)] = True
    return bad


def build_index(
    data: Path, out: Path, cfg: BucketConfig, strict: bool = False
) -> tuple[pa.Table, BuildReport]:
    """Index every shard under `data`, reusing the rows of shards unchanged since `out` was built."""
    report = BuildReport()
    old = _previous_index(out)
    if old is not None and not set(_columns()) <= set(old.column_names):
        old = None  # an index of an older version: its rows lack features; every shard is read again
    root = _relative_root(data, out)
    if old is not None and data_root(old, out).resolve() != data.resolve():
        old = None  # the same index file over another DATA: its shard paths mean other files
    known: dict[str, str] = {}
    if old is not None and old.schema.metadata and b"shards" in old.schema.metadata:
        known = json.loads(old.schema.metadata[b"shards"])
    parts, stamps = [], {}
    for path in sorted(data.rglob("*.mcap")):
        rel = str(path.relative_to(data))
        stat = path.stat()
        stamp = f"{stat.st_size}:{stat.st_mtime_ns}"
        if known.get(rel) == stamp and old is not None:
            stamps[rel] = stamp
            report.reused += 1
            continue
        try:
            parts.append(read_shard(path, rel))
        except InputError as exc:
            if strict:
                raise
            report.skipped[rel] = str(exc)
            continue
        stamps[rel] = stamp
        report.indexed.append(rel)
    tables = []
    if old is not None:
        keep = np.isin(
            old.column("shard").to_numpy(zero_copy_only=False), [s for s in stamps if s not in report.indexed]
        )
        tables.append(old.filter(pa.array(keep)).select(_columns()))
    if parts:
        tables.append(index_rows(parts))
    if not tables and report.skipped:
        why = next(iter(report.skipped.values()))
        raise InputError(f"{data}: no readable shard to index ({len(report.skipped)} skipped; {why})")
    if not tables:
        raise InputError(f"{data}: no shards (*.mcap) to index")
    features = pa.concat_tables(tables)
    table = rebucket(features, cfg)
    table = table.replace_schema_metadata(
        {"shards": json.dumps(stamps), "bucket_config": json.dumps(cfg_dict(cfg)), "data_root": root}
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, out)
    return table, report


def _relative_root(data: Path, out: Path) -> str:
    """DATA as the index records it: relative to the index's folder, so the pair can be moved or
    copied together; absolute where no relative path exists (another drive)."""
    try:
        return os.path.relpath(data.resolve(), out.parent.resolve())
    except ValueError:
        return str(data.resolve())


def data_root(table: pa.Table, index: Path) -> Path:
    """The folder the index's shard paths are relative to. An index from before the root was
    recorded lies in its DATA folder (the only place it could be written then)."""
    stored = (table.schema.metadata or {}).get(b"data_root")
    return index.parent / stored.decode() if stored is not None else index.parent


def changed_shards(table: pa.Table, data: Path) -> str | None:
    """The first problem with the shards an index lists: one missing, or one whose size differs from
    the size indexed (a copy that was cut short, a file overwritten). Checked before training, so it
    is not found at the first validation step; mtimes are not compared, since copying a dataset to
    another machine changes them and nothing else."""
    stored = (table.schema.metadata or {}).get(b"shards")
    stamps = json.loads(stored) if stored else dict.fromkeys(pc.unique(table.column("shard")).to_pylist(), "")
    for rel, stamp in stamps.items():
        path = data / rel
        if not path.is_file():
            return f"{path}: no such shard"
        size = stamp.partition(":")[0]
        if size and path.stat().st_size != int(size):
            return f"{path}: {path.stat().st_size} bytes, {size} when indexed"
    return None


def _previous_index(out: Path) -> pa.Table | None:
    """The index already at `out`, whose unchanged shards' rows a rebuild reuses; a file there that
    is not Parquet is someone's data, not ours to overwrite."""
    if not out.exists():
        return None
    try:
        return pq.read_table(out)
    except (pa.ArrowException, OSError):
        raise InputError(
            f"{out}: exists and is not a Parquet index (move it away, or name another --out)"
        ) from None


def _columns() -> list[str]:
    """The index's columns before the bucket columns, in their order."""
    return ["shard", "frame", "log_time_ns", "route_id", "scenario", "weather", *FEATURES]


def rebucket(table: pa.Table, cfg: BucketConfig) -> pa.Table:
    """The same rows with the bucket columns recomputed from the features (no shard is read)."""
    features = {}
    for name in TAG_INPUTS:
        column = table.column(name)
        if pa.types.is_string(column.type) or pa.types.is_large_string(column.type):
            # Few distinct strings: decode once, then index a fixed-width array (fast comparisons).
            encoded = column.combine_chunks().dictionary_encode()
            words = np.array(encoded.dictionary.to_pylist(), dtype=str)
            features[name] = words[encoded.indices.to_numpy()] if len(words) else np.array([], dtype=str)
        else:
            features[name] = column.to_numpy()
    buckets = tag(features, cfg)
    base = table.select([c for c in table.column_names if c not in cfg.names])
    return pa.Table.from_arrays(
        [*base.columns, *(pa.array(b) for b in buckets.values())], names=[*base.column_names, *buckets]
    )


def cfg_dict(cfg: BucketConfig) -> dict:
    return {
        "thresholds": asdict(cfg.thresholds),
        "weights": cfg.weights,
        "epoch_fraction": cfg.epoch_fraction,
    }
