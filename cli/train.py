"""`drivebuckets train`: the arguments to a TrainConfig, the run, a closing summary."""

from __future__ import annotations

import argparse
from pathlib import Path

from datagen.validate import finite_float, output_folder
from model.model import ACCEL, CONFIGURATIONS, ENCODERS, SIZES, ModelConfig
from model.shard_cache import DEFAULT_CAP


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--index", type=Path, required=True, help="the Parquet index of `buckets build`")
    parser.add_argument(
        "--out",
        type=output_folder,
        required=True,
        help="RUN folder: checkpoint.pt (and -step<N>, -best), metrics.csv, tb/, samples.npy",
    )
    parser.add_argument(
        "--data", type=Path, help="the DATA folder of the shards (default: the one the index records)"
    )
    parser.add_argument("--model", choices=sorted(SIZES), default="tiny")
    parser.add_argument(
        "--encoder",
        choices=ENCODERS,
        default="vit",
        help="vit: CLIP-shaped ViT per tile (the paper's); cnn: a small ResNet over the whole image",
    )
    parser.add_argument(
        "--configuration",
        choices=CONFIGURATIONS,
        default="C1T1",
        help="C1T1 front view; C1T2 also the previous frame; C2T1 also the rear view",
    )
    length = parser.add_mutually_exclusive_group()
    length.add_argument("--steps", type=int, help="optimiser steps in all")
    length.add_argument("--epochs", type=finite_float, help="bucket-sampler epochs in all (default 10)")
    parser.add_argument("--batch-size", type=int, default=16, help="per rank")
    parser.add_argument("--lr", type=finite_float, default=3e-4)
    parser.add_argument("--warmup", type=int, default=100, help="warm-up steps")
    parser.add_argument("--workers", type=int, default=2, help="DataLoader worker processes per rank")
    parser.add_argument(
        "--loader-threads",
        type=int,
        default=1,
        help="threads decoding each batch (in each worker, or in the rank)",
    )
    parser.add_argument(
        "--open-shards",
        type=int,
        default=DEFAULT_CAP,
        metavar="N",
        help="shards each loader process keeps open (memory-mapped), least recently used out",
    )
    parser.add_argument("--checkpoint-every", type=int, default=500, metavar="N")
    parser.add_argument(
        "--keep",
        type=int,
        default=3,
        metavar="K",
        help="keep the K most recent checkpoints as RUN/checkpoint-step<N>.pt (besides RUN/checkpoint.pt,"
        " the latest, and RUN/checkpoint-best.pt, the lowest validation loss)",
    )
    parser.add_argument(
        "--log-every",
        type=int,
        default=10,
        metavar="N",
        help="a metrics row every N steps, their losses averaged (read back from the device once a row)",
    )
    parser.add_argument(
        "--snapshots",
        type=_minutes,
        default=(),
        metavar="M,M,...",
        help="also keep RUN/checkpoint-<M>min.pt after M minutes of training (a learning curve)",
    )
    parser.add_argument("--val-every", type=int, default=500, metavar="N")
    parser.add_argument("--val-fraction", type=finite_float, default=0.1, help="share of routes held out")
    parser.add_argument("--sampling", choices=("buckets", "uniform"), default="buckets")
    parser.add_argument("--buckets", type=Path, help="other bucket thresholds and weights (TOML)")
    parser.add_argument("--camera", choices=("front", "augmented", "mixed"), default="mixed")
    parser.add_argument(
        "--aug-prob",
        type=finite_float,
        default=0.5,
        help="--camera mixed: the share of draws seen through the shifted camera",
    )
    parser.add_argument(
        "--path-loss", type=finite_float, default=1.0, help="weight of the path loss (0: waypoints only)"
    )
    parser.add_argument(
        "--accel",
        choices=tuple(ACCEL),
        default="token",
        help="the ego's acceleration: beside the speed (token), not read (none), or also added to every"
        " waypoint query (queries: bench/recipe.py --study ego-state)",
    )
    parser.add_argument(
        "--no-horizon-weighting",
        dest="horizon_weighting",
        action="store_false",
        help="plain MSE over all points (default: path point k's error weighs 1/k, waypoint k's 1/k**P)",
    )
    parser.add_argument(
        "--waypoint-power",
        type=finite_float,
        default=2.0,
        metavar="P",
        help="waypoint k's squared error weighs 1/k**P (the path's 1/k; 1 weighs them alike)",
    )
    parser.add_argument(
        "--stand-loss",
        type=finite_float,
        default=ModelConfig.stand_loss,
        metavar="W",
        help="weight of the stand head (does the expert stand now, from the images alone; the agent"
        " starts where it says no); 0: no head",
    )
    parser.add_argument("--equalize-night", action="store_true", help="histogram-equalise night images")
    parser.add_argument("--clip-weights", type=Path, help="pretrained CLIP vision weights (a local file)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    parser.add_argument("--log-rows", action="store_true", help="write every trained index row per rank")


def _minutes(text: str) -> tuple[float, ...]:
    """The list as numbers; TrainConfig checks that they are positive minutes."""
    try:
        return tuple(float(m) for m in text.split(",") if m.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of minutes: {text!r}") from None


def run(args: argparse.Namespace) -> int:
    from model.train import TrainConfig, train

    cfg = TrainConfig(
        index=args.index,
        out=args.out,
        data=args.data,
        model=args.model,
        encoder=args.encoder,
        configuration=args.configuration,
        steps=args.steps,
        epochs=args.epochs,
        batch_size=args.batch_size,
        lr=args.lr,
        min_lr=args.lr / 10,
        warmup=args.warmup,
        workers=args.workers,
        loader_threads=args.loader_threads,
        open_shards=args.open_shards,
        checkpoint_every=args.checkpoint_every,
        keep=args.keep,
        log_every=args.log_every,
        snapshots=args.snapshots,
        val_every=args.val_every,
        accel=args.accel,
        val_fraction=args.val_fraction,
        sampling=args.sampling,
        buckets=args.buckets,
        camera=args.camera,
        aug_prob=args.aug_prob,
        path_loss=args.path_loss,
        horizon_weighting=args.horizon_weighting,
        waypoint_power=args.waypoint_power,
        stand_loss=args.stand_loss,
        equalize_night=args.equalize_night,
        clip_weights=args.clip_weights,
        seed=args.seed,
        device=args.device,
        resume=args.resume,
        log_rows=args.log_rows,
    )
    metrics = train(cfg)
    if metrics:
        shown = {k: v for k, v in metrics.items() if k.startswith(("loss", "val_"))}
        print("  step", metrics["step"], " ".join(f"{k} {v:.3f}" for k, v in shown.items()))
    print(f"\nWrote {args.out / 'checkpoint.pt'}")
    return 0
