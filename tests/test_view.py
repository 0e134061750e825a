"""`drivebuckets view`: a shard as an mp4 or a contact sheet, the camera beside a top-down view with the
expert's path drawn where the labels put it."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from cli.main import main
from datagen.camera.topdown import PATH
from datagen.collect import CollectConfig, collect_route
from datagen.shards.reader import ShardReader
from datagen.shards.view import CAPTION, SHEET_COLUMNS, SHEET_FRAMES, TOPDOWN_HEIGHT_M, preview_frames

pytestmark = pytest.mark.e2e  # every test here drives SUMO, collects or trains


@pytest.fixture(scope="module")
def shard(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("view-routes")
    assert main(["datagen", "routes", "--out", str(out), "--scenarios", "HardBrake", "--split", "train"]) == 0
    data = tmp_path_factory.mktemp("view-data")
    cfg = CollectConfig(augmented=False)
    row = collect_route(out / "HardBrake-train-0000.toml", data, data / "maps", cfg)
    assert row["status"] == "collected" and row["frames"] > 50
    return Path(row["shard"])


@pytest.fixture(scope="module")
def maps(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("view-maps")


@pytest.fixture(scope="module")
def recorded(shard):
    with ShardReader(shard) as reader:
        labels, states = reader.labels(), reader.states()
        camera = cv2.imdecode(np.frombuffer(reader.image(reader.log_time(labels[0]["time"])), np.uint8), 1)
    return labels, states, camera.shape[1], camera.shape[0]


def _hidden_leftovers(folder: Path) -> list[Path]:
    return [p for p in folder.iterdir() if p.name.startswith(".")]


def test_mp4_has_every_recorded_frame_side_by_side(shard, maps, recorded, tmp_path, capsys):
    labels, _, w, h = recorded
    out = tmp_path / "preview.mp4"
    assert main(["view", str(shard), "--out", str(out), "--maps", str(maps)]) == 0
    said = capsys.readouterr().out.strip().splitlines()
    assert len(said) == 1 and str(out) in said[0]
    video = cv2.VideoCapture(str(out))
    assert video.isOpened()
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == len(labels)
    assert (int(video.get(cv2.CAP_PROP_FRAME_WIDTH)), int(video.get(cv2.CAP_PROP_FRAME_HEIGHT))) == (
        2 * w,
        h + CAPTION,
    )
    assert video.get(cv2.CAP_PROP_FPS) == pytest.approx(5.0)
    ok, first = video.read()
    assert ok and first.shape == (h + CAPTION, 2 * w, 3)
    video.release()
    assert _hidden_leftovers(tmp_path) == []


def test_every_nth_frame_at_a_lower_rate(shard, maps, recorded, tmp_path):
    labels = recorded[0]
    out = tmp_path / "every3.mp4"
    assert main(["view", str(shard), "--out", str(out), "--every", "3", "--maps", str(maps)]) == 0
    video = cv2.VideoCapture(str(out))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == math.ceil(len(labels) / 3)
    assert video.get(cv2.CAP_PROP_FPS) == pytest.approx(5.0 / 3, rel=1e-3)
    video.release()


def test_png_is_a_contact_sheet_of_twelve_frames(shard, recorded, tmp_path):
    _, _, w, h = recorded
    out = tmp_path / "sheet.png"
    assert main(["view", str(shard), "--out", str(out)]) == 0  # maps in a temporary folder
    sheet = cv2.imread(str(out))
    assert sheet is not None
    # datagen.camera.contact's layout for 12 tiles of one preview frame each, 3 to a row
    tw, th, gap = 2 * w, h + CAPTION, 4
    strip = max(14, th // 11)
    rows = math.ceil(SHEET_FRAMES / SHEET_COLUMNS)
    assert sheet.shape == (rows * (th + strip + gap) + gap, SHEET_COLUMNS * (tw + gap) + gap, 3)
    # Twelve different moments, not one frame repeated.
    tiles = [
        sheet[gap + r * (th + strip + gap) + strip :][:th, gap + c * (tw + gap) :][:, :tw]
        for r in range(rows)
        for c in range(SHEET_COLUMNS)
    ]
    assert len({t[:h, :w].tobytes() for t in tiles}) == SHEET_FRAMES
    assert _hidden_leftovers(tmp_path) == []


def test_the_expert_path_is_drawn_where_the_labels_put_it(shard, maps, recorded):
    labels, states, w, h = recorded
    by_time = {s["time"]: s for s in states}
    # A frame heading well away from east (after the turn), so a missed rotation shows.
    k = max(range(1, len(labels)), key=lambda i: abs(math.sin(by_time[labels[i]["time"]]["yaw"])))
    lab, st = labels[k], by_time[labels[k]["time"]]
    assert abs(math.sin(st["yaw"])) > 0.7
    frame = list(preview_frames(shard, maps, every=k))[1]  # recorded frame k
    assert frame.shape == (h + CAPTION, 2 * w, 3)
    topdown = frame[:h, w:]
    is_path = np.all(topdown == PATH, axis=2)
    assert is_path.any()
    assert not np.all(frame[:h, :w] == PATH, axis=2).any()  # the camera half is the camera
    # The ego is at the centre of the panel, north up: each path point 3..15 m ahead, turned into
    # the world by the ego pose, lands on path-coloured pixels.
    ppm = h / TOPDOWN_HEIGHT_M
    c, s = math.cos(st["yaw"]), math.sin(st["yaw"])
    hits = 0
    for px_, py_ in lab["path"][3:16]:
        dx, dy = px_ * c - py_ * s, px_ * s + py_ * c
        u, v = int(round(w / 2 + dx * ppm)), int(round(h / 2 - dy * ppm))
        hits += bool(is_path[max(0, v - 2) : v + 3, max(0, u - 2) : u + 3].any())
    assert hits >= 10
    # ... and no path colour far from the path: everything magenta lies within a few metres of it.
    ys, xs = np.nonzero(is_path)
    world = np.stack([(xs - w / 2) / ppm, (h / 2 - ys) / ppm], axis=1)
    path = np.array(lab["path"])
    path_world = np.stack([path[:, 0] * c - path[:, 1] * s, path[:, 0] * s + path[:, 1] * c], axis=1)
    nearest = np.min(np.linalg.norm(world[:, None] - path_world[None], axis=2), axis=1)
    assert nearest.max() < 2.0


def test_other_suffixes_exit_2_with_one_line(shard, tmp_path, capsys):
    out = tmp_path / "x.gif"
    assert main(["view", str(shard), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(out) in err[0] and ".mp4" in err[0] and ".png" in err[0]
    assert list(tmp_path.iterdir()) == []


def test_a_truncated_shard_exits_2_with_one_line_naming_it(shard, tmp_path, capsys):
    data = shard.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    out = tmp_path / "preview.mp4"
    assert main(["view", str(cut), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(cut) in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.mcap"]
