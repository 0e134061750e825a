"""The training reader: samples from real collected shards, addressed by index row, through DataLoader
workers and the BucketSampler; the reader's direct image reads against mcap's own iterator."""

from __future__ import annotations

import json
import pickle
from collections import Counter

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest
import torch
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

import model.samples as samples_module
from buckets.definitions import BucketConfig
from buckets.index import build_index
from buckets.sampler import BucketSampler, KeyedDraws
from datagen.camera.augment import SEGMENT_FRAMES, CameraShift
from datagen.collect import CollectConfig, collect_route
from datagen.errors import InputError
from datagen.shards.reader import ShardReader
from model.dataset import (
    AUGMENTED,
    FRONT,
    NIGHT,
    REAR,
    DatasetConfig,
    ShardDataset,
    collate,
    worker_init_fn,
)
from model.samples import SampleTable

pytestmark = pytest.mark.e2e  # every test here drives SUMO, collects or trains

IMAGES = (FRONT, AUGMENTED, REAR)


@pytest.fixture(scope="module")
def data(routes, map_cache, tmp_path_factory):
    """HardBrake with the front, augmented and rear cameras; StopSign with the front camera only."""
    root = tmp_path_factory.mktemp("dataset")
    collect_route(routes / "HardBrake-train-0000.toml", root, map_cache, CollectConfig(rear=True))
    collect_route(routes / "StopSign-train-0000.toml", root, map_cache, CollectConfig(augmented=False))
    return root


@pytest.fixture(scope="module")
def index(data) -> pa.Table:
    return build_index(data, data / "index.parquet", BucketConfig())[0]


def rows_of(index: pa.Table, scenario: str) -> pa.Table:
    return index.filter(pc.equal(index.column("scenario"), scenario))


def bgr_to_chw_rgb(jpeg: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)[..., ::-1].transpose(2, 0, 1)


