"""Does a standing model know when to go? A trained model's desired speed on the standing frames of an
index, against what the expert did, by what the expert was slowing for.

A learned agent stops where the speed its waypoints imply (model/model.py's `desired_speed`) is
under STOP_BELOW; a standing car that predicts it stays sees the same scene and predicts the same
again, so a route it starts on standing can end at RC 0. This reads the model on every standing
usable frame (under 0.5 m/s) of the held-out routes (and a sample of the training routes), through
the front camera as the agent sees it, and prints how often the expert's labels say "go now" (their
own desired speed at or over STOP_BELOW), how often the model's do, and the mean desired speed of
each, overall, at the routes' first frames and by the labels' leading type, and the travel to the
last waypoint, where a start shows first (a waypoint weighting that makes the far points cheap
hides it there too). A model that cannot tell a start from a wait predicts about the same speed on
both, and whether that clears the stop rule decides whether it drives off anywhere. With a stand
head (model/model.py) it also prints how often the head says go, and how often the agent then
drives off (the waypoints' speed over the rule, or the head's go). Needs a run of
`drivebuckets train` and its index; minutes on 2 cores. Not part of `make bench`.

    python bench/standing.py demo_out/run/checkpoint.pt demo_out/data/index.parquet
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from buckets.definitions import Thresholds
from buckets.index import data_root
from datagen.errors import InputError
from model.checkpoints import load_model
from model.dataset import DatasetConfig, ShardDataset, collate
from model.model import STOP_BELOW, desired_speed, says_stand
from model.train_data import read_index
from model.validation import held_out_routes

STANDING = Thresholds().start_speed  # m/s: standing, as the start bucket reads it


@dataclass(frozen=True)
class Readings:
    """Per standing frame, the model's and the labels' desired speed (m/s) and travel to the last
    waypoint (m): a start from rest shows in the far waypoints (metres at 2.5 s) long before the
    near ones the speed is read from (centimetres at 0.25 s)."""

    model_speed: np.ndarray
    label_speed: np.ndarray
    model_travel: np.ndarray
    label_travel: np.ndarray
    head_goes: np.ndarray | None  # the stand head says "go" (None: a model without the head)


@torch.no_grad()
def read(model, dataset: ShardDataset, rows: np.ndarray, batch: int = 64) -> Readings:
    """The model's and the labels' readings on `rows`."""
    predicted, labelled, goes = [], [], []
    for start in range(0, len(rows), batch):
        samples = collate([dataset[int(r)] for r in rows[start : start + batch]])
        samples.pop("row")
        out = model(samples)
        predicted.append(out["waypoints"].numpy())
        labelled.append(samples["waypoints"].numpy())
        if "stand" in out:
            goes.append(~says_stand(out["stand"].numpy()))
    ours, theirs = np.concatenate(predicted), np.concatenate(labelled)
    return Readings(
        *(desired_speed(waypoints) for waypoints in (ours, theirs)),
        *(np.hypot(*waypoints[:, -1].T) for waypoints in (ours, theirs)),
        np.concatenate(goes) if goes else None,
    )


def report(title: str, r: Readings, horizon: float, groups: dict[str, np.ndarray]) -> None:
    go, goes = r.label_speed >= STOP_BELOW, r.model_speed >= STOP_BELOW
    print(
        f"{title}: {len(go)} standing frames, the expert goes now on {go.mean():.1%}, "
        f"the model on {goes.mean():.1%}"
    )
    print(
        f"  the model's desired speed where the expert goes {r.model_speed[go].mean():.2f} m/s, "
        f"where it stays {r.model_speed[~go].mean():.2f} m/s (stop rule: under {STOP_BELOW} m/s)"
    )
    print(
        f"  its travel at {horizon:g} s where the expert goes {r.model_travel[go].mean():.2f} m "
        f"(the expert's {r.label_travel[go].mean():.2f} m), "
        f"where it stays {r.model_travel[~go].mean():.2f} m (the expert's {r.label_travel[~go].mean():.2f} m)"
    )
    if r.head_goes is not None:
        drives = goes | r.head_goes  # what the agent does: the stand head overrules the stop rule
        print(
            f"  its stand head says go where the expert goes on {r.head_goes[go].mean():.1%}, where it "
            f"stays on {r.head_goes[~go].mean():.1%}; the agent drives off on {drives[go].mean():.1%} "
            f"and {drives[~go].mean():.1%}"
        )
    for name, member in groups.items():
        if member.any():
            print(
                f"  {name:<22} {int(member.sum()):>5} frames: expert goes {go[member].mean():6.1%}, "
                f"model {goes[member].mean():6.1%} (its speed {r.model_speed[member].mean():.2f} m/s, "
                f"travel at {horizon:g} s {r.model_travel[member].mean():.2f} m)"
                + ("" if r.head_goes is None else f", head go {r.head_goes[member].mean():6.1%}")
            )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("index", type=Path)
    parser.add_argument(
        "--train-sample", type=int, default=1500, help="standing frames of the training routes"
    )
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    try:  # a missing or foreign checkpoint, index or shard: one line, as the CLI says it
        model, state = load_model(args.checkpoint)
        table = read_index(args.index, features=True)
        dataset = ShardDataset(table, data_root(table, args.index), DatasetConfig(camera="front"))
    except InputError as exc:
        print("error:", " ".join(str(exc).split("\n")), file=sys.stderr)
        return 2
    fraction = state["train_config"]["val_fraction"]
    routes = np.asarray(table.column("route_id").to_pylist())
    held_out = np.isin(routes, sorted(held_out_routes(routes.tolist(), fraction)))
    standing = table.column("usable").to_numpy(zero_copy_only=False) & (
        table.column("speed").to_numpy() < STANDING
    )
    leading = np.asarray(table.column("leading_type").to_pylist())
    first = table.column("frame").to_numpy() < round(float(state["data"]["fps"]))  # a route's first second
    horizon = model.cfg.waypoints * model.cfg.waypoint_dt
    rng = np.random.default_rng(0)
    for title, split in (("held-out routes", held_out), ("training routes", ~held_out)):
        rows = np.flatnonzero(standing & split)
        if title.startswith("training") and len(rows) > args.train_sample:
            rows = np.sort(rng.choice(rows, args.train_sample, replace=False))
        if len(rows) == 0:
            print(f"{title}: no standing frames")
            continue
        groups = {"a route's first second": first[rows]}
        groups |= {f"leading {kind}": leading[rows] == kind for kind in sorted(set(leading[rows]))}
        report(title, read(model, dataset, rows), horizon, groups)
    return 0


if __name__ == "__main__":
    sys.exit(main())
