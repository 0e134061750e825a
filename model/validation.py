"""Validation: which routes are held out, which of their frames validate, and the pass over them.

A stable share of the routes (by a hash of their ids) never trains. At most `val_samples` of their
usable frames validate, evenly spaced, the same every run; under DDP each rank takes every
world-th of them and the sums are added across ranks, so a validation costs the same wall time on
any number of ranks and gives the same figures as on one.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pyarrow as pa
import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader

from datagen.shards.labels import WAYPOINT_DT
from model.distributed import Ranks, sum_across_ranks
from model.model import CarLLaVA, straight_on

HORIZONS = (1, 2)  # seconds ahead at which the errors are read
# What validate returns, in the order the ranks add them up.
VAL_KEYS = (
    "val_loss",
    *(
        f"val_{what}_l2_{s}s"
        for s in HORIZONS
        for what in ("waypoint", "constant_speed", "constant_accel", "path")
    ),
)


def held_out_routes(route_ids: list[str], fraction: float) -> set[str]:
    """The routes kept for validation: the `fraction` of routes whose id hashes lowest (stable across
    runs, machines and index rebuilds; none when there are fewer than two routes)."""
    routes = sorted(set(route_ids))
    count = min(len(routes) - 1, math.ceil(fraction * len(routes))) if fraction > 0 else 0
    ranked = sorted(routes, key=lambda r: hashlib.sha1(r.encode()).hexdigest())
    return set(ranked[: max(0, count)])


def validation_rows(table: pa.Table, in_val: np.ndarray, limit: int) -> list[int]:
    """Up to `limit` usable frames of the held-out routes, evenly spaced (the same every run)."""
    rows = np.flatnonzero(in_val & table.column("usable").to_numpy(zero_copy_only=False))
    if len(rows) > limit:
        rows = rows[np.linspace(0, len(rows) - 1, limit).round().astype(int)]
    return rows.tolist()


@torch.no_grad()
def validate(
    model: CarLLaVA, loader: DataLoader | None, device: torch.device, autocast, ranks: Ranks
) -> dict[str, float]:
    """Loss and L2 errors on the held-out frames (this rank's share in `loader`, None where it has
    none), added up across ranks: waypoints at 1 s and 2 s, and the path at the distances the expert
    drove in 1 s and 2 s (so the path error is read where the car will be). Beside them the waypoint
    errors of two guesses that need no image, as the floor a model must beat: driving straight on
    at constant speed, and at the measured constant acceleration. The model is left in eval mode."""
    model.eval()
    sums = torch.zeros(len(VAL_KEYS) + 1, dtype=torch.float64, device=device)  # the last: frames
    for batch in loader if loader is not None else ():
        batch = {k: v.to(device) for k, v in batch.items() if k != "row"}
        with autocast:
            out = model(batch)
        frames = torch.tensor(len(batch["image"]), dtype=torch.float64, device=device)
        sums += torch.stack([*_errors(out, batch).values(), frames])
    *total, frames = sum_across_ranks(sums, ranks).tolist()
    return {key: value / frames for key, value in zip(VAL_KEYS, total, strict=True)}


def _errors(out: dict[str, torch.Tensor], batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A batch's summed errors by VAL_KEYS (on the device: read back once per validation)."""
    wp, true_wp = out["waypoints"].float(), batch["waypoints"].float()
    speed, accel = batch["speed"].float(), batch["accel"].float()
    errors = {"val_loss": out["loss"].double() * len(wp)}
    for seconds in HORIZONS:
        k = round(seconds / WAYPOINT_DT) - 1
        errors[f"val_waypoint_l2_{seconds}s"] = (wp[:, k] - true_wp[:, k]).norm(dim=-1).sum()
        for name, a in (("speed", torch.zeros_like(accel)), ("accel", accel)):
            guess = F.pad(straight_on(speed, a, seconds).unsqueeze(-1), (0, 1)) - true_wp[:, k]
            errors[f"val_constant_{name}_l2_{seconds}s"] = guess.norm(dim=-1).sum()
        distance = _arc_length(true_wp[:, : k + 1])
        error = _point_at(out["path"].float(), distance) - _point_at(batch["path"].float(), distance)
        errors[f"val_path_l2_{seconds}s"] = error.norm(dim=-1).sum()
    return {key: errors[key].double() for key in VAL_KEYS}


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
