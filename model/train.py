"""The trainer: weighted buckets in, a CarLLaVA-style model out, in the spirit of nanoGPT's train.py.

One process per device; under torchrun every rank draws a disjoint slice of the same bucket-sampler
epoch. AdamW (weight decay 0.1 on matrices), linear warm-up then a cosine decay, gradient clipping,
bf16 autocast on CUDA. A checkpoint (model, optimiser, step, sampler position, random state, and
every configuration needed to rebuild the model) is written every `checkpoint_every` steps and at
the end; `resume` continues from it and reproduces the uninterrupted run's losses. Metrics go to
RUN/metrics.csv and TensorBoard (RUN/tb); validation runs on held-out routes of the index.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import random
import time
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch.utils.data import DataLoader

from buckets.definitions import BucketConfig
from buckets.index import changed_shards, data_root, rebucket
from buckets.sampler import BucketSampler, KeyedDraws
from datagen.collect import CollectConfig
from datagen.errors import InputError, describe_error
from datagen.shards.labels import WAYPOINT_DT
from datagen.shards.reader import ShardReader
from model.dataset import DatasetConfig, ShardDataset, collate, worker_init_fn
from model.model import ENCODERS, CarLLaVA, ModelConfig, build_model, count_parameters, describe, model_config

CHECKPOINT = "checkpoint.pt"
# What a run's checkpoint must hold to be resumed (_save_checkpoint writes them all).
RESUME_KEYS = ("step", "model", "optimizer", "sampler", "rng", "model_config")
METRICS = (
    "step",
    "epoch",
    "lr",
    "loss",
    "loss_path",
    "loss_waypoints",
    "samples_per_s",
    "train_seconds",
    "val_loss",
    "val_waypoint_l2_1s",
    "val_waypoint_l2_2s",
    "val_path_l2_1s",
    "val_path_l2_2s",
)


@dataclass
class TrainConfig:
    index: Path
    out: Path
    data: Path | None = None  # the DATA root of the index's shard paths (default: the one it records)
    model: str = "tiny"
    encoder: str = "vit"  # vit (the paper's, CLIP-shaped) | cnn (a small ResNet: learns faster from scratch)
    configuration: str = "C1T1"
    steps: int | None = None  # total optimiser steps; or
    epochs: float | None = None  # ... this many bucket-sampler epochs (default 10)
    batch_size: int = 16  # per rank
    lr: float = 3e-4
    min_lr: float = 3e-5
    warmup: int = 100  # steps (at most a tenth of the run)
    weight_decay: float = 0.1
    grad_clip: float = 1.0
    workers: int = 2  # DataLoader worker processes per rank
    loader_threads: int = 1  # threads decoding each batch in the process that fetches it
    checkpoint_every: int = 500
    # Minutes of training (wall clock from the first step) after which a copy of the checkpoint is
    # kept as RUN/checkpoint-<m>min.pt: the points of a learning curve from one run.
    snapshots: tuple[float, ...] = ()
    val_every: int = 500
    val_fraction: float = 0.1  # share of the routes held out for validation
    val_samples: int = 512
    sampling: str = "buckets"  # or "uniform": every usable frame equally likely (the recipe's baseline)
    buckets: Path | None = None  # other bucket thresholds / weights (TOML); default: the index's own
    path_loss: float = 1.0  # 0: waypoints only (the output ablation)
    horizon_weighting: bool = True  # each point's squared error weighted by 1/k (model/model.py)
    camera: str = "mixed"  # front | augmented | mixed (see model/dataset.py)
    equalize_night: bool = False
    clip_weights: Path | None = None  # pretrained CLIP vision weights (open_clip or Hugging Face file)
    seed: int = 0
    resume: bool = False
    log_rows: bool = False  # write RUN/rows/rank<R>.txt: every (step, index row) this rank trained on
    device: str = "auto"  # auto | cpu | cuda
    progress: bool = True

    def __post_init__(self) -> None:
        positive = {
            "steps": self.steps,
            "epochs": self.epochs,
            "batch_size": self.batch_size,
            "checkpoint_every": self.checkpoint_every,
            "val_every": self.val_every,
            "loader_threads": self.loader_threads,
        }
        for name, value in positive.items():
            if value is not None and value <= 0:
                raise InputError(f"--{name.replace('_', '-')} must be positive, got {value}")
        if self.workers < 0:
            raise InputError(f"--workers must not be negative, got {self.workers}")
        if not 0.0 <= self.val_fraction < 1.0:
            raise InputError(f"--val-fraction must lie in [0, 1), got {self.val_fraction}")
        if self.lr <= 0:
            raise InputError(f"--lr must be positive, got {self.lr}")
        if self.encoder not in ENCODERS:
            raise InputError(f"--encoder must be one of {', '.join(ENCODERS)}, got {self.encoder!r}")
        if any(not math.isfinite(m) or m <= 0 for m in self.snapshots):
            raise InputError(f"--snapshots: minutes must be positive numbers, got {self.snapshots}")
        if self.clip_weights is not None and self.encoder != "vit":
            raise InputError(
                f"{self.clip_weights}: CLIP weights load into the ViT encoder, not --encoder {self.encoder}"
            )

    def to_dict(self) -> dict:
        return {k: str(v) if isinstance(v, Path) else v for k, v in asdict(self).items()}


@dataclass(frozen=True)
class Ranks:
    rank: int = 0
    world: int = 1
    local: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


def train(cfg: TrainConfig) -> dict:
    """Train to `cfg.steps` (or `cfg.epochs`) and return the final metrics."""
    ranks = _init_distributed()
    device = _device(cfg.device, ranks)
    if device.type == "cpu":
        torch.set_num_threads(cpu_threads(cfg.workers))
    if cfg.workers > 0:
        # A forked loader worker that touches OpenCV's thread pool (worker_init_fn sets it to one
        # thread) waits for ever on the parent's pool threads, which do not exist in the child, once
        # that pool has run here (the demo renders and writes video before it trains). One thread
        # here stops the pool before the fork.
        cv2.setNumThreads(1)
    table = _read_index(cfg.index)
    data = cfg.data or data_root(table, cfg.index)
    problem = changed_shards(table, data)
    if problem:
        raise InputError(f"{problem} (rebuild the index: drivebuckets buckets build {data})")
    held_out = held_out_routes(table.column("route_id").to_pylist(), cfg.val_fraction)
    in_val = np.isin(table.column("route_id").to_numpy(zero_copy_only=False), sorted(held_out))
    sampler = make_sampler(table, cfg, ~in_val, ranks)
    per_step = cfg.batch_size * ranks.world
    steps_per_epoch = sampler.epoch_size // ranks.world // cfg.batch_size
    if steps_per_epoch == 0:
        raise InputError(
            f"{cfg.index}: an epoch of {sampler.epoch_size} draws is less than one batch of {per_step}"
        )
    total = cfg.steps if cfg.steps is not None else max(1, round((cfg.epochs or 10) * steps_per_epoch))

    mcfg = model_config(
        cfg.model,
        encoder=cfg.encoder,
        configuration=cfg.configuration,
        path_loss=cfg.path_loss,
        horizon_weighting=cfg.horizon_weighting,
    )
    dcfg = DatasetConfig(
        camera=cfg.camera,
        previous_frame=mcfg.configuration == "C1T2",
        rear=mcfg.configuration == "C2T1",
        equalize_night=cfg.equalize_night,
        threads=cfg.loader_threads,
        seed=cfg.seed,
    )
    model = build_model(mcfg, seed=cfg.seed)
    if cfg.clip_weights is not None:
        from model.clip import load_clip_vision

        load_clip_vision(model.vit, cfg.clip_weights)
    model.to(device)
    optimizer = torch.optim.AdamW(
        model.parameter_groups(cfg.weight_decay), lr=cfg.lr, betas=(0.9, 0.95), fused=device.type == "cuda"
    )
    step, resumed_seconds = 0, 0.0
    path = cfg.out / CHECKPOINT
    if cfg.resume:
        step, resumed_seconds = _load_checkpoint(path, model, optimizer, sampler, mcfg)
    elif path.exists():
        raise InputError(f"{path}: a run is already there (pass --resume to continue it, or another --out)")
    net = model
    if ranks.world > 1:
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[ranks.local] if device.type == "cuda" else None
        )
    loader = DataLoader(
        ShardDataset(table, data, dcfg),
        batch_size=cfg.batch_size,
        sampler=KeyedDraws(sampler),  # (row, draw number): the camera is drawn per draw
        drop_last=True,
        num_workers=cfg.workers,
        collate_fn=collate,
        worker_init_fn=worker_init_fn,
        pin_memory=device.type == "cuda",
        persistent_workers=cfg.workers > 0,  # readers stay open across epochs
    )
    facts = data_facts(table, data)
    val = _validation_rows(table, in_val, cfg.val_samples)
    val_loader = (
        DataLoader(
            ShardDataset(table, data, replace(dcfg, camera="front")),
            batch_size=cfg.batch_size,
            sampler=val,
            num_workers=0,
            collate_fn=collate,
        )
        if len(val)
        else None
    )

    log = MetricsLog(cfg.out, step) if ranks.main else None
    if ranks.main:
        cfg.out.mkdir(parents=True, exist_ok=True)
        (cfg.out / "config.json").write_text(
            json.dumps({"train": cfg.to_dict(), "model": mcfg.to_dict()}, indent=1)
        )
        print(f"  model {cfg.model}: {count_parameters(model) / 1e6:.2f}M parameters; {describe(mcfg)}")
        print(
            f"  {len(table)} frames, {len(held_out)} held-out routes ({len(val)} validation frames); "
            f"{sampler.epoch_size} draws per epoch, {steps_per_epoch} steps of {per_step}; "
            f"{total} steps on {device}"
        )
    rows_log = _rows_log(cfg, ranks)
    bar = _progress(cfg, ranks, total, step)
    autocast = torch.autocast(device_type="cuda", dtype=torch.bfloat16, enabled=device.type == "cuda")
    metrics: dict = {}
    # Training time runs on across a resume (kept in the checkpoint): snapshots already passed stay.
    snapshots = sorted(m for m in cfg.snapshots if 60.0 * m > resumed_seconds)
    clock = time.perf_counter() - resumed_seconds
    model.train()
    while step < total:
        sampler_epoch = sampler.epoch
        started = time.perf_counter()
        for batch in loader:
            rows = batch.pop("row")
            batch = {k: v.to(device, non_blocking=True) for k, v in batch.items()}
            lr = learning_rate(step, total, cfg)
            for group in optimizer.param_groups:
                group["lr"] = lr
            with autocast:
                out = net(batch)
            optimizer.zero_grad(set_to_none=True)
            out["loss"].backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            optimizer.step()
            sampler.advance(per_step)
            step += 1
            if rows_log is not None:
                rows_log.writelines(f"{step} {int(r)}\n" for r in rows)
            now = time.perf_counter()
            # The clock travels with the losses, so every rank takes the same snapshot decision
            # (a snapshot's save ends in a barrier all ranks must reach together).
            elapsed = torch.tensor(now - clock, device=out["loss"].device)
            losses = _mean_across_ranks(
                torch.stack([out["loss"], out["loss_path"], out["loss_waypoints"], elapsed]).detach(), ranks
            )
            metrics = {
                "step": step,
                "epoch": sampler_epoch,
                "lr": lr,
                "loss": losses[0],
                "loss_path": losses[1],
                "loss_waypoints": losses[2],
                "samples_per_s": per_step / max(now - started, 1e-9),
                "train_seconds": losses[3],  # since the run's first step, a resume's gap left out
            }
            started = now
            if val_loader is not None and (step % cfg.val_every == 0 or step == total):
                metrics |= validate(model, val_loader, device, autocast)
                model.train()
            if log is not None:
                log.write(metrics)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{metrics['loss']:.3f}", samples_s=f"{metrics['samples_per_s']:.0f}")
            if step % cfg.checkpoint_every == 0 or step == total:
                _save_checkpoint(
                    path, model, optimizer, sampler, (step, losses[3]), mcfg, dcfg, cfg, facts, ranks
                )
            while snapshots and losses[3] >= 60.0 * snapshots[0]:
                snapshot = path.with_name(f"checkpoint-{snapshots.pop(0):g}min.pt")
                _save_checkpoint(
                    snapshot, model, optimizer, sampler, (step, losses[3]), mcfg, dcfg, cfg, facts, ranks
                )
            if step == total:
                break
        else:
            sampler.set_epoch(sampler_epoch + 1)  # the epoch's last partial batch is dropped
    if bar is not None:
        bar.close()
    if rows_log is not None:
        rows_log.close()
    if log is not None:
        log.close()
        if metrics:  # a resume of a finished run trains nothing and keeps the run's own record
            (cfg.out / "train.json").write_text(json.dumps(metrics, indent=1))
    if ranks.world > 1:
        dist.destroy_process_group()
    return metrics


def learning_rate(step: int, total: int, cfg: TrainConfig) -> float:
    """Linear warm-up over `warmup` steps (at most a tenth of the run), then a cosine decay to min_lr."""
    warmup = min(cfg.warmup, total // 10)
    if step < warmup:
        return cfg.lr * (step + 1) / warmup
    progress = (step - warmup) / max(1, total - warmup)
    return cfg.min_lr + 0.5 * (cfg.lr - cfg.min_lr) * (1.0 + math.cos(math.pi * min(progress, 1.0)))


def held_out_routes(route_ids: list[str], fraction: float) -> set[str]:
    """The routes kept for validation: the `fraction` of routes whose id hashes lowest (stable across
    runs, machines and index rebuilds; none when there are fewer than two routes)."""
    routes = sorted(set(route_ids))
    count = min(len(routes) - 1, math.ceil(fraction * len(routes))) if fraction > 0 else 0
    ranked = sorted(routes, key=lambda r: hashlib.sha1(r.encode()).hexdigest())
    return set(ranked[: max(0, count)])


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


@torch.no_grad()
def validate(model: CarLLaVA, loader: DataLoader, device: torch.device, autocast) -> dict[str, float]:
    """Loss and L2 errors on the held-out frames: waypoints at 1 s and 2 s, and the path at the
    distances the expert drove in 1 s and 2 s (so the path error is read where the car will be).
    Beside them the waypoint errors of two guesses that need no image, as the floor a model must
    beat: driving straight on at constant speed, and at the measured constant acceleration."""
    model.eval()
    sums: dict[str, float] = {}
    count = 0
    for batch in loader:
        batch = {k: v.to(device) for k, v in batch.items() if k != "row"}
        with autocast:
            out = model(batch)
        n = batch["image"].shape[0]
        wp, true_wp = out["waypoints"], batch["waypoints"].float()
        values = {"val_loss": out["loss"].item() * n}
        for seconds in (1, 2):
            k = round(seconds / WAYPOINT_DT) - 1
            values[f"val_waypoint_l2_{seconds}s"] = (wp[:, k] - true_wp[:, k]).norm(dim=-1).sum().item()
            speed, accel = batch["speed"].float(), batch["accel"].float()
            for name, a in (("speed", torch.zeros_like(accel)), ("accel", accel)):
                guess = F.pad(straight_on(speed, a, seconds).unsqueeze(-1), (0, 1)) - true_wp[:, k]
                values[f"val_constant_{name}_l2_{seconds}s"] = guess.norm(dim=-1).sum().item()
            distance = _arc_length(true_wp[:, : k + 1])
            error = _point_at(out["path"], distance) - _point_at(batch["path"].float(), distance)
            values[f"val_path_l2_{seconds}s"] = error.norm(dim=-1).sum().item()
        for key, value in values.items():
            sums[key] = sums.get(key, 0.0) + value
        count += n
    return {k: v / count for k, v in sums.items()}


def straight_on(speed: torch.Tensor, accel: torch.Tensor, seconds: float) -> torch.Tensor:
    """Distance (B,) driven straight on in `seconds` at constant acceleration, braking to a stop."""
    moving = torch.where(accel < 0, (speed / -accel.clamp(max=-1e-6)).clamp(max=seconds), seconds)
    return speed * moving + 0.5 * accel * moving * moving


def _arc_length(points: torch.Tensor) -> torch.Tensor:
    """Length (B,) of the polyline from the origin through points (B, K, 2)."""
    full = torch.cat([torch.zeros_like(points[:, :1]), points], dim=1)
    return full.diff(dim=1).norm(dim=-1).sum(dim=1)


def _point_at(path: torch.Tensor, distance: torch.Tensor) -> torch.Tensor:
    """The point (B, 2) of paths (B, P, 2) with points 1 m apart (the first the origin) at `distance`."""
    d = distance.clamp(0, path.shape[1] - 1)
    lo = d.floor().long().clamp(max=path.shape[1] - 2)
    frac = (d - lo).unsqueeze(-1)
    rows = torch.arange(path.shape[0], device=path.device)
    return path[rows, lo] * (1 - frac) + path[rows, lo + 1] * frac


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


def _validation_rows(table: pa.Table, in_val: np.ndarray, limit: int) -> list[int]:
    """Up to `limit` usable frames of the held-out routes, evenly spaced (the same every run)."""
    rows = np.flatnonzero(in_val & table.column("usable").to_numpy(zero_copy_only=False))
    if len(rows) > limit:
        rows = rows[np.linspace(0, len(rows) - 1, limit).round().astype(int)]
    return rows.tolist()


# -- checkpoints -------------------------------------------------------------------------------------


def _save_checkpoint(
    path: Path, model, optimizer, sampler, at: tuple[int, float], mcfg, dcfg, cfg, data, ranks: Ranks
) -> None:
    """RUN/checkpoint.pt (or a snapshot) at `at` = (step, seconds of training so far)."""
    if ranks.main:
        state = {
            "step": at[0],
            "train_seconds": at[1],
            "model": model.state_dict(),
            "optimizer": optimizer.state_dict(),
            "sampler": sampler.state_dict(),
            "rng": {
                "torch": torch.get_rng_state(),
                "numpy": np.random.get_state(),
                "python": random.getstate(),
            },
            "model_config": mcfg.to_dict(),
            "dataset_config": asdict(dcfg),
            "train_config": cfg.to_dict(),
            "data": data,
        }
        tmp = path.with_name(path.name + ".tmp")
        torch.save(state, tmp)
        os.replace(tmp, path)  # a checkpoint file is always whole
    if ranks.world > 1:
        dist.barrier()


def _load_checkpoint(path: Path, model, optimizer, sampler, mcfg: ModelConfig) -> tuple[int, float]:
    """Restore a run in place; its (step, seconds of training so far)."""
    if not path.is_file():
        raise InputError(f"{path}: no checkpoint to resume from")
    state = read_checkpoint(path, RESUME_KEYS)
    if state["model_config"] != mcfg.to_dict():
        raise InputError(f"{path}: the checkpoint's model configuration differs from this run's")
    model.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    try:
        sampler.load_state_dict(state["sampler"])
    except ValueError as exc:
        raise InputError(f"{path}: {exc} (was the index rebuilt?)") from None
    torch.set_rng_state(state["rng"]["torch"])
    np.random.set_state(state["rng"]["numpy"])
    random.setstate(state["rng"]["python"])
    return int(state["step"]), float(state.get("train_seconds", 0.0))


def read_checkpoint(path: Path, keys: tuple[str, ...]) -> dict:
    """The saved state of a checkpoint, which must hold `keys`: a truncated, corrupt or foreign file
    is one line naming it, never torch's traceback (what --resume and --agent are given)."""
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # zip, pickle and torch errors come in many types
        raise InputError(f"{path}: not a readable checkpoint ({describe_error(exc)})") from None
    missing = [k for k in keys if not isinstance(state, dict) or k not in state]
    if missing:
        raise InputError(f"{path}: not a drivebuckets checkpoint (no {missing[0]!r} in it)")
    return state


