"""The checks that need a CUDA GPU, as one short script: the model's training step in bf16 for tiny,
small and base (bench/train_step.py --device cuda), then a one-GPU torchrun of `drivebuckets
train` (small model, 300 steps, 4 loader workers) on a synthetic dataset of 64 shards written by
bench/scale.py's synthesiser, with its samples/s and the checkpoints it kept. About 4 minutes on
an H100; it prints its figures for the issue's note. Refused in one line (exit status 2) where
torch sees no CUDA device: nothing is measured then.
"""

from __future__ import annotations

import csv
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import torch
from scale import synthesise  # bench/scale.py, this script's neighbour

from buckets.definitions import BucketConfig
from buckets.index import build_index
from cli.report import machine

HERE = Path(__file__).resolve().parent
STEPS = 300


def main() -> None:
    if not torch.cuda.is_available():
        print("bench/gpu.py: no CUDA device here (torch sees none): nothing measured", file=sys.stderr)
        sys.exit(2)
    print(machine())
    print(f"torch {torch.__version__}, CUDA {torch.version.cuda}, {torch.cuda.get_device_name()}")
    step = [sys.executable, str(HERE / "train_step.py"), "--device", "cuda", "--seconds", "5"]
    subprocess.run(step, check=True)
    with tempfile.TemporaryDirectory() as tmp:
        data, run = Path(tmp) / "data", Path(tmp) / "run"
        synthesise(data, shards=64, frames=200)
        build_index(data, data / "index.parquet", BucketConfig())
        command = [
            sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "1",
            "-m", "cli", "train", "--index", str(data / "index.parquet"), "--out", str(run),
            "--model", "small", "--steps", str(STEPS), "--batch-size", "32", "--workers", "4",
            "--device", "cuda", "--log-every", "25", "--checkpoint-every", "100", "--val-every", "100",
            "--keep", "2",
        ]  # fmt: skip
        paths = [str(HERE.parent), os.environ.get("PYTHONPATH", "")]
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(paths)}
        done = subprocess.run(command, env=env, capture_output=True, text=True)
        print("\n".join(done.stdout.splitlines()[-6:]))
        if done.returncode != 0:
            print(done.stderr[-3000:], file=sys.stderr)
            sys.exit(1)
        with open(run / "metrics.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        rate = statistics.median(float(r["samples_per_s"]) for r in rows[len(rows) // 3 :])
        kept = sorted(p.name for p in run.glob("checkpoint*.pt"))
        last = rows[-1]
        print(f"torchrun smoke: {STEPS} steps of the small model, {rate:.0f} samples/s (median, last 2/3)")
        print(f"  final loss {float(last['loss']):.3f}, val_loss {float(last['val_loss']):.3f}; kept {kept}")


if __name__ == "__main__":
    main()
