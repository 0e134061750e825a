"""The training recipe, measured closed-loop: buckets against uniform sampling, and waypoints alone
against waypoints plus path, at equal compute (the paper's two ablations).

Everything through the `drivebuckets` command, as a user would run it: routes for the train and
eval splits, the expert collects the train routes, the index, then three trainings of the same
model for the same number of steps and batch size:
  (a) buckets, waypoints + path  (the recipe)
  (b) uniform over the usable frames, waypoints + path
  (c) buckets, waypoints only (the path loss switched off; the agent steers along the waypoints)
and each drives the eval routes. Prints the tables in the form of the paper's ablations (DS and
layout collisions), and writes OUT/recipe.json. Not part of CI: it takes tens of minutes.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from cli.main import main as drivebuckets

RUNS = {
    "buckets, waypoints + path": ["--sampling", "buckets"],
    "uniform, waypoints + path": ["--sampling", "uniform"],
    "buckets, waypoints only": ["--sampling", "buckets", "--path-loss", "0"],
}


def run(command: list[str]) -> None:
    started = time.perf_counter()
    if drivebuckets(command) != 0:
        raise SystemExit(f"failed: drivebuckets {' '.join(command)}")
    print(f"  ({time.perf_counter() - started:.0f} s: drivebuckets {' '.join(command[:2])})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("recipe_out"))
    parser.add_argument("--per-scenario", type=int, default=4, help="train routes per scenario type")
    parser.add_argument("--eval-per-scenario", type=int, default=2, help="eval routes per scenario type")
    parser.add_argument("--model", default="tiny")
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    out: Path = args.out
    for split, n in (("train", args.per_scenario), ("eval", args.eval_per_scenario)):
        if not (out / "routes" / split).exists():
            run(
                [
                    "datagen",
                    "routes",
                    "--out",
                    str(out / "routes" / split),
                    "--per-scenario",
                    str(n),
                    "--split",
                    split,
                ]
            )
    data = out / "data"
    run(
        [
            "datagen",
            "collect",
            str(out / "routes" / "train"),
            "--out",
            str(data),
            "--workers",
            str(args.workers),
        ]
    )
    run(["buckets", "build", str(data)])
    results = {}
    for name, flags in RUNS.items():
        folder = out / "runs" / name.replace(", ", "_").replace(" + ", "+").replace(" ", "_")
        if not (folder / "train.json").exists():
            run(
                [
                    "train",
                    "--index",
                    str(data / "index.parquet"),
                    "--out",
                    str(folder),
                    "--model",
                    args.model,
                    "--steps",
                    str(args.steps),
                    "--batch-size",
                    str(args.batch_size),
                    "--lr",
                    "1e-3",
                    "--workers",
                    "1",
                    "--checkpoint-every",
                    "1000",
                    "--val-every",
                    "1000",
                    *(["--resume"] if (folder / "checkpoint.pt").exists() else []),
                    *flags,
                ]
            )
        run(
            [
                "eval",
                str(out / "routes" / "eval"),
                "--agent",
                str(folder / "checkpoint.pt"),
                "--out",
                str(folder / "eval"),
                "--workers",
                str(args.workers),
            ]
        )
        results[name] = json.loads((folder / "eval" / "summary.json").read_text())
    (out / "recipe.json").write_text(
        json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "results": results}, indent=1)
    )
    routes = results[next(iter(RUNS))]["routes"]
    print(f"\n  {args.model} model, {args.steps} steps of {args.batch_size}, {routes} eval routes")
    print(table(results, ["buckets, waypoints + path", "uniform, waypoints + path"], "Data sampling"))
    print(table(results, ["buckets, waypoints only", "buckets, waypoints + path"], "Output representation"))


def table(results: dict[str, dict], names: list[str], title: str) -> str:
    head = f"  {title:<28} {'DS':>6} {'DS(B2D)':>8} {'RC':>6} {'success %':>10} {'layout coll./km':>16}"
    lines = [head]
    for name in names:
        r = results[name]
        layout = r["infractions_per_km"].get("collisions_layout", 0.0)
        lines.append(
            f"  {name:<28} {r['driving_score']:>6.1f} {r['driving_score_b2d']:>8.1f} "
            f"{r['route_completion']:>6.1f} {r['success_rate']:>10.1f} {layout:>16.2f}"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