def load_model(path: str | Path, device: str | torch.device = "cpu") -> tuple[CarLLaVA, dict]:
    """A trained model from RUN/checkpoint.pt, in eval mode, and the checkpoint's configurations."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such checkpoint")
    state = read_checkpoint(path, ("model", "model_config"))
    try:
        known = {f.name for f in fields(ModelConfig)}
        # checkpoints from before the speed prior and the acceleration input
        stored = {"speed_prior": False, "accel_input": False, **state["model_config"]}
        mcfg = ModelConfig(**{k: v for k, v in stored.items() if k in known})
    except Exception as exc:  # a file that is not one of our checkpoints
        raise InputError(f"{path}: not a drivebuckets checkpoint ({describe_error(exc)})") from None
    model = CarLLaVA(mcfg)
    model.load_state_dict(state["model"])
    return model.to(device).eval(), state


# -- plumbing ----------------------------------------------------------------------------------------


def _init_distributed() -> Ranks:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Ranks()
    dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return Ranks(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))


def _device(name: str, ranks: Ranks) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        if not torch.cuda.is_available():
            raise InputError("--device cuda: no CUDA device here")
        torch.cuda.set_device(ranks.local)
        return torch.device("cuda", ranks.local)
    return torch.device(name)


def cpu_threads(workers: int) -> int:
    """Torch threads for a CPU rank: the cores this rank's share leaves after its loader workers.
    Oversubscribed OpenMP threads spin against each other: on 2 loaded cores a tiny-model step
    took 1.3 s with 2 threads and 0.06 s with 1."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    per_rank = cores // max(1, int(os.environ.get("LOCAL_WORLD_SIZE", "1")))
    return max(1, per_rank - workers)


