"""DATA/dataset.json and `drivebuckets datagen status`: what a data folder holds, per scenario type
and weather, with the versions and cameras, and how far a collect is; a missing or broken manifest
is one line and exit status 2."""

from __future__ import annotations

import json

import pytest

from buckets.definitions import BucketConfig
from buckets.index import build_index
from cli.main import main
from cli.status import format_status
from datagen.errors import InputError
from datagen.manifest import MANIFEST, Collection, CollectionLog, Manifest, read_manifest
from datagen.shards.labels import SCHEMA_VERSION, features
from datagen.shards.writer import ShardWriter

CAMERA = {"width": 512, "height": 256, "fov": 110.0, "x": -1.5, "y": 0.0, "z": 2.0}


def label(k: int) -> dict:
    return {
        "frame": k,
        "time": 0.2 * k,
        "waypoints": [[1.0 * i, 0.0] for i in range(1, 11)],
        "speed": 5.0,
        "target_speed": 8.0,
        "leading": {"type": "none", "id": "", "distance": 0.0, "relative_yaw": 0.0},
        "changed_route": False,
        "command": "follow_lane",
    }


def write_shard(data, scenario: str, weather: str, frames: int, version: str = "0.1.0") -> None:
    """A label-only shard as ShardWriter writes it (its feature attachment, its metadata records)."""
    writer = ShardWriter(
        data / scenario / f"{scenario}-{weather}-{frames}.mcap",
        {"id": f"{scenario}-{weather}-{frames}", "scenario": scenario, "weather": weather},
        {"package_version": version, "fps": "5.0", "camera": json.dumps(CAMERA), "rear": "False"},
        image_topics=(),
    )
    for k in range(frames):
        t = int(0.2e9 * k)
        writer.mcap.add_message(writer.channels["/expert/labels"], log_time=t, publish_time=t, data=b"{}")
        writer.features.append(features(label(k)))
    writer.frames = frames
    writer.close({"frames": str(frames), "driving_score_b2d": "100", "route_completion": "100"})


@pytest.fixture
def data(tmp_path):
    root = tmp_path / "data"
    write_shard(root, "HardBrake", "clear", 30)
    write_shard(root, "HardBrake", "night", 20)
    write_shard(root, "StopSign", "clear", 10, version="0.2.0")
    (root / "StopSign" / "cut.mcap").write_bytes(b"\x89MCAP0\r\n")  # a shard cut short
    return root


def test_the_manifest_counts_shards_frames_and_bytes_per_scenario_weather_version_and_camera(data):
    doc = Manifest.scan(data).to_dict("buckets build", None)
    sizes = {p.name: p.stat().st_size for p in data.rglob("*.mcap")}
    assert (doc["shards"], doc["frames"]) == (3, 60)
    assert doc["bytes"] == sum(sizes.values()) - sizes["cut.mcap"]
    assert {k: v["frames"] for k, v in doc["scenarios"].items()} == {"HardBrake": 50, "StopSign": 10}
    assert {k: v["shards"] for k, v in doc["weathers"].items()} == {"clear": 2, "night": 1}
    assert doc["versions"] == [
        {"package": "0.1.0", "schema": str(SCHEMA_VERSION), "shards": 2},
        {"package": "0.2.0", "schema": str(SCHEMA_VERSION), "shards": 1},
    ]
    assert doc["cameras"] == [{"camera": CAMERA, "fps": 5.0, "rear": False, "shards": 3}]
    assert doc["unreadable"] == ["StopSign/cut.mcap"] and "collection" not in doc


def test_a_collect_writes_its_progress_after_every_route_and_status_prints_it(data, capsys):
    log = CollectionLog(data, routes=4)
    log.collection.started -= 100.0  # the collect began 100 s ago
    write_shard(data, "Accident", "rain", 40)
    log({"status": "collected", "frames": 40, "shard": str(data / "Accident" / "Accident-rain-40.mcap")})
    log({"status": "failed", "error": "worker crashed"})
    doc = read_manifest(data)
    c = doc["collection"]
    assert (doc["shards"], c["done"], c["collected"], c["failed"], c["frames"]) == (4, 2, 1, 1, 40)
    assert c["frames_per_s"] == pytest.approx(0.4, rel=0.01)
    assert c["seconds_left"] == pytest.approx(100.0, rel=0.01)  # 2 routes left at 50 s a route
    assert main(["datagen", "status", str(data)]) == 0
    out = capsys.readouterr().out
    assert "4 shards, 100 frames" in out and "collect (collecting): 2 of 4 routes done" in out
    assert "about 100 s left" in out and "Accident" in out and "0.2.0" in out
    log.finish()
    assert read_manifest(data)["collection"]["finished"]
    assert "collect (finished)" in format_status(read_manifest(data), "DATA", doc["updated"])


def test_buckets_build_writes_the_manifest_beside_the_index_and_keeps_the_collects_progress(data, tmp_path):
    CollectionLog(data, routes=3).finish()
    assert main(["buckets", "build", str(data)]) == 0
    doc = read_manifest(data)
    assert doc["written_by"] == "buckets build" and doc["shards"] == 3
    assert doc["collection"]["finished"] and doc["collection"]["routes"] == 3
    elsewhere = tmp_path / "indexes" / "index.parquet"
    assert main(["buckets", "build", str(data), "--out", str(elsewhere)]) == 0
    assert json.loads((elsewhere.parent / MANIFEST).read_text())["frames"] == 60
    build_index(data, tmp_path / "plain.parquet", BucketConfig())  # the library call writes no manifest
    assert not (tmp_path / MANIFEST).exists()


def test_time_left_needs_a_route_driven_and_ends_with_the_collect():
    c = Collection(routes=10, started=0.0)
    c.record({"status": "skipped", "frames": 99})
    assert c.to_dict(now=10.0)["seconds_left"] is None  # kept shards take no time: no rate yet
    c.record({"status": "collected", "frames": 200})
    assert c.to_dict(now=10.0)["seconds_left"] == pytest.approx(80.0)
    c.finished = True
    assert c.to_dict(now=10.0)["seconds_left"] is None


def test_a_missing_or_broken_manifest_is_one_line_and_exit_2(tmp_path, capsys):
    assert main(["datagen", "status", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(tmp_path / MANIFEST) in err[0] and "no manifest" in err[0]
    (tmp_path / MANIFEST).write_text("{ half")
    assert main(["datagen", "status", str(tmp_path)]) == 2
    assert "not a readable manifest" in capsys.readouterr().err
    (tmp_path / MANIFEST).write_text('{"manifest": 99}')
    with pytest.raises(InputError, match="not a drivebuckets manifest"):
        read_manifest(tmp_path)
    assert main(["datagen", "status", str(tmp_path / "none")]) == 2
    assert "no such folder" in capsys.readouterr().err
