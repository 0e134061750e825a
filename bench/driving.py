"""What the driving benches share: a dataset made through the `drivebuckets` command as a user
would make it (train and eval routes, the expert's collection, the index), and closed-loop
evaluation of an agent on the eval routes. Each step is skipped when its output is already there,
so an interrupted bench rerun with the same --out finishes the rest.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from cli.main import main as drivebuckets
from datagen.validate import finite_float


def run(command: list[str]) -> None:
    """One `drivebuckets` command; a failure ends the bench with the command line."""
    started = time.perf_counter()
    if drivebuckets(command) != 0:
        raise SystemExit(f"failed: drivebuckets {' '.join(command)}")
    print(f"  ({time.perf_counter() - started:.0f} s: drivebuckets {' '.join(command[:2])})", flush=True)


def prepare(out: Path, per_scenario: int, eval_per_scenario: int, workers: int) -> tuple[Path, Path]:
    """(index, eval routes folder) of a dataset of `per_scenario` train routes per scenario type,
    collected by the expert, and `eval_per_scenario` eval routes per type on the eval maps."""
    for split, n in (("train", per_scenario), ("eval", eval_per_scenario)):
        folder = out / "routes" / split
        if not folder.exists():
            flags = ["--per-scenario", str(n), "--split", split, "--scenarios", "core"]
            run(["datagen", "routes", "--out", str(folder), *flags])
    data = out / "data"
    run(["datagen", "collect", str(out / "routes" / "train"), "--out", str(data), "--workers", str(workers)])
    if not (data / "index.parquet").exists():
        run(["buckets", "build", str(data)])
    return data / "index.parquet", out / "routes" / "eval"


def train(index: Path, folder: Path, flags: list[str]) -> None:
    """A training run into `folder` (resumed where a checkpoint is, skipped when finished)."""
    if (folder / "train.json").exists():
        return
    resume = ["--resume"] if (folder / "checkpoint.pt").exists() else []
    run(["train", "--index", str(index), "--out", str(folder), *resume, *flags])


def creep_seconds(text: str) -> float:
    """argparse's type for a bench's --creep: refused as it is parsed (exit 2), not by the first
    `drivebuckets eval`, after the collection and the trainings."""
    value = finite_float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative number of seconds, got {text!r}")
    return value


def drives(creep: float | None) -> dict[str, tuple[str, ...]]:
    """The ways to drive a checkpoint, named by their suffix: as it is ("") and, when `creep` is
    given, with the creep rule after `creep` s stopped (" + creep")."""
    return {"": ()} | ({" + creep": ("--creep", f"{creep:g}")} if creep is not None else {})


def evaluate(routes: Path, agent: str, out: Path, workers: int, flags: tuple[str, ...] = ()) -> dict:
    """The summary of `drivebuckets eval` of `agent` (expert, naive or a checkpoint) on `routes`."""
    run(["eval", str(routes), "--agent", agent, "--out", str(out), "--workers", str(workers), *flags])
    return json.loads((out / "summary.json").read_text())
