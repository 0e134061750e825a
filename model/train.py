"""The trainer: weighted buckets in, a CarLLaVA-style model out, in the spirit of nanoGPT's train.py.

One process per device; under torchrun every rank draws a disjoint slice of the same bucket-sampler
epoch. AdamW (weight decay 0.1 on matrices), linear warm-up then a cosine decay, gradient clipping,
bf16 autocast on CUDA. The loop reads nothing back from the device between logged rows: every
`log_every` steps (and at each validation, checkpoint and the end) one all-reduce turns the
losses summed on the device into a row of RUN/metrics.csv and TensorBoard (model/metrics.py).
Validation runs on at most `val_samples` frames of held-out routes, split across the ranks
(model/validation.py). Checkpoints (model/checkpoints.py) are written at those rows: the latest,
the `keep` most recent, the best by validation loss, and snapshots after minutes of training;
`resume` continues from the latest and reproduces the uninterrupted run's losses. The sample table
the loader reads (model/samples.py) is built once into RUN/samples.npy.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import torch
from torch.utils.data import DataLoader

from datagen import atomic
from datagen.errors import InputError
from model.checkpoints import CHECKPOINT, Checkpoints, Progress, load_model, read_checkpoint, training_state
from model.dataset import DatasetConfig
from model.distributed import (
    Ranks,
    close_distributed,
    cpu_threads,
    init_distributed,
    pick_device,
)
from model.metrics import LossWindow, MetricsLog, read_metrics
from model.model import (
    ACCEL,
    ENCODERS,
    CarLLaVA,
    ModelConfig,
    build_model,
    count_parameters,
    describe,
    model_config,
    straight_on,
)
from model.shard_cache import DEFAULT_CAP
from model.train_data import TrainData, make_sampler
from model.validation import held_out_routes, validate

# Read from here by eval, the agent and the tests: the trainer's public face.
__all__ = [
    "CHECKPOINT",
    "TrainConfig",
    "held_out_routes",
    "learning_rate",
    "load_model",
    "make_sampler",
    "read_checkpoint",
    "read_metrics",
    "straight_on",
    "train",
]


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
    open_shards: int = DEFAULT_CAP  # shards each loader process keeps mapped (model/shard_cache.py)
    checkpoint_every: int = 500
    keep: int = 3  # step checkpoints kept beside RUN/checkpoint.pt (the latest) and checkpoint-best.pt
    log_every: int = 10  # steps per metrics row: the only times a loss is read back from the device
    # Minutes of training (wall clock from the first step) after which a copy of the checkpoint is
    # kept as RUN/checkpoint-<m>min.pt: the points of a learning curve from one run.
    snapshots: tuple[float, ...] = ()
    val_every: int = 500
    val_fraction: float = 0.1  # share of the routes held out for validation
    val_samples: int = 512
    sampling: str = "buckets"  # or "uniform": every usable frame equally likely (the recipe's baseline)
    buckets: Path | None = None  # other bucket thresholds / weights (TOML); default: the index's own
    path_loss: float = 1.0  # 0: waypoints only (the output ablation)
    accel: str = "token"  # the ego's acceleration: "token" (beside the speed), "none", or "queries" (ACCEL)
    horizon_weighting: bool = True  # each point's squared error weighted by 1/k (model/model.py)
    waypoint_power: float = 2.0  # ...a waypoint's by 1/k**waypoint_power (the path's stays 1/k)
    stand_loss: float = ModelConfig.stand_loss  # the stand head's weight (model/model.py); 0: no head
    camera: str = "mixed"  # front | augmented | mixed (see model/dataset.py)
    aug_prob: float = 0.5  # mixed: the share of draws seen through the shifted camera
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
            "log_every": self.log_every,
            "open_shards": self.open_shards,
        }
        for name, value in positive.items():
            if value is not None and value <= 0:
                raise InputError(f"--{name.replace('_', '-')} must be positive, got {value}")
        for name, value in (("workers", self.workers), ("keep", self.keep)):
            if value < 0:
                raise InputError(f"--{name} must not be negative, got {value}")
        if not 0.0 <= self.val_fraction < 1.0:
            raise InputError(f"--val-fraction must lie in [0, 1), got {self.val_fraction}")
        if not (math.isfinite(self.waypoint_power) and self.waypoint_power >= 0):
            raise InputError(f"--waypoint-power must be a number >= 0, got {self.waypoint_power}")
        if not (math.isfinite(self.stand_loss) and self.stand_loss >= 0):
            raise InputError(f"--stand-loss must be a number >= 0, got {self.stand_loss}")
        if not 0.0 <= self.aug_prob <= 1.0:
            raise InputError(f"--aug-prob must lie in [0, 1], got {self.aug_prob}")
        if self.lr <= 0:
            raise InputError(f"--lr must be positive, got {self.lr}")
        if self.encoder not in ENCODERS:
            raise InputError(f"--encoder must be one of {', '.join(ENCODERS)}, got {self.encoder!r}")
        if self.accel not in ACCEL:
            raise InputError(f"--accel must be one of {', '.join(ACCEL)}, got {self.accel!r}")
        if any(not math.isfinite(m) or m <= 0 for m in self.snapshots):
            raise InputError(f"--snapshots: minutes must be positive numbers, got {self.snapshots}")
        if self.clip_weights is not None and self.encoder != "vit":
            raise InputError(
                f"{self.clip_weights}: CLIP weights load into the ViT encoder, not --encoder {self.encoder}"
            )

    def to_dict(self) -> dict:
        return {k: str(v) if isinstance(v, Path) else v for k, v in asdict(self).items()}


def learning_rate(step: int, total: int, cfg: TrainConfig) -> float:
    """Linear warm-up over `warmup` steps (at most a tenth of the run), then a cosine decay to min_lr."""
    warmup = min(cfg.warmup, total // 10)
    if step < warmup:
        return cfg.lr * (step + 1) / warmup
    progress = (step - warmup) / max(1, total - warmup)
    return cfg.min_lr + 0.5 * (cfg.lr - cfg.min_lr) * (1.0 + math.cos(math.pi * min(progress, 1.0)))


def train(cfg: TrainConfig) -> dict:
    """Train to `cfg.steps` (or `cfg.epochs`) and return the final metrics."""
    ranks = init_distributed()
    device = pick_device(cfg.device, ranks)
    _set_threads(cfg, device)
    mcfg, dcfg = _configs(cfg)
    store = Checkpoints(cfg.out, cfg.keep)
    resumed = store.read_latest(mcfg) if cfg.resume else None  # refused before RUN is touched
    if resumed is None and store.latest.exists():
        raise InputError(
            f"{store.latest}: a run is already there (pass --resume to continue it, or another --out)"
        )
    data = TrainData.load(cfg, ranks)
    model, optimizer = _build_model(cfg, mcfg, device)
    progress = Progress() if resumed is None else store.restore(resumed, model, optimizer, data.sampler)
    del resumed  # a base-size checkpoint is gigabytes
    net = model
    if ranks.world > 1:
        ids = [ranks.local] if device.type == "cuda" else None
        net = torch.nn.parallel.DistributedDataParallel(model, device_ids=ids)
    loader, val_loader = data.loaders(cfg, dcfg, device, ranks)
    if ranks.main:
        _announce(cfg, mcfg, model, data, device)
    configs = {"model_config": mcfg.to_dict(), "dataset_config": asdict(dcfg), "train_config": cfg.to_dict()}
    log = MetricsLog(cfg.out, progress.step) if ranks.main else None
    run = Run(cfg, ranks, device, data, model, optimizer, store, progress, val_loader, configs, log)
    rows_log, bar = _rows_log(cfg, ranks), _progress(cfg, ranks, data.total, progress.step)
    window, metrics = LossWindow(), {}
    model.train()
    while progress.step < data.total:
        epoch = data.sampler.epoch
        for batch in loader:
            rows = batch.pop("row")
            lr = learning_rate(progress.step, data.total, cfg)
            window.add(_step(net, optimizer, batch, lr, cfg.grad_clip, device, run.autocast))
            data.sampler.advance(data.per_step)
            progress.step += 1
            if rows_log is not None:
                rows_log.writelines(f"{progress.step} {int(r)}\n" for r in rows)
            if bar is not None:
                bar.update(1)
            if run.row_due():  # the only steps that read anything back from the device
                metrics = run.row(window, epoch, lr)
                if bar is not None:
                    bar.set_postfix(
                        loss=f"{metrics['loss']:.3f}", samples_s=f"{metrics['samples_per_s']:.0f}"
                    )
            if progress.step == data.total:
                break
        else:
            data.sampler.set_epoch(epoch + 1)  # the epoch's last partial batch is dropped
    for opened in (bar, rows_log, run.log):
        if opened is not None:
            opened.close()
    if run.log is not None and metrics:  # a resume of a finished run trains nothing, keeps its record
        atomic.write_text(cfg.out / "train.json", json.dumps(metrics, indent=1))
    close_distributed(ranks)
    return metrics


@dataclass
class Run:
    """One run as it trains: what `train` builds, and what a row of the record reads and writes."""

    cfg: TrainConfig
    ranks: Ranks
    device: torch.device
    data: TrainData
    model: CarLLaVA
    optimizer: torch.optim.Optimizer
    store: Checkpoints
    progress: Progress
    val_loader: DataLoader | None  # this rank's share of the validation frames
    configs: dict  # the model, dataset and train configurations, as checkpoints hold them
    log: MetricsLog | None  # rank 0's
    autocast: torch.autocast = field(init=False)
    snapshots: list[float] = field(init=False)  # minutes of training still to snapshot
    clock: float = field(init=False)  # perf_counter at the run's first step, a resume's gap left out

    def __post_init__(self) -> None:
        self.autocast = torch.autocast("cuda", dtype=torch.bfloat16, enabled=self.device.type == "cuda")
        # Training time runs on across a resume (kept in the checkpoint): snapshots passed stay.
        self.snapshots = sorted(m for m in self.cfg.snapshots if 60.0 * m > self.progress.train_seconds)
        self.clock = time.perf_counter() - self.progress.train_seconds

    def row_due(self) -> bool:
        """Whether this step ends a row: every log_every steps, at validations, checkpoints and the
        end (checkpoints fall on rows, so a resumed run's rows are the uninterrupted run's)."""
        step, cfg = self.progress.step, self.cfg
        return step == self.data.total or any(
            step % n == 0 for n in (cfg.log_every, cfg.val_every, cfg.checkpoint_every)
        )

    def row(self, window: LossWindow, epoch: int, lr: float) -> dict:
        """Close the window into a row of metrics (validated where due), write it, and the
        checkpoints it is due (rank 0)."""
        step, cfg, progress = self.progress.step, self.cfg, self.progress
        metrics = {"step": step, "epoch": epoch, "lr": lr}
        metrics |= window.close(self.ranks, time.perf_counter() - self.clock, self.data.per_step)
        progress.train_seconds = metrics["train_seconds"]
        validating = bool(self.data.val_rows) and (step % cfg.val_every == 0 or step == self.data.total)
        if validating:
            metrics |= validate(self.model, self.val_loader, self.device, self.autocast, self.ranks)
            self.model.train()
        best = validating and metrics["val_loss"] < progress.best_val_loss
        if best:
            progress.best_val_loss = metrics["val_loss"]
        due = []
        while self.snapshots and progress.train_seconds >= 60.0 * self.snapshots[0]:
            due.append(self.snapshots.pop(0))
        regular = step % cfg.checkpoint_every == 0 or step == self.data.total
        if self.log is not None:
            self.log.write(metrics)
            if regular or best or due:
                state = training_state(
                    self.model, self.optimizer, self.data.sampler, progress, self.configs, self.data.facts
                )
                self.store.save(state, regular=regular, best=best, snapshots=tuple(due))
        return metrics


def _step(net, optimizer, batch: dict, lr: float, grad_clip: float, device: torch.device, autocast) -> dict:
    """One optimiser step on a batch; its losses, still on the device."""
    batch = {k: v.to(device, non_blocking=True) for k, v in batch.items()}
    for group in optimizer.param_groups:
        group["lr"] = lr
    with autocast:
        out = net(batch)
    optimizer.zero_grad(set_to_none=True)
    out["loss"].backward()
    torch.nn.utils.clip_grad_norm_(net.parameters(), grad_clip)
    optimizer.step()
    return out


def _set_threads(cfg: TrainConfig, device: torch.device) -> None:
    if device.type == "cpu":
        torch.set_num_threads(cpu_threads(cfg.workers))
    if cfg.workers > 0:
        # A forked loader worker that touches OpenCV's thread pool (worker_init_fn sets it to one
        # thread) waits for ever on the parent's pool threads, which do not exist in the child, once
        # that pool has run here (the demo renders and writes video before it trains). One thread
        # here stops the pool before the fork.
        cv2.setNumThreads(1)


def _configs(cfg: TrainConfig) -> tuple[ModelConfig, DatasetConfig]:
    mcfg = model_config(
        cfg.model,
        encoder=cfg.encoder,
        configuration=cfg.configuration,
        path_loss=cfg.path_loss,
        horizon_weighting=cfg.horizon_weighting,
        waypoint_power=cfg.waypoint_power,
        stand_loss=cfg.stand_loss,
        **ACCEL[cfg.accel],
    )
    dcfg = DatasetConfig(
        camera=cfg.camera,
        aug_prob=cfg.aug_prob,
        previous_frame=mcfg.configuration == "C1T2",
        rear=mcfg.configuration == "C2T1",
        equalize_night=cfg.equalize_night,
        threads=cfg.loader_threads,
        seed=cfg.seed,
        open_shards=cfg.open_shards,
    )
    return mcfg, dcfg


def _build_model(cfg: TrainConfig, mcfg: ModelConfig, device: torch.device):
    model = build_model(mcfg, seed=cfg.seed)
    if cfg.clip_weights is not None:
        from model.clip import load_clip_vision

        load_clip_vision(model.vit, cfg.clip_weights)
    model.to(device)
    optimizer = torch.optim.AdamW(
        model.parameter_groups(cfg.weight_decay), lr=cfg.lr, betas=(0.9, 0.95), fused=device.type == "cuda"
    )
    return model, optimizer


def _announce(cfg: TrainConfig, mcfg: ModelConfig, model: CarLLaVA, data: TrainData, device) -> None:
    """RUN/config.json and the run's first lines."""
    cfg.out.mkdir(parents=True, exist_ok=True)
    atomic.write_text(
        cfg.out / "config.json", json.dumps({"train": cfg.to_dict(), "model": mcfg.to_dict()}, indent=1)
    )
    print(f"  model {cfg.model}: {count_parameters(model) / 1e6:.2f}M parameters; {describe(mcfg)}")
    print(
        f"  {len(data.table)} frames, {len(data.held_out)} held-out routes ({len(data.val_rows)} validation"
        f" frames); {data.sampler.epoch_size} draws per epoch, {data.sampler.epoch_size // data.per_step}"
        f" steps of {data.per_step}; {data.total} steps on {device}"
    )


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
