"""The trainer's data: the index, its training and held-out routes, the bucket sampler, the sample
table and the loaders, and what a learned agent must know about the shards."""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch
from torch.utils.data import DataLoader

from buckets.definitions import TAG_INPUTS, BucketConfig
from buckets.index import changed_shards, data_root, rebucket
from buckets.sampler import BucketSampler, KeyedDraws
from datagen.collect import CollectConfig
from datagen.errors import InputError
from datagen.shards.reader import ShardReader
from model.dataset import DatasetConfig, ShardDataset, collate, worker_init_fn
from model.distributed import Ranks, barrier, cores
from model.samples import SampleTable
from model.validation import held_out_routes, validation_rows

if TYPE_CHECKING:
    from model.train import TrainConfig

SAMPLES = "samples.npy"  # the sample table in RUN
INDEX_COLUMNS = ("shard", "frame", "weather", "route_id")  # with every boolean column
DICTIONARIES = ("shard", "weather", "route_id")  # few distinct strings, 3M rows


@dataclass
class TrainData:
    """The index, split into training and held-out routes, the sampler over the first, the rows
    that validate, the sample table, and the facts a learned agent needs about the shards."""

    table: pa.Table
    root: Path  # the DATA folder the index's shard paths are relative to
    sampler: BucketSampler
    samples: SampleTable
    held_out: set[str]
    val_rows: list[int]
    facts: dict
    per_step: int  # samples per optimiser step over all ranks
    total: int  # optimiser steps of the whole run

    @classmethod
    def load(cls, cfg: TrainConfig, ranks: Ranks) -> TrainData:
        table = read_index(cfg.index, features=cfg.buckets is not None)
        root = cfg.data or data_root(table, cfg.index)
        problem = changed_shards(table, root)
        if problem:
            raise InputError(f"{problem} (rebuild the index: drivebuckets buckets build {root})")
        held_out = held_out_routes(table.column("route_id").to_pylist(), cfg.val_fraction)
        in_val = np.isin(table.column("route_id").to_numpy(zero_copy_only=False), sorted(held_out))
        sampler = make_sampler(table, cfg, ~in_val, ranks)
        per_step = cfg.batch_size * ranks.world
        steps_per_epoch = sampler.epoch_size // per_step
        if steps_per_epoch == 0:
            raise InputError(
                f"{cfg.index}: an epoch of {sampler.epoch_size} draws is less than one batch of {per_step}"
            )
        total = cfg.steps if cfg.steps is not None else max(1, round((cfg.epochs or 10) * steps_per_epoch))
        samples = _sample_table(table, root, cfg.out / SAMPLES, ranks)
        val_rows = validation_rows(table, in_val, cfg.val_samples)
        return cls(
            table, root, sampler, samples, held_out, val_rows, data_facts(table, root), per_step, total
        )

    def loaders(
        self, cfg: TrainConfig, dcfg: DatasetConfig, device: torch.device, ranks: Ranks
    ) -> tuple[DataLoader, DataLoader | None]:
        """The training loader over the sampler's draws, and this rank's share of the validation
        frames (front camera), None where it has none."""
        train_loader = DataLoader(
            ShardDataset(self.table, self.root, dcfg, self.samples),
            batch_size=cfg.batch_size,
            sampler=KeyedDraws(self.sampler),  # (row, draw number): the camera is drawn per draw
            drop_last=True,
            num_workers=cfg.workers,
            collate_fn=collate,
            worker_init_fn=worker_init_fn,
            pin_memory=device.type == "cuda",
            persistent_workers=cfg.workers > 0,  # shards stay open across epochs
        )
        share = self.val_rows[ranks.rank :: ranks.world]
        if not share:
            return train_loader, None
        val_set = ShardDataset(self.table, self.root, replace(dcfg, camera="front"), self.samples)
        return train_loader, DataLoader(val_set, batch_size=cfg.batch_size, sampler=share, collate_fn=collate)


def _sample_table(table: pa.Table, root: Path, path: Path, ranks: Ranks) -> SampleTable:
    """RUN/samples.npy: built by rank 0 on every core while the others wait, then read by all (a
    resumed run finds it there)."""
    if ranks.main:
        started = time.perf_counter()
        samples = SampleTable.prepare(table, root, path, processes=cores())
        print(f"  sample table {path}: {len(samples):,} rows ({time.perf_counter() - started:.1f} s)")
    barrier(ranks)
    return samples if ranks.main else SampleTable.prepare(table, root, path)


def make_sampler(table: pa.Table, cfg: TrainConfig, train_rows: np.ndarray, ranks: Ranks) -> BucketSampler:
    """The bucket sampler over the training routes: the index's buckets and weights (or `cfg.buckets`,
    re-bucketed from the index alone), or every usable frame alike when sampling is uniform."""
    buckets = _bucket_config(table, cfg.buckets)
    fraction = buckets.epoch_fraction  # the same epoch length either way: equal compute per epoch
    if cfg.sampling == "uniform":
        membership = {"all": table.column("usable").to_numpy(zero_copy_only=False) & train_rows}
        weights = {"all": 1.0}
    elif cfg.sampling == "buckets":
        if cfg.buckets is not None:
            table = rebucket(table, buckets)
        membership = {n: table.column(n).to_numpy(zero_copy_only=False) & train_rows for n in buckets.names}
        weights = buckets.weights
    else:
        raise InputError(f"sampling must be buckets or uniform, got {cfg.sampling!r}")
    usable = np.logical_or.reduce([np.asarray(m, dtype=bool) for m in membership.values()])
    if not usable.any():
        raise InputError(f"{cfg.index}: no usable frame on the training routes")
    return BucketSampler(
        membership,
        weights,
        epoch_size=max(1, round(fraction * int(usable.sum()))),
        seed=cfg.seed,
        rank=ranks.rank,
        world_size=ranks.world,
    )


def _bucket_config(table: pa.Table, override: Path | None) -> BucketConfig:
    if override is not None:
        return BucketConfig.load(override)
    stored = (table.schema.metadata or {}).get(b"bucket_config")
    return BucketConfig.from_dict(json.loads(stored), "index") if stored else BucketConfig()


def data_facts(table: pa.Table, data: Path) -> dict:
    """What a learned agent must reproduce to see what the model saw: the camera and the frame rate
    the shards were recorded with (from the first shard's `dataset` record)."""
    first = data / table.column("shard")[0].as_py()
    with ShardReader(first) as reader:
        meta = reader.metadata["dataset"]
    rear = meta.get("rear") == "True"
    return {
        "camera": json.loads(meta["camera"]),
        "fps": float(meta["fps"]),
        "rear_camera": asdict(CollectConfig().rear_camera) if rear else None,
    }


def read_index(path: Path, features: bool = False) -> pa.Table:
    """The index's columns the trainer reads: shard, frame, weather, route and the boolean ones
    (`usable`, the buckets), with the bucket rules' features where it re-buckets (`features`); its
    strings as dictionaries. A 3M-row index is then 68 MB in memory instead of 660, which every
    loader worker would inherit."""
    if not path.is_file():
        raise InputError(f"{path}: no such index (build one with `drivebuckets buckets build DATA`)")
    try:
        schema = pq.read_schema(path)
        names = [
            f.name
            for f in schema
            if f.name in INDEX_COLUMNS or pa.types.is_boolean(f.type) or (features and f.name in TAG_INPUTS)
        ]
        return pq.read_table(path, columns=names, read_dictionary=[n for n in DICTIONARIES if n in names])
    except Exception as exc:  # pyarrow raises several types for a file that is not Parquet
        raise InputError(f"{path}: not a Parquet index ({exc})") from None