def test_direct_image_reads_give_the_bytes_of_mcaps_iterator_for_every_frame(data):
    path = data / "HardBrake" / "HardBrake-train-0000.mcap"
    with open(path, "rb") as f:
        expected = [
            (channel.topic, message.log_time, CompressedImage.FromString(message.data).data)
            for _, channel, message in make_reader(f).iter_messages(topics=list(IMAGES))
        ]
    assert Counter(topic for topic, _, _ in expected) == Counter({t: len(expected) // 3 for t in IMAGES})
    with ShardReader(path) as reader:
        for topic, log_time, jpeg in expected:
            assert reader.image(log_time, topic) == jpeg


def test_the_label_pass_gives_the_messages_of_mcaps_iterator_and_a_broken_chunk_is_one_line(data, tmp_path):
    path = data / "HardBrake" / "HardBrake-train-0000.mcap"
    with ShardReader(path) as reader:
        assert reader.labels() == [reader.decode_labels(m.data) for m in reader.messages("/expert/labels")]
        assert reader.states() == [json.loads(m.data) for m in reader.messages("/ego/state")]
        chunk = next(c for c in reader.summary.chunk_indexes if c.compression == "zstd")
    broken = bytearray(path.read_bytes())
    broken[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0xFF  # inside the compressed records
    copy = tmp_path / "broken.mcap"
    copy.write_bytes(bytes(broken))
    with ShardReader(copy) as reader, pytest.raises(InputError, match="broken.mcap: a broken /expert/labels"):
        reader.labels()


def test_compressed_image_chunks_are_read_through_the_chunk(data, tmp_path):
    path = data / "HardBrake" / "HardBrake-train-0000.mcap"
    copy = tmp_path / "zstd.mcap"  # the same shard with every chunk zstd-compressed
    with open(path, "rb") as src, open(copy, "wb") as dst:
        reader = make_reader(src)
        summary = reader.get_summary()
        writer = Writer(dst, compression=CompressionType.ZSTD)
        writer.start()
        schemas = {
            sid: writer.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()
        }
        channels = {
            cid: writer.register_channel(c.topic, c.message_encoding, schemas[c.schema_id])
            for cid, c in summary.channels.items()
        }
        for _, _, message in reader.iter_messages():
            writer.add_message(
                channels[message.channel_id], message.log_time, message.data, message.publish_time
            )
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, record.metadata)
        writer.finish()
    with ShardReader(path) as fast, ShardReader(copy) as slow:
        assert {c.compression for c in slow.summary.chunk_indexes} == {"zstd"}
        times = [fast.log_time(lab["time"]) for lab in fast.labels()]
        for t in times[::10]:
            assert slow.image(t, AUGMENTED) == fast.image(t, AUGMENTED)


@pytest.mark.parametrize(
    ("config", "extra"),
    [
        (DatasetConfig(), {}),  # C1T1
        (DatasetConfig(previous_frame=True), {"image_prev": (3, 256, 512)}),  # C1T2
        (DatasetConfig(rear=True), {"image_rear": (3, 128, 256)}),  # C2T1
    ],
)
def test_sample_shapes_and_dtypes(index, data, config, extra):
    ds = ShardDataset(rows_of(index, "HardBrake"), data, config)
    sample = ds[len(ds) // 2]
    shapes = {
        "image": (3, 256, 512),
        **extra,
        "target_points": (2, 2),
        "speed": (),
        "accel": (),
        "path": (20, 2),
        "waypoints": (10, 2),
        "augmented": (),
        "row": (),
    }
    assert {k: tuple(v.shape) for k, v in sample.items()} == shapes
    for name in ("image", *extra):
        assert sample[name].dtype == torch.uint8
    for name in ("target_points", "speed", "accel", "path", "waypoints"):
        assert sample[name].dtype == torch.float32
    assert sample["augmented"].dtype == torch.bool and sample["row"].dtype == torch.int64
    assert int(sample["row"]) == len(ds) // 2


def test_front_sample_is_the_shards_own_frame(index, data):
    ds = ShardDataset(index, data, DatasetConfig(camera="front"))
    shards, frames = index.column("shard").to_pylist(), index.column("frame").to_pylist()
    for i in (0, 7, len(ds) - 1):
        with ShardReader(data / shards[i]) as reader:
            labels = next(lab for lab in reader.labels() if lab["frame"] == frames[i])
            jpeg = reader.image(reader.log_time(labels["time"]))
        sample = ds[i]
        assert not sample["augmented"]
        for name in ("target_points", "path", "waypoints"):
            assert np.array_equal(sample[name].numpy(), np.array(labels[name], dtype=np.float32))
        assert sample["speed"].item() == pytest.approx(labels["speed"], rel=1e-6)
        assert np.array_equal(sample["image"].numpy(), bgr_to_chw_rgb(jpeg))


def test_the_acceleration_input_is_over_the_last_frame_interval_not_the_last_tick(index, data):
    """What the learned agent can measure between two predictions: (v_t - v_t-1) / dt, 0 at the
    start. The tick's own acceleration (the labels' `accel`) pulses with the pedals."""
    hard_brake = rows_of(index, "HardBrake")
    table = hard_brake.filter(pc.equal(hard_brake.column("shard"), hard_brake.column("shard")[0]))
    ds = ShardDataset(table, data, DatasetConfig(camera="front"))
    with ShardReader(data / table.column("shard")[0].as_py()) as reader:
        labels = {lab["frame"]: lab for lab in reader.labels()}
    pulsing = 0
    for i, frame in enumerate(table.column("frame").to_pylist()):
        now = labels[frame]
        if frame - 1 in labels:
            before = labels[frame - 1]
            expected = (now["speed"] - before["speed"]) / (now["time"] - before["time"])
        else:
            expected = 0.0
        assert ds[i]["accel"].item() == pytest.approx(expected, abs=1e-4)
        pulsing += abs(now["accel"] - expected) > 0.5
    assert pulsing > 0  # the two measures differ on this drive: the test tells them apart


def test_augmented_sample_has_its_labels_in_the_shifted_cameras_frame(index, data):
    table = rows_of(index, "HardBrake")
    front = ShardDataset(table, data, DatasetConfig(camera="front"))
    augmented = ShardDataset(table, data, DatasetConfig(camera="augmented"))
    path = data / table.column("shard")[0].as_py()
    with ShardReader(path) as reader:
        labels = reader.labels()
        times = [reader.log_time(lab["time"]) for lab in labels]
        frames = table.column("frame").to_pylist()
        jpegs = {i: reader.image(times[frames[i]], AUGMENTED) for i in (5, 25)}
    for i in (5, 25):  # two segments of the route: each frame moved by its own camera's shift
        recorded = labels[frames[i]]["camera_shift"]
        shift = CameraShift(recorded["lateral"], recorded["yaw"])
        assert shift != CameraShift()
        a, f = augmented[i], front[i]
        assert a["augmented"]
        for name in ("target_points", "path", "waypoints"):
            assert np.allclose(a[name].numpy(), shift.to_frame(f[name].numpy()), atol=1e-5)
        assert np.array_equal(a["image"].numpy(), bgr_to_chw_rgb(jpegs[i]))
    assert labels[frames[5]]["camera_shift"] != labels[frames[25]]["camera_shift"]


def test_previous_augmented_frame_is_seen_from_the_same_camera(index, data):
    """C1T2 pairs a frame with the one before through the same augmented camera; where the shift
    changed between them (a new segment), the frame stands in for its predecessor."""
    table = rows_of(index, "HardBrake")
    ds = ShardDataset(table, data, DatasetConfig(camera="augmented", previous_frame=True))
    frames = table.column("frame").to_pylist()
    inside, boundary = frames.index(SEGMENT_FRAMES + 3), frames.index(SEGMENT_FRAMES)
    assert torch.equal(ds[inside]["image_prev"], ds[frames.index(SEGMENT_FRAMES + 2)]["image"])
    assert torch.equal(ds[boundary]["image_prev"], ds[boundary]["image"])
    mixed = ShardDataset(table, data, DatasetConfig(previous_frame=True))
    assert not any(mixed[(boundary, draw)]["augmented"] for draw in range(20))  # the front pair there
    assert any(mixed[(inside, draw)]["augmented"] for draw in range(20))


def test_mixed_draws_are_fixed_by_seed_and_row_and_only_where_a_shard_has_the_view(index, data):
    def flags(seed: int) -> np.ndarray:
        ds = ShardDataset(index, data, DatasetConfig(seed=seed))
        return np.array([bool(ds[i]["augmented"]) for i in range(len(ds))])

    first, again, other = flags(0), flags(0), flags(1)
    assert np.array_equal(first, again) and not np.array_equal(first, other)
    hard_brake = np.array(index.column("scenario").to_pylist()) == "HardBrake"
    assert not first[~hard_brake].any()  # StopSign was collected without the augmented view
    assert 0.35 < first[hard_brake].mean() < 0.65


def test_a_frame_drawn_again_is_seen_through_either_camera_by_its_draw_number(index, data):
    """The recipe repeats frames many times: the camera is drawn per draw (KeyedDraws), not once per
    row for the whole run, and a draw's camera is fixed by (seed, draw) so a resumed run redraws it."""
    ds = ShardDataset(index, data, DatasetConfig(seed=0))
    row = np.array(index.column("scenario").to_pylist()).tolist().index("HardBrake")
    seen = [bool(ds[(row, draw)]["augmented"]) for draw in range(40)]
    assert 0.2 < np.mean(seen) < 0.8  # both cameras, about half each
    assert seen == [bool(ds[(row, draw)]["augmented"]) for draw in range(40)]
    assert int(ds[(row, 7)]["row"]) == row
    # Through the trainer's loader: draw numbers run on across epochs, so epoch 1 redraws the cameras.
    cfg = BucketConfig()
    membership = {name: index.column(name).to_numpy(zero_copy_only=False) for name in cfg.names}
    sampler = BucketSampler(membership, cfg.weights, epoch_size=64, seed=2)
    loader = torch.utils.data.DataLoader(ds, batch_size=64, sampler=KeyedDraws(sampler), collate_fn=collate)
    epochs = []
    for epoch in (0, 1):
        sampler.set_epoch(epoch)
        batch = next(iter(loader))
        epochs.append(dict(zip(batch["row"].tolist(), batch["augmented"].tolist(), strict=False)))
    again = set(epochs[0]) & set(epochs[1])
    hard_brake = {r for r in again if index.column("scenario")[r].as_py() == "HardBrake"}
    assert hard_brake and any(epochs[0][r] != epochs[1][r] for r in hard_brake)


def test_previous_frame_is_the_frame_before_and_the_first_frame_at_the_start(index, data):
    table = rows_of(index, "HardBrake")
    ds = ShardDataset(table, data, DatasetConfig(camera="front", previous_frame=True))
    frames = table.column("frame").to_pylist()
    first, later = frames.index(0), frames.index(10)
    assert torch.equal(ds[first]["image_prev"], ds[first]["image"])
    assert torch.equal(ds[later]["image_prev"], ds[frames.index(9)]["image"])


def test_night_images_are_equalised_on_their_luma(index, data):
    table = rows_of(index, "HardBrake")
    night = table.set_column(
        table.column_names.index("weather"), "weather", pa.array(["night"] * table.num_rows)
    )
    config = DatasetConfig(camera="front", equalize_night=True)
    plain = ShardDataset(table, data, DatasetConfig(camera="front"))[3]["image"].numpy()
    equalised = ShardDataset(night, data, config)[3]["image"].numpy()
    assert table.column("weather")[0].as_py() not in NIGHT  # a day route: left as it is
    assert np.array_equal(ShardDataset(table, data, config)[3]["image"].numpy(), plain)
    luma = cv2.cvtColor(np.ascontiguousarray(plain.transpose(1, 2, 0)), cv2.COLOR_RGB2YCrCb)[..., 0]
    out = cv2.cvtColor(np.ascontiguousarray(equalised.transpose(1, 2, 0)), cv2.COLOR_RGB2YCrCb)[..., 0]
    assert np.abs(out.astype(int) - cv2.equalizeHist(luma).astype(int)).mean() < 2.0  # rounding only


@pytest.mark.parametrize("start", ["fork", "spawn"])
def test_dataloader_workers_over_the_bucket_sampler_yield_the_epoch_list_once(index, data, start):
    cfg = BucketConfig()
    membership = {name: index.column(name).to_numpy(zero_copy_only=False) for name in cfg.names}
    sampler = BucketSampler(membership, cfg.weights, epoch_size=96, seed=4)
    # One shard open at a time: the two shards evict each other all the time.
    ds = ShardDataset(index, data, DatasetConfig(previous_frame=True, open_shards=1))
    ds[0]  # a shard open in the parent: a forked worker closes it and opens its own
    loader = torch.utils.data.DataLoader(
        ds, batch_size=8, sampler=sampler, num_workers=2, worker_init_fn=worker_init_fn,
        multiprocessing_context=start, collate_fn=collate,
    )  # fmt: skip
    batches = list(loader)
    rows = torch.cat([batch["row"] for batch in batches]).tolist()
    assert rows == sampler.epoch_list(0).tolist()  # each draw once, in the sampler's order
    assert len(set(rows)) > 48
    # The images crossed from the workers as channels-last batches and are the samples' own pixels.
    batch = batches[1]
    assert batch["image"].shape == (8, 3, 256, 512)
    assert batch["image"].is_contiguous(memory_format=torch.channels_last)
    for k in (0, 7):
        sample = ds[int(batch["row"][k])]
        assert torch.equal(batch["image"][k], sample["image"])
        assert torch.equal(batch["image_prev"][k], sample["image_prev"])
        assert torch.equal(batch["waypoints"][k], sample["waypoints"])
    ds.close()


def test_a_dataset_keeping_one_shard_open_gives_the_same_samples(index, data):
    """Rows alternating between the two shards: every sample reopens a shard evicted before it."""
    roomy = ShardDataset(index, data, DatasetConfig(previous_frame=True, camera="front"))
    tight = ShardDataset(index, data, DatasetConfig(previous_frame=True, camera="front", open_shards=1))
    shards = index.column("shard").to_pylist()
    first = [i for i, s in enumerate(shards) if s == shards[0]]
    other = [i for i, s in enumerate(shards) if s != shards[0]]
    for i in [r for pair in zip(first[::7], other[::7], strict=False) for r in pair]:
        a, b = roomy[i], tight[i]
        assert all(torch.equal(a[k], b[k]) for k in a)
        assert tight.open_shards == 1
    assert tight._cache.opened > 10  # noqa: SLF001 - the reopenings this test is about
    roomy.close()
    tight.close()


def test_the_sample_table_file_is_reused_for_its_index_and_rebuilt_for_another(index, data, tmp_path):
    path = tmp_path / "run" / "samples.npy"
    table = SampleTable.prepare(index, data, path)
    stamp = path.stat().st_mtime_ns
    again = SampleTable.prepare(index, data, path)
    assert path.stat().st_mtime_ns == stamp and again.fingerprint == table.fingerprint
    in_memory = SampleTable.build(index, data)
    assert np.array_equal(again.rows, in_memory.rows)
    assert all(again.record(i) == in_memory.record(i) for i in (0, 100, len(in_memory) - 1))  # one read each
    with pytest.raises(IndexError):
        again.record(len(in_memory))
    ds = ShardDataset(index, data, DatasetConfig(camera="front"), samples=again)
    assert len(pickle.dumps(ds)) < 100_000  # the table travels to a worker by its path
    copy = pickle.loads(pickle.dumps(ds))
    assert all(torch.equal(copy[7][k], ds[7][k]) for k in ds[7])
    other = SampleTable.prepare(rows_of(index, "HardBrake"), data, path)  # another index: rebuilt
    assert other.fingerprint != table.fingerprint and len(other) == len(rows_of(index, "HardBrake"))
    (tmp_path / "run" / "samples.json").write_text("{")  # a broken record of it: rebuilt too
    assert len(SampleTable.prepare(index, data, path)) == index.num_rows
    with pytest.raises(InputError, match="sample table of another index"):
        ShardDataset(rows_of(index, "StopSign"), data, samples=table)


def test_the_sample_table_built_on_several_processes_is_the_one_built_on_one(index, data, monkeypatch):
    monkeypatch.setattr(samples_module, "_SHARDS_PER_TASK", 1)  # two shards: two tasks, two processes
    parallel = SampleTable.build(index, data, processes=2)
    assert np.array_equal(parallel.rows, SampleTable.build(index, data).rows)


def test_decoding_threads_give_the_same_batches_as_one(index, data):
    """Threads share a process's shards: the batches must be the single-threaded ones, also when
    every shard is first opened from several threads at once and they evict each other."""

    def batches(threads: int) -> list[dict]:
        ds = ShardDataset(index, data, DatasetConfig(previous_frame=True, threads=threads, open_shards=1))
        loader = torch.utils.data.DataLoader(ds, batch_size=16, shuffle=False)
        out = list(loader)
        ds.close()
        return out

    one, four = batches(1), batches(4)
    assert len(one) == len(four)
    for a, b in zip(one, four, strict=True):
        assert all(torch.equal(a[k], b[k]) for k in a)


def test_a_missing_shard_or_view_is_an_input_error_naming_the_shard(index, data, tmp_path):
    with pytest.raises(InputError, match="StopSign-train-0000.mcap"):
        ShardDataset(rows_of(index, "StopSign"), data, DatasetConfig(rear=True))[0]
    with pytest.raises(InputError, match="StopSign-train-0000.mcap.*front_aug"):
        ShardDataset(rows_of(index, "StopSign"), data, DatasetConfig(camera="augmented"))[0]
    moved = tmp_path / "data"
    moved.mkdir()
    with pytest.raises(InputError, match=str(moved / "HardBrake" / "HardBrake-train-0000.mcap")):
        ShardDataset(index, moved)
    with pytest.raises(InputError, match=str(tmp_path / "none.parquet")):
        ShardDataset(tmp_path / "none.parquet", data)
