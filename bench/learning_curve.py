"""Does the data teach driving? One training run of the recipe, driven closed-loop at points along it.

Through the `drivebuckets` command, as a user would run it: train and eval routes (the eval ones on
maps no train route uses), the expert collects the train routes, the index; a short calibration run
measures this machine's training speed, so the real run's step count (and so its cosine schedule)
ends at the last of --minutes; that run keeps a checkpoint after each earlier point. The expert and
every checkpoint then drive the same eval routes (>= 32 by default), with and without the creep rule
when --creep is given. Prints one row per point and, last, the line
`learning curve: model DS(B2D) X at 60 min, expert Y, ratio Z`. Writes OUT/learning_curve.json.
Not part of CI or `make bench`: it takes the minutes it is asked for, plus the driving.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

# bench/driving.py, this script's neighbour
from driving import creep_seconds, drives, evaluate, prepare, train

from cli.report import COLUMNS, machine

CALIBRATION_STEPS = 150


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("learning_curve_out"))
    parser.add_argument("--per-scenario", type=int, default=4, help="train routes per scenario type")
    parser.add_argument("--eval-per-scenario", type=int, default=2, help="eval routes per scenario type")
    parser.add_argument("--minutes", default="5,15,30,60", help="training minutes at which to drive")
    parser.add_argument("--model", default="tiny")
    parser.add_argument("--encoder", default="cnn")
    parser.add_argument(
        "--creep", type=creep_seconds, help="also drive each checkpoint with the creep rule after S s"
    )
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    minutes = sorted(float(m) for m in args.minutes.split(","))
    out: Path = args.out
    print(f"machine: {machine()}", flush=True)
    index, routes = prepare(out, args.per_scenario, args.eval_per_scenario, args.workers)
    flags = ["--model", args.model, "--encoder", args.encoder, "--lr", "1e-3", "--workers", "1"]

    calibration = out / "runs" / "calibration"
    train(index, calibration, [*flags, "--steps", str(CALIBRATION_STEPS), "--val-every", "100000"])
    rate = steps_per_second(calibration)
    steps = max(1, int(rate * 60 * minutes[-1]))
    print(f"  calibration: {rate:.2f} steps/s -> {steps} steps for {minutes[-1]:g} minutes", flush=True)
    run = out / "runs" / "recipe"
    snapshots = ",".join(f"{m:g}" for m in minutes[:-1])
    every = str(max(1, steps // 8))
    train(
        index,
        run,
        [*flags, "--steps", str(steps), "--checkpoint-every", every, "--val-every", every]
        + (["--snapshots", snapshots] if snapshots else []),
    )
    trained = json.loads((run / "train.json").read_text())

    results = {"expert": evaluate(routes, "expert", out / "eval" / "expert", args.workers)}
    for m in minutes:
        checkpoint = run / (f"checkpoint-{m:g}min.pt" if m != minutes[-1] else "checkpoint.pt")
        if not checkpoint.exists():  # the run ended before this point (a slower machine than calibrated)
            print(f"  {checkpoint}: not written, the run ended first", flush=True)
            continue
        for suffix, extra in drives(args.creep).items():
            name = "model" + suffix.replace(" + ", "+")
            folder = out / "eval" / f"{name}-{m:g}min"
            results[f"{name} {m:g} min"] = evaluate(routes, str(checkpoint), folder, args.workers, extra)

    expert = results["expert"]
    print(f"\n  {args.model} {args.encoder}, {steps} steps ({trained['train_seconds'] / 60:.1f} min), "
          f"{expert['routes']} eval routes; machine: {machine()}")  # fmt: skip
    print("  " + f"{'agent':<22}" + "".join(f"{title:>16}" for _, title in COLUMNS))
    for name, summary in results.items():
        print("  " + f"{name:<22}" + "".join(f"{summary[k]:>16.1f}" for k, _ in COLUMNS))
    (out / "learning_curve.json").write_text(
        json.dumps({"args": vars(args) | {"out": str(out)}, "steps": steps, "results": results}, indent=1)
    )
    # The last point is the run's end: its calibrated step count, trained for train_seconds.
    last = results[f"model {minutes[-1]:g} min"]["driving_score_b2d"]
    ratio = last / max(expert["driving_score_b2d"], 1e-9)
    print(
        f"learning curve: model DS(B2D) {last:.1f} at {minutes[-1]:g} min "
        f"({trained['train_seconds'] / 60:.1f} trained), expert {expert['driving_score_b2d']:.1f}, "
        f"ratio {ratio:.2f}"
    )


def steps_per_second(run: Path) -> float:
    """Optimiser steps per second of a finished run, past its first tenth (start-up left out)."""
    with open(run / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    rates = sorted(float(r["samples_per_s"]) for r in rows[len(rows) // 10 :])
    batch = json.loads((run / "config.json").read_text())["train"]["batch_size"]
    return rates[len(rates) // 2] / batch


if __name__ == "__main__":
    main()
