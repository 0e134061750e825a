"""The Parquet index of a dataset: one row per recorded frame, the features the bucket rules use,
one boolean column per bucket, and `usable`.

Built from the labels alone (the zstd chunks of each shard; no image is decoded). Acceleration is
the ego's speed through a Rauch-Tung-Striebel smoother (filterpy; constant-acceleration model at the
true frame interval), so a one-frame jolt does not make a braking frame. `usable` is the route filter
(the expert's route scored DS 100, or RC > 94 with only minor infractions), the glitch filter (a
leading vehicle within 10 m that vanishes from one frame to the next while the ego stands) and the
first second of every route. A rebuild reads only shards that are new or changed since the last one;
re-bucketing with other thresholds or weights works from the index alone.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter, rts_smoother

from buckets.definitions import BucketConfig, tag
from datagen.errors import InputError
from datagen.routes.file import RouteFile
from datagen.scoring import MINOR
from datagen.shards.reader import ShardReader
from datagen.toml_io import parse_toml

SKIP_FIRST_S = 1.0  # the first frames of a route: the ego starting up, not the data we want
GLITCH_DISTANCE = 10.0
FEATURES = (
    "speed",
    "target_speed",
    "accel",
    "lateral",
    "leading_type",
    "leading_distance",
    "leading_yaw",
    "changed_route",
    "command",
    "usable",
)


@dataclass
class BuildReport:
    indexed: list[str] = field(default_factory=list)
    reused: int = 0
    skipped: dict[str, str] = field(default_factory=dict)  # shard -> why


def smoothed_accel(times: np.ndarray, speeds: np.ndarray) -> np.ndarray:
    """Acceleration from speed with an RTS smoother over [v, a] at the true frame intervals."""
    n = len(speeds)
    if n < 3:
        return np.zeros(n)
    dts = np.diff(times, prepend=times[0] - (times[1] - times[0]))
    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.x = np.array([speeds[0], 0.0])
    kf.H = np.array([[1.0, 0.0]])
    kf.R *= 0.05**2
    kf.P = np.diag([1.0, 25.0])
    Fs = [np.array([[1.0, dt], [0.0, 1.0]]) for dt in dts]
    Qs = [Q_discrete_white_noise(dim=2, dt=max(dt, 1e-3), var=4.0) for dt in dts]
    xs, ps, _, _ = kf.batch_filter(speeds.reshape(-1, 1), Fs=Fs, Qs=Qs)
    smooth, _, _, _ = rts_smoother(xs, ps, Fs=Fs, Qs=Qs)
    return smooth[:, 1]


def route_usable(result: dict[str, str]) -> bool:
    """The route filter: DS 100, or RC > 94 whose only infractions are minor ones."""
    if float(result["driving_score_b2d"]) >= 99.999:
        return True
    infractions = json.loads(result.get("infractions", "[]"))
    return float(result["route_completion"]) > 94.0 and all(i["type"] in MINOR for i in infractions)


def shard_rows(path: Path, root: Path) -> dict[str, list]:
    """The index rows of one shard (raises InputError for a truncated or foreign file)."""
    with ShardReader(path) as reader:
        labels = reader.labels()
        route_meta, result = reader.metadata["route"], reader.metadata["result"]
    if not labels:
        raise InputError(f"{path}: no frames")
    route = RouteFile.from_dict(parse_toml(route_meta["toml"], str(path)), str(path))
    times = np.array([lab["time"] for lab in labels])
    speeds = np.array([lab["speed"] for lab in labels])
    leading = [lab["leading"] for lab in labels]
    usable = np.full(len(labels), route_usable(result))
    usable &= times - times[0] >= SKIP_FIRST_S
    usable &= ~_glitches(leading, speeds)
    n = len(labels)
    rel = str(path.relative_to(root))
    return {
        "shard": [rel] * n,
        "frame": [lab["frame"] for lab in labels],
        "log_time_ns": [int(round(t * 1e9)) for t in times],
        "route_id": [route.id] * n,
        "scenario": [route.scenario_types[0] if len(route.scenarios) == 1 else "multi"] * n,
        "weather": [route.weather] * n,
        "speed": speeds.tolist(),
        "target_speed": [lab["target_speed"] for lab in labels],
        "accel": smoothed_accel(times, speeds).tolist(),
        "lateral": [abs(lab["waypoints"][-1][1]) for lab in labels],
        "leading_type": [ld["type"] for ld in leading],
        "leading_distance": [ld["distance"] for ld in leading],
        "leading_yaw": [ld["relative_yaw"] for ld in leading],
        "changed_route": [lab["changed_route"] for lab in labels],
        "command": [lab["command"] for lab in labels],
        "usable": usable.tolist(),
    }


def _glitches(leading: list[dict], speeds: np.ndarray) -> np.ndarray:
    """Frames next to a leading vehicle within 10 m that is gone in the next frame while the ego
    stands: the car vanished (a simulator glitch), not drove away."""
    bad = np.zeros(len(leading), dtype=bool)
    for i in range(len(leading) - 1):
        a, b = leading[i], leading[i + 1]
        if (
            a["type"] == "vehicle"
            and a["distance"] < GLITCH_DISTANCE
            and speeds[i] < 0.5
            and b["id"] != a["id"]
        ):
            if b["type"] == "none":
                bad[max(0, i - 2) : i + 3] = True
    return bad


def build_index(
    data: Path, out: Path, cfg: BucketConfig, strict: bool = False
) -> tuple[pa.Table, BuildReport]:
    """Index every shard under `data`, reusing the rows of shards unchanged since `out` was built."""
    report = BuildReport()
    old = pq.read_table(out) if out.exists() else None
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
            parts.append(shard_rows(path, data))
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
        tables.append(old.filter(pa.array(keep)).select(_columns(cfg)))
    tables += [pa.table(p) for p in parts]
    if not tables:
        raise InputError(f"{data}: no shards (*.mcap) to index")
    features = pa.concat_tables(
        [t.select([c for c in t.column_names if c not in cfg.names]) for t in tables],
        promote_options="default",
    )
    table = rebucket(features, cfg)
    table = table.replace_schema_metadata(
        {"shards": json.dumps(stamps), "bucket_config": json.dumps(cfg_dict(cfg))}
    )
    tmp = out.with_name(out.name + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, out)
    return table, report


def _columns(cfg: BucketConfig) -> list[str]:
    return ["shard", "frame", "log_time_ns", "route_id", "scenario", "weather", *FEATURES, *cfg.names]


def rebucket(table: pa.Table, cfg: BucketConfig) -> pa.Table:
    """The same rows with the bucket columns recomputed from the features (no shard is read)."""
    features = {c: table.column(c).to_numpy(zero_copy_only=False) for c in FEATURES}
    buckets = tag(features, cfg)
    base = table.select([c for c in table.column_names if c not in cfg.names])
    for name, column in buckets.items():
        base = base.append_column(name, pa.array(column))
    return base


def cfg_dict(cfg: BucketConfig) -> dict:
    return {
        "thresholds": asdict(cfg.thresholds),
        "weights": cfg.weights,
        "epoch_fraction": cfg.epoch_fraction,
    }
