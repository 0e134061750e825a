"""Shards and `drivebuckets datagen collect`: a plain MCAP reader decodes them, the labels are the
ego's own future, a killed collect reruns to a complete dataset, a rerun reproduces the labels."""

from __future__ import annotations

import json
import math
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from cli.collect import format_report, per_scenario, throughput
from cli.main import main
from datagen.collect import CollectConfig, collect_route, shard_path
from datagen.errors import InputError
from datagen.manifest import read_manifest
from datagen.routes.file import RouteFile
from datagen.shards.reader import ShardReader, is_complete
from datagen.shards.writer import IMAGE_TOPICS

TOPICS = {"/camera/front", "/camera/front_aug", "/scene", "/tf", "/ego/state", "/expert/labels"} | {
    "/camera/front/calibration",
    "/camera/front_aug/calibration",
}


@pytest.fixture(scope="module")
def shard(routes, tmp_path_factory):
    data = tmp_path_factory.mktemp("data")
    row = collect_route(routes / "HardBrake-train-0000.toml", data, data / "maps", CollectConfig())
    return row


@pytest.mark.e2e
def test_shard_decodes_in_a_plain_mcap_reader_with_every_topic(shard):
    seen: dict[str, int] = {}
    with open(shard["shard"], "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _ in reader.iter_messages():
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
        assert {m.name for m in reader.iter_metadata()} == {"route", "dataset", "result"}
        f.seek(0)
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, _, _, decoded in reader.iter_decoded_messages(topics=["/camera/front"]):
            assert decoded.format == "jpeg" and decoded.data[:2] == b"\xff\xd8"
            break
    assert set(seen) == TOPICS
    frames = shard["frames"]
    assert frames > 50 and seen["/camera/front"] == seen["/expert/labels"] == seen["/ego/state"] == frames


@pytest.mark.e2e
def test_images_labels_and_the_scene_sit_in_chunks_of_their_own(shard):
    with open(shard["shard"], "rb") as f:
        summary = make_reader(f).get_summary()
    images = {cid for cid, c in summary.channels.items() if c.topic in IMAGE_TOPICS}
    labels = {cid for cid, c in summary.channels.items() if c.topic in ("/ego/state", "/expert/labels")}
    kinds = []
    for index in summary.chunk_indexes:
        channels = set(index.message_index_offsets)
        if channels & images:
            assert channels <= images and index.compression == ""
            assert index.uncompressed_size < 2 << 20  # about 1 MiB
        else:
            assert index.compression == "zstd"
            assert channels == labels or not channels & labels  # a labels pass skips the scene's
        kinds.append("images" if channels & images else "labels" if channels & labels else "scene")
    assert kinds[:3] == ["images", "labels", "scene"] and kinds.count("labels") == kinds.count("scene")


@pytest.mark.e2e
def test_waypoints_are_the_egos_own_future_in_the_frames_ego_frame(shard):
    with ShardReader(shard["shard"]) as reader:
        labels, states = reader.labels(), reader.states()
    by_time = {round(s["time"], 2): s for s in states}
    checked = 0
    for lab in labels:
        here = by_time[round(lab["time"], 2)]
        c, s = math.cos(here["yaw"]), math.sin(here["yaw"])
        for k in (4, 8):  # 1.0 s and 2.0 s ahead fall on recorded frames (5 Hz)
            later = by_time.get(round(lab["time"] + 0.25 * k, 2))
            if later is None:
                continue
            dx, dy = later["x"] - here["x"], later["y"] - here["y"]
            expected = (dx * c + dy * s, -dx * s + dy * c)
            assert lab["waypoints"][k - 1] == pytest.approx(expected, abs=1e-3)
            checked += 1
        assert len(lab["waypoints"]) == 10 and len(lab["path"]) == 20 and lab["path"][0] == [0.0, 0.0]
    assert checked > 50
    # Frames at the end without 2.5 s of future were dropped.
    assert (
        labels[-1]["time"] <= states[-1]["time"] and max(s["time"] for s in states) - labels[-1]["time"] < 0.3
    )


@pytest.mark.e2e
def test_a_frames_image_state_and_labels_are_of_one_tick(shard):
    """The recorder sees the view the expert planned from, before the step: the first frame is the
    route's start (time 0, at rest), and every frame's state and labels carry the same time."""
    with ShardReader(shard["shard"]) as reader:
        labels, states = reader.labels(), reader.states()
        image_times = [m.log_time for _, _, m in reader.reader.iter_messages(topics=["/camera/front"])]
    assert labels[0]["time"] == states[0]["time"] == 0.0
    assert all(lab["time"] == st["time"] for lab, st in zip(labels, states, strict=False))
    assert image_times[0] == reader.log_time(0.0) == reader.start_ns
    assert all("camera_shift" in lab for lab in labels)  # the shard has the augmented view


@pytest.mark.e2e
def test_a_shard_of_another_schema_is_refused_with_one_line(shard, tmp_path, monkeypatch):
    import datagen.shards.reader as reader_module

    monkeypatch.setattr(reader_module, "READABLE", (4, 5))
    with pytest.raises(
        InputError, match="label schema 3, this version reads 4 and 5 .collect the routes again"
    ):
        ShardReader(shard["shard"])


@pytest.mark.e2e
def test_the_same_route_file_gives_the_same_labels(routes, shard, tmp_path):
    again = collect_route(routes / "HardBrake-train-0000.toml", tmp_path, tmp_path / "maps", CollectConfig())
    with ShardReader(shard["shard"]) as a, ShardReader(again["shard"]) as b:
        assert a.labels() == b.labels()
        first = a.labels()[20]["time"]
        assert a.image(a.log_time(first)) == b.image(b.log_time(first))


@pytest.mark.e2e
def test_a_killed_collect_reruns_to_complete_shards(routes, tmp_path):
    data = tmp_path / "data"
    cmd = [sys.executable, "-m", "cli", "datagen", "collect", str(routes), "--out", str(data)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline and not any(data.rglob("*.mcap.partial")):
        time.sleep(0.05)
    time.sleep(0.5)  # mid-way through writing a shard
    watching = read_manifest(data)  # what another shell's `datagen status` reads meanwhile
    assert watching["collection"]["routes"] == 2 and not watching["collection"]["finished"]
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    for path in data.rglob("*.mcap"):  # whatever looks complete is complete
        assert is_complete(path)
    assert main(["datagen", "collect", str(routes), "--out", str(data)]) == 0
    manifest = read_manifest(data)
    assert (
        manifest["shards"] == 2 and manifest["collection"]["done"] == 2 and manifest["collection"]["finished"]
    )
    report = json.loads((data / "collect_report.json").read_text())
    assert manifest["frames"] == sum(r["frames"] for r in report["routes"])
    assert all(r["status"] in ("collected", "skipped") for r in report["routes"])
    for route_file in sorted(routes.glob("*.toml")):
        assert is_complete(shard_path(data, RouteFile.load(route_file)))
    assert not list(data.rglob("*.partial"))
    # The rerun's throughput is the work it did: the routes it collected, not the shards it skipped.
    now = [r for r in report["routes"] if r["status"] == "collected"]
    assert now and all(r["seconds"] > 0 for r in now)
    assert report["throughput"]["frames"] == sum(r["frames"] for r in now)


def test_the_report_rates_only_routes_collected_in_this_run():
    def row(scenario, status, frames, **extra):
        return {"scenarios": [scenario], "status": status, "frames": frames, "driving_score": 90.0, **extra}

    rows = [
        row("HardBrake", "collected", 300, seconds=4.0),
        row("StopSign", "collected", 100, seconds=1.0),
        row("StopSign", "skipped", 250),
        row("HardBrake", "failed", 0),
    ]
    t = throughput(rows, wall=2.5)
    assert t["frames"] == 400
    assert t["frames_per_second"] == pytest.approx(160.0)  # two workers side by side
    assert t["frames_per_worker_second"] == pytest.approx(80.0)
    table = format_report({"per_scenario": per_scenario(rows), "throughput": t})
    assert "recorded 400 frames in 2.5 s: 160.0 frames/s, 80.0 per worker" in table


def test_a_bad_route_file_exits_2_with_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('schema = 1\nid = "x"\nsplit = "test"\n')
    assert main(["datagen", "collect", str(bad), "--out", str(tmp_path / "data")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0]


@pytest.mark.e2e
def test_truncated_shard_is_not_complete(shard, tmp_path):
    from pathlib import Path

    data = Path(shard["shard"]).read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    assert not is_complete(cut) and is_complete(Path(shard["shard"]))
    assert np.frombuffer(data[:8], dtype=np.uint8)[0] == 0x89  # MCAP magic


@pytest.mark.e2e
def test_collect_on_a_ray_cluster_started_here(routes, tmp_path, monkeypatch):
    ray = pytest.importorskip("ray")  # the dev extras install it; users get it with drivebuckets[ray]
    ray_cli = os.path.join(os.path.dirname(sys.executable), "ray")
    port = 20000 + os.getpid() % 20000
    # Ray >= 2.61 requires token authentication on every cluster: the head and this client (the
    # collector's ray.init) share a token through the environment, as a user's nodes would.
    monkeypatch.setenv("RAY_AUTH_TOKEN", secrets.token_hex(16))
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0")
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's socket paths must fit in 107 bytes
    subprocess.run(
        [
            ray_cli,
            "start",
            "--head",
            f"--port={port}",
            "--num-cpus=2",
            "--include-dashboard=false",
            f"--temp-dir={temp}",
        ],
        check=True,
        capture_output=True,
        env=env,
    )
    try:
        data = tmp_path / "data"
        assert (
            main(["datagen", "collect", str(routes), "--out", str(data), "--ray", f"127.0.0.1:{port}"]) == 0
        )
        for route_file in sorted(routes.glob("*.toml")):
            assert is_complete(shard_path(data, RouteFile.load(route_file)))
        report = json.loads((data / "collect_report.json").read_text())
        assert {r["status"] for r in report["routes"]} == {"collected"}
        assert read_manifest(data)["collection"]["collected"] == 2
    finally:
        ray.shutdown()
        subprocess.run([ray_cli, "stop", "--force"], capture_output=True, env=env)
        shutil.rmtree(temp, ignore_errors=True)
