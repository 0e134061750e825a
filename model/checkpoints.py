"""A run's checkpoints: what they hold, where they go, which are kept, and loading one back.

RUN/checkpoint.pt is always the latest (what `--resume` continues and `eval --agent` drives);
RUN/checkpoint-step<N>.pt are the `keep` most recent ones, so an earlier point of the run can be
picked; RUN/checkpoint-best.pt the one of the lowest validation loss so far; and
RUN/checkpoint-<M>min.pt the snapshots after M minutes of training. A checkpoint is written once,
synced, under a temporary name, and every name it gets is a hard link to that file made by an
atomic rename (a copy where the file system has no hard links): no file is ever seen half written,
and a base-size checkpoint (model and AdamW state, ~4 GB) is not written twice. Only rank 0
writes, and no rank waits for it: the others go on to the next step's gradient all-reduce.
"""

from __future__ import annotations

import math
import os
import random
import re
import shutil
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import torch

from datagen import atomic
from datagen.errors import InputError, describe_error
from model.model import CarLLaVA, ModelConfig

CHECKPOINT = "checkpoint.pt"
BEST = "checkpoint-best.pt"
_STEP = re.compile(r"checkpoint-step(\d+)\.pt")
# What a run's checkpoint must hold to be resumed (training_state writes them all).
RESUME_KEYS = ("step", "model", "optimizer", "sampler", "rng", "model_config")


@dataclass
class Progress:
    """Where a run stands, besides its model, optimiser and sampler: what a resume restores."""

    step: int = 0
    train_seconds: float = 0.0  # of training since the run's first step, a resume's gap left out
    best_val_loss: float = math.inf


def training_state(model, optimizer, sampler, progress: Progress, configs: dict, data: dict) -> dict:
    """Everything a checkpoint holds: the model, the optimiser, the sampler's position, the random
    state, the progress, and every configuration needed to rebuild the model and see what it saw
    (`configs`: model_config, dataset_config, train_config as dicts; `data`: the shards' camera)."""
    return {
        "step": progress.step,
        "train_seconds": progress.train_seconds,
        "best_val_loss": progress.best_val_loss,
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "sampler": sampler.state_dict(),
        "rng": {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()},
        **configs,
        "data": data,
    }


class Checkpoints:
    def __init__(self, out: Path, keep: int) -> None:
        self.out, self.keep = out, keep
        self.latest = out / CHECKPOINT
        self.best = out / BEST

    def step_path(self, step: int) -> Path:
        return self.out / f"checkpoint-step{step:08d}.pt"

    def steps(self) -> list[Path]:
        """The step checkpoints on disk, oldest first."""
        found = [
            (int(m[1]), p) for p in self.out.glob("checkpoint-step*.pt") if (m := _STEP.fullmatch(p.name))
        ]
        return [p for _, p in sorted(found)]

    def save(self, state: dict, *, regular: bool, best: bool, snapshots: tuple[float, ...] = ()) -> None:
        """Write `state` once under every name it earns: the latest and a step checkpoint
        (`regular`), the best, snapshots (minutes); then drop step checkpoints past `keep`."""
        names = []
        if regular:
            names += [self.step_path(state["step"])] if self.keep else []
            names.append(self.latest)
        if best:
            names.append(self.best)
        names += [self.out / f"checkpoint-{m:g}min.pt" for m in snapshots]
        if not names:
            return
        self.out.mkdir(parents=True, exist_ok=True)
        written = atomic.temporary(self.out / f"checkpoint-{state['step']}.pt")
        with open(written, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())  # whole on disk before any name points at it
        for name in names:
            _link(written, name)
        written.unlink()
        for old in self.steps()[: -self.keep or None] if regular else ():
            old.unlink()

    def read_latest(self, mcfg: ModelConfig) -> dict:
        """The state to resume from, read and checked before anything of the run is built (a broken
        checkpoint is refused with RUN as it was)."""
        if not self.latest.is_file():
            raise InputError(f"{self.latest}: no checkpoint to resume from")
        state = read_checkpoint(self.latest, RESUME_KEYS)
        if state["model_config"] != mcfg.to_dict():
            raise InputError(f"{self.latest}: the checkpoint's model configuration differs from this run's")
        return state

    def restore(self, state: dict, model: CarLLaVA, optimizer, sampler) -> Progress:
        """Continue the run from `state` (read_latest's), in place: the model, the optimiser, the
        sampler's position and the random state; where the run stood."""
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        try:
            sampler.load_state_dict(state["sampler"])
        except ValueError as exc:
            raise InputError(f"{self.latest}: {exc} (was the index rebuilt?)") from None
        torch.set_rng_state(state["rng"]["torch"])
        np.random.set_state(state["rng"]["numpy"])
        random.setstate(state["rng"]["python"])
        return Progress(
            step=int(state["step"]),
            train_seconds=float(state.get("train_seconds", 0.0)),  # older checkpoints lack these two
            best_val_loss=float(state.get("best_val_loss", math.inf)),
        )


def _link(written: Path, name: Path) -> None:
    """`name` made another name of `written`, atomically."""
    tmp = atomic.temporary(name)
    tmp.unlink(missing_ok=True)
    try:
        os.link(written, tmp)
    except OSError:  # no hard links on this file system
        shutil.copyfile(written, tmp)
    os.replace(tmp, name)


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
    """A trained model from a checkpoint (RUN/checkpoint.pt or any other of the run's), in eval
    mode, and the checkpoint's configurations."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such checkpoint")
    state = read_checkpoint(path, ("model", "model_config"))
    try:
        known = {f.name for f in fields(ModelConfig)}
        # checkpoints from before these fields existed: the speed prior, the acceleration input and
        # its queries, the image positions, the acceleration prior, the fixed measurement scales,
        # the waypoints' own horizon weighting, the stand head
        stored = {
            "speed_prior": False,
            "accel_input": False,
            "accel_queries": False,
            "image_positions": False,
            "accel_prior": False,
            "fixed_scales": False,
            "waypoint_power": 1.0,
            "stand_loss": 0.0,
            **state["model_config"],
        }
        mcfg = ModelConfig(**{k: v for k, v in stored.items() if k in known})
    except Exception as exc:  # a file that is not one of our checkpoints
        raise InputError(f"{path}: not a drivebuckets checkpoint ({describe_error(exc)})") from None
    model = CarLLaVA(mcfg)
    model.load_state_dict(state["model"])
    return model.to(device).eval(), state
