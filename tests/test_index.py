"""The Parquet index: built from labels only, incremental, robust to bad shards, re-bucketable."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest

from buckets.definitions import BucketConfig, tag
from buckets.index import FEATURES, route_usable, smoothed_accel
from cli.main import main
from datagen.collect import CollectConfig, collect_route
from datagen.shards.labels import decode_features
from datagen.shards.reader import ShardReader, index_records


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("index")
    routes = root / "routes"
    assert (
        main(["datagen", "routes", "--out", str(routes), "--scenarios", "HardBrake,StopSign,ParkedObstacle"])
        == 0
    )
    data = root / "data"
    cfg = CollectConfig(augmented=False)
    paths = sorted(routes.glob("*.toml"))
    for path in paths[:2]:
        collect_route(path, data, data / "maps", cfg)
    return root, data, paths


@pytest.mark.e2e
def test_index_has_a_row_per_frame_with_features_and_buckets(dataset, capsys):
    _, data, _ = dataset
    assert main(["buckets", "build", str(data)]) == 0
    table = pq.read_table(data / "index.parquet")
    cfg = BucketConfig()
    assert set(FEATURES) | set(cfg.names) | {"shard", "frame", "log_time_ns", "route_id", "scenario"} <= set(
        table.column_names
    )
    shards = sorted(p.relative_to(data).as_posix() for p in data.rglob("*.mcap"))
    assert sorted(set(table.column("shard").to_pylist())) == shards
    features = {c: table.column(c).to_numpy(zero_copy_only=False) for c in FEATURES}
    for name, column in tag(features, cfg).items():
        assert np.array_equal(table.column(name).to_numpy(zero_copy_only=False), column)
    # The route filter: a clean route keeps (nearly) all, its start from rest included; a crash keeps nothing.
    usable = table.column("usable").to_numpy(zero_copy_only=False)
    shard_col = np.array(table.column("shard").to_pylist())
    for shard in shards:
        with ShardReader(data / shard) as reader:
            clean = reader.metadata["result"]["status"] == "Completed"
        share = usable[shard_col == shard].mean()
        assert share > 0.9 if clean else share == 0.0
        if clean:  # the start from rest is kept: it teaches a model to pull away
            assert usable[shard_col == shard][0]
    assert "stop_sign" in capsys.readouterr().out


@pytest.mark.e2e
def test_rebuild_reads_only_new_shards_and_skips_a_truncated_one(dataset, capsys):
    root, data, paths = dataset
    assert main(["buckets", "build", str(data)]) == 0
    report = json.loads((data / "index.report.json").read_text())
    assert report["indexed"] == [] and report["reused"] == 2
    rows = pq.read_table(data / "index.parquet").num_rows
    collect_route(paths[2], data, data / "maps", CollectConfig(augmented=False))
    broken = data / "broken" / "cut.mcap"
    broken.parent.mkdir()
    whole = next(data.rglob("*.mcap")).read_bytes()
    broken.write_bytes(whole[: len(whole) // 3])
    capsys.readouterr()
    assert main(["buckets", "build", str(data)]) == 0
    out = capsys.readouterr().out
    report = json.loads((data / "index.report.json").read_text())
    assert len(report["indexed"]) == 1 and report["reused"] == 2 and "broken/cut.mcap" in report["skipped"]
    assert "warning: skipped broken/cut.mcap" in out
    assert pq.read_table(data / "index.parquet").num_rows > rows
    assert main(["buckets", "build", str(data), "--strict"]) == 2
    broken.unlink()


@pytest.mark.e2e
def test_fast_shard_records_match_the_shard_reader_and_leave_broken_files_to_it(dataset, tmp_path):
    """The build's fast path (index_records) reads what ShardReader reads, and turns down any file
    that is not a whole shard, so that ShardReader goes on reporting those as before."""
    _, data, _ = dataset
    shards = sorted(data.rglob("*.mcap"))
    for path in shards:
        metadata, attachment = index_records(path)
        with ShardReader(path) as reader:
            assert metadata == reader.metadata
            assert decode_features(attachment).equals(reader.feature_table())
    whole = shards[0].read_bytes()
    flipped = bytearray(whole)
    flipped[-100] ^= 0xFF  # inside the summary: its CRC no longer matches
    broken = {"cut": whole[: len(whole) // 3], "short": whole[:-1], "flipped": flipped, "foreign": b"x" * 100}
    for name, content in broken.items():
        (tmp_path / f"{name}.mcap").write_bytes(content)
        assert index_records(tmp_path / f"{name}.mcap") is None, name
    assert index_records(tmp_path / "missing.mcap") is None


@pytest.mark.e2e
def test_rebucketing_needs_the_index_alone(dataset, tmp_path, capsys):
    _, data, _ = dataset
    assert main(["buckets", "build", str(data)]) == 0
    capsys.readouterr()
    assert main(["buckets", "stats", str(data)]) == 0  # the DATA folder stands for its index
    assert "start_from_stop" in capsys.readouterr().out
    index = tmp_path / "index.parquet"
    shutil.copy(data / "index.parquet", index)  # no shard beside it
    capsys.readouterr()
    assert main(["buckets", "stats", str(index), "--plot", str(tmp_path / "stats.png")]) == 0
    default = capsys.readouterr().out
    config = tmp_path / "b.toml"
    config.write_text("[thresholds]\nleading_distance = 5.0\nsteer_strong = 0.5\n")
    assert main(["buckets", "stats", str(index), "--config", str(config)]) == 0
    changed = capsys.readouterr().out

    def frames(text, bucket):
        return int(next(line.split()[1] for line in text.splitlines() if line.split()[:1] == [bucket]))

    assert frames(changed, "vehicle_leading") <= frames(default, "vehicle_leading")
    assert frames(changed, "steer_strong") > frames(default, "steer_strong")
    assert (tmp_path / "stats.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_smoothed_acceleration_uses_the_true_interval_and_ignores_a_jolt():
    t = np.arange(0, 6, 0.2)
    v = np.maximum(12.0 - 3.0 * t, 0.0)  # braking at 3 m/s² until standstill at 4 s
    jolt = np.full(len(t), 8.0)
    jolt[10] += 0.6
    a, b = smoothed_accel([(t, v), (t, jolt)])
    assert np.allclose(a[3:15], -3.0, atol=0.3)
    assert np.abs(b).max() < 1.0  # a raw difference would read +-3 m/s²


def test_batched_smoother_equals_filterpy_route_by_route():
    from filterpy.common import Q_discrete_white_noise
    from filterpy.kalman import KalmanFilter, rts_smoother

    from buckets.index import ACCEL_NOISE, SPEED_NOISE

    rng = np.random.default_rng(4)
    series = []
    for n, dt in ((40, 0.2), (17, 0.25), (60, 0.2)):  # different lengths and frame intervals
        t = np.cumsum(np.full(n, dt)) + rng.uniform(0, 0.01, n)
        series.append((t, np.abs(np.cumsum(rng.normal(0, 0.4, n))) + 3.0))
    ours = smoothed_accel(series)
    for (t, v), mine in zip(series, ours, strict=True):
        dts = np.diff(t, prepend=t[0] - (t[1] - t[0]))
        kf = KalmanFilter(dim_x=2, dim_z=1)
        kf.x, kf.H, kf.R, kf.P = (
            np.array([v[0], 0.0]),
            np.array([[1.0, 0.0]]),
            np.eye(1) * SPEED_NOISE**2,
            np.diag([1.0, 25.0]),
        )
        Fs = [np.array([[1.0, d], [0.0, 1.0]]) for d in dts]
        Qs = [Q_discrete_white_noise(dim=2, dt=d, var=ACCEL_NOISE) for d in dts]
        xs, ps, _, _ = kf.batch_filter(v.reshape(-1, 1), Fs=Fs, Qs=Qs)
        # batch_filter's Fs[k] leads into step k; rts_smoother's Fs[k] leads out of it: shift by one.
        smooth, _, _, _ = rts_smoother(xs, ps, Fs=[*Fs[1:], Fs[-1]], Qs=[*Qs[1:], Qs[-1]])
        assert np.allclose(mine, smooth[:, 1], atol=1e-8)


def test_route_filter():
    ok = {"driving_score_b2d": "100.0", "route_completion": "100.0", "infractions": "[]"}
    assert route_usable(ok)
    minor = {
        "driving_score_b2d": "90.0",
        "route_completion": "96.0",
        "infractions": json.dumps([{"type": "outside_route_lanes"}]),
    }
    assert route_usable(minor)
    crash = {
        "driving_score_b2d": "60.0",
        "route_completion": "100.0",
        "infractions": json.dumps([{"type": "collisions_vehicle"}]),
    }
    assert not route_usable(crash)
    short = {"driving_score_b2d": "90.0", "route_completion": "90.0", "infractions": "[]"}
    assert not route_usable(short)


def test_bad_index_and_folder_exit_2(tmp_path, capsys):
    assert main(["buckets", "build", str(tmp_path / "nowhere")]) == 2
    bad = tmp_path / "index.parquet"
    bad.write_text("not parquet")
    assert main(["buckets", "stats", str(bad)]) == 2
    assert str(bad) in capsys.readouterr().err
    unbuilt = tmp_path / "data"
    unbuilt.mkdir()
    assert main(["buckets", "stats", str(unbuilt)]) == 2
    assert f"{unbuilt / 'index.parquet'}: no such file" in capsys.readouterr().err