def _read_index(path: Path) -> pa.Table:
    if not path.is_file():
        raise InputError(f"{path}: no such index (build one with `drivebuckets buckets build DATA`)")
    try:
        return pq.read_table(path)
    except Exception as exc:  # pyarrow raises several types for a file that is not Parquet
        raise InputError(f"{path}: not a Parquet index ({exc})") from None


def _mean_across_ranks(values: torch.Tensor, ranks: Ranks) -> list[float]:
    if ranks.world > 1:
        values = values.clone()
        dist.all_reduce(values)
        values /= ranks.world
    return values.float().tolist()


def _rows_log(cfg: TrainConfig, ranks: Ranks):
    if not cfg.log_rows:
        return None
    folder = cfg.out / "rows"
    folder.mkdir(parents=True, exist_ok=True)
    return open(folder / f"rank{ranks.rank}.txt", "a")  # noqa: SIM115 - closed at the end of train()


def _progress(cfg: TrainConfig, ranks: Ranks, total: int, step: int):
    if not (cfg.progress and ranks.main):
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=step, desc="train", unit="step", dynamic_ncols=True)


class MetricsLog:
    """RUN/metrics.csv (one row per step) and TensorBoard scalars; on resume, rows past the
    checkpoint's step (written after it, then lost with the crash) are dropped first."""

    def __init__(self, out: Path, step: int) -> None:
        from torch.utils.tensorboard import SummaryWriter

        out.mkdir(parents=True, exist_ok=True)
        self.path = out / "metrics.csv"
        kept = []
        if step > 0 and self.path.exists():
            with open(self.path, newline="") as f:
                kept = [row for row in csv.DictReader(f) if int(row["step"]) <= step]
        self.file = open(self.path, "w", newline="")  # noqa: SIM115 - closed in close()
        self.csv = csv.DictWriter(self.file, fieldnames=METRICS, extrasaction="ignore")
        self.csv.writeheader()
        self.csv.writerows(kept)
        self.tb = SummaryWriter(str(out / "tb"), purge_step=step + 1 if step else None)

    def write(self, metrics: dict) -> None:
        self.csv.writerow(metrics)
        self.file.flush()
        for key, value in metrics.items():
            if key not in ("step", "epoch"):
                self.tb.add_scalar(
                    key.replace("val_", "val/") if key.startswith("val_") else f"train/{key}",
                    value,
                    metrics["step"],
                )

    def close(self) -> None:
        self.file.close()
        self.tb.close()


def read_metrics(out: Path) -> list[dict[str, float]]:
    """RUN/metrics.csv as numbers (blank validation cells left out)."""
    with open(out / "metrics.csv", newline="") as f:
        return [{k: float(v) for k, v in row.items() if v != ""} for row in csv.DictReader(f)]
