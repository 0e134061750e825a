"""Shards of schema 2, collected before schema 3, still read: the reader gives the same labels, states
and images, the index indexes them and the training Dataset samples them as it does the new ones;
schema 3 changes the labels' encoding, never their values."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pytest
from schema_v2 import write_v2

from buckets.definitions import BucketConfig
from buckets.index import build_index
from datagen.collect import CollectConfig, collect_route
from datagen.errors import InputError
from datagen.shards.labels import POINT_FIELDS, decode_labels, encode_labels
from datagen.shards.reader import ShardReader, index_records
from model.dataset import DatasetConfig, ShardDataset

TOPICS = ("/camera/front", "/camera/front_aug", "/camera/rear")


@pytest.fixture(scope="module")
def shards(routes, map_cache, tmp_path_factory) -> dict[str, Path]:
    """One route as a shard of schema 3 and the same shard re-encoded as schema 2, side by side in
    one data root."""
    data = tmp_path_factory.mktemp("versions")
    row = collect_route(routes / "HardBrake-train-0000.toml", data, map_cache, CollectConfig(rear=True))
    old = data / "old" / "HardBrake-train-0000.mcap"
    old.parent.mkdir()
    return {"root": data, "v3": Path(row["shard"]), "v2": write_v2(Path(row["shard"]), old)}


def _unversioned(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in row.items() if k != "schema_version"} for row in rows]


def test_labels_encode_and_decode_to_the_same_values():
    labels = {
        "schema_version": 3,
        "time": 0.2,
        **{k: [[0.1 * i, -0.3 * i] for i in range(3)] for k in POINT_FIELDS},
        "leading": {"type": "none"},
    }
    message = json.loads(json.dumps(encode_labels(labels)))
    assert message["path"][2] == {"x": 0.2, "y": -0.6}
    assert decode_labels(message, 3) == labels
    pairs = json.loads(json.dumps(labels))
    assert decode_labels(pairs, 2) == labels  # schema 2 carried the pairs themselves


@pytest.mark.e2e
def test_a_schema_2_shard_reads_as_the_same_labels_states_and_images(shards):
    with ShardReader(shards["v3"]) as new, ShardReader(shards["v2"]) as old:
        assert (old.version, new.version) == (2, 3)
        assert old.start_ns == 0 < new.start_ns
        raw = json.loads(next(old.messages("/expert/labels")).data)
        assert raw["waypoints"][0] == old.labels()[0]["waypoints"][0]  # pairs as written
        assert _unversioned(old.labels()) == _unversioned(new.labels())
        assert _unversioned(old.states()) == _unversioned(new.states())
        for lab in new.labels()[::15]:
            t = lab["time"]
            for topic in TOPICS:
                assert old.image(old.log_time(t), topic) == new.image(new.log_time(t), topic)
    for path in (shards["v2"], shards["v3"]):
        assert index_records(path) is not None  # the index's fast path takes both


@pytest.mark.e2e
def test_the_index_and_the_training_dataset_read_both_versions(shards):
    root = shards["root"]
    index = build_index(root, root / "index.parquet", BucketConfig())[0]
    old = index.filter(pc.starts_with(index.column("shard"), "old/"))
    new = index.filter(pc.starts_with(index.column("shard"), "HardBrake/"))
    assert old.num_rows == new.num_rows > 50
    with ShardReader(shards["v3"]) as reader:
        start = reader.start_ns
    assert (new.column("log_time_ns").to_numpy() - old.column("log_time_ns").to_numpy() == start).all()
    for name in ("frame", "speed", "lateral", "leading_type", "usable"):
        assert old.column(name).equals(new.column(name)), name
    config = DatasetConfig(camera="augmented", rear=True, previous_frame=True)
    a, b = ShardDataset(old, root, config), ShardDataset(new, root, config)
    for i in (0, 11, old.num_rows - 1):
        sample, again = a[i], b[i]
        for key in sample:
            if key != "row":
                assert np.array_equal(sample[key].numpy(), again[key].numpy()), key
    a.close()
    b.close()


@pytest.mark.e2e
def test_a_collect_rerun_keeps_a_schema_2_shard_it_can_still_read(shards, routes, map_cache, tmp_path):
    data = tmp_path / "data"
    (data / "HardBrake").mkdir(parents=True)
    kept = shutil.copy(shards["v2"], data / "HardBrake" / "HardBrake-train-0000.mcap")
    row = collect_route(routes / "HardBrake-train-0000.toml", data, map_cache, CollectConfig())
    assert row["status"] == "skipped"
    with ShardReader(kept) as reader:
        assert reader.version == 2


@pytest.mark.e2e
def test_a_shard_whose_start_is_not_a_number_is_refused_with_one_line(shards, tmp_path):
    data = bytearray(shards["v3"].read_bytes())
    at = data.index(b"start_time_ns") + len(b"start_time_ns") + 4  # past the value's length
    data[at + 3] = ord("x")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    assert index_records(bad) is None  # the index falls back to ShardReader, which names the file
    with pytest.raises(InputError, match=f"{bad}: not a complete drivebuckets shard .its dataset record"):
        ShardReader(bad)
