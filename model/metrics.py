"""A run's record: RUN/metrics.csv and TensorBoard scalars, one row per logged step, and the window
of losses summed on the device between two rows.

The trainer never reads a loss back per step: each step's losses are added on the device (an
asynchronous add), and every `log_every` steps (and at every validation, checkpoint and the end)
one all-reduce and one copy to the host turn the window into a row of means. On a GPU a per-step
`.tolist()` stalls the queue of kernels every step; here it stalls once a row.
"""

from __future__ import annotations

import csv
import time
from pathlib import Path

import torch

from model.distributed import Ranks, mean_across_ranks

METRICS = (
    "step",
    "epoch",
    "lr",
    "loss",
    "loss_path",
    "loss_waypoints",
    "loss_stand",
    "samples_per_s",
    "train_seconds",
    "val_loss",
    "val_waypoint_l2_1s",
    "val_waypoint_l2_2s",
    "val_path_l2_1s",
    "val_path_l2_2s",
)
LOSSES = ("loss", "loss_path", "loss_waypoints", "loss_stand")  # the last 0 without the stand head


class LossWindow:
    """The LOSSES of the steps since the last row, summed where they were computed."""

    def __init__(self) -> None:
        self.sums: torch.Tensor | None = None
        self.steps = 0
        self.started = time.perf_counter()

    def add(self, out: dict[str, torch.Tensor]) -> None:
        zero = torch.zeros((), device=out["loss"].device)
        losses = torch.stack([out.get(name, zero).detach().float() for name in LOSSES])
        self.sums = losses if self.sums is None else self.sums.add_(losses)
        self.steps += 1

    def close(self, ranks: Ranks, train_seconds: float, samples_per_step: int) -> dict[str, float]:
        """The window's mean losses over its steps and the ranks, the ranks' mean training time
        (every rank then takes the same time-based decisions), its samples/s; a new window starts."""
        assert self.sums is not None, "a row needs at least one step"
        seconds = torch.tensor([train_seconds], dtype=torch.float64, device=self.sums.device)
        values = torch.cat([self.sums.double() / self.steps, seconds])
        *losses, seconds = mean_across_ranks(values, ranks)
        now = time.perf_counter()
        row = dict(zip(LOSSES, losses, strict=True))
        row |= {"samples_per_s": samples_per_step * self.steps / max(now - self.started, 1e-9)}
        row |= {"train_seconds": seconds}  # since the run's first step, a resume's gap left out
        self.sums, self.steps, self.started = None, 0, now
        return row


class MetricsLog:
    """RUN/metrics.csv and TensorBoard scalars; on resume, rows past the checkpoint's step (written
    after it, then lost with the crash) are dropped first."""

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
        self.file.flush()
        self.tb = SummaryWriter(str(out / "tb"), purge_step=step + 1 if step else None)

    def write(self, metrics: dict) -> None:
        self.csv.writerow(metrics)
        self.file.flush()  # another shell tails the file; a row is written every log_every steps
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
