"""The training recipe, measured closed-loop: buckets against uniform sampling, and waypoints alone
against waypoints plus path, at equal compute (the paper's two ablations), over several seeds.

Everything through the `drivebuckets` command, as a user would run it: routes for the train and
eval splits, the expert collects the train routes, the index, then for each training seed three
trainings of the same model for the same number of steps and batch size:
  (a) buckets, waypoints + path  (the recipe)
  (b) uniform over the usable frames, waypoints + path
  (c) buckets, waypoints only (the path loss switched off; the agent steers along the waypoints)
and each drives the eval routes. Prints each arm's mean and spread (min-max over seeds) of DS,
DS(B2D) and RC, the routes blocked at their start and the held-out waypoint error at 1 s, and for
each ablation whether the difference of the means exceeds the spread or the spread hides it;
with --creep S, once as the model drives and once with the creep rule.
Writes OUT/<study>.json. Not part of CI: it takes tens of minutes.

`--study ego-state` asks instead whether the open-loop error says how well a model drives: the
recipe against the same model without the acceleration input, and with the acceleration also
added to every waypoint query (a direct path from the ego's state to its plan, which lowers the
held-out error the most).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

# bench/driving.py, this script's neighbour
from driving import creep_seconds, drives, evaluate, prepare, train

from cli.report import machine

RECIPE = "buckets, waypoints + path"  # the recipe's arm, the same runs in both studies
# study: (arms and their train flags, ablations as (title, the recipe's arm, the other arm))
STUDIES = {
    "recipe": (
        {
            RECIPE: [],
            "uniform, waypoints + path": ["--sampling", "uniform"],
            "buckets, waypoints only": ["--sampling", "buckets", "--path-loss", "0"],
        },
        (
            ("Data sampling", RECIPE, "uniform, waypoints + path"),
            ("Output representation", RECIPE, "buckets, waypoints only"),
        ),
    ),
    "ego-state": (
        {
            RECIPE: [],  # the acceleration in the measurement token, beside the speed
            "no acceleration input": ["--accel", "none"],
            "acceleration to each waypoint": ["--accel", "queries"],
        },
        (
            ("Acceleration input", RECIPE, "no acceleration input"),
            ("Waypoint shortcut", RECIPE, "acceleration to each waypoint"),
        ),
    ),
}
SHOWN = (
    ("driving_score", "DS"),
    ("driving_score_b2d", "DS(B2D)"),
    ("route_completion", "RC"),
    ("blocked_at_start", "blocked"),
    ("val_waypoint_l2_1s", "L2 1 s"),
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("recipe_out"))
    parser.add_argument("--per-scenario", type=int, default=4, help="train routes per scenario type")
    parser.add_argument("--eval-per-scenario", type=int, default=2, help="eval routes per scenario type")
    parser.add_argument("--model", default="tiny")
    parser.add_argument("--encoder", default="cnn")
    parser.add_argument("--steps", type=int, default=2500)
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--seeds", type=int, default=2, help="training seeds per arm (at least 2)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--study", choices=tuple(STUDIES), default="recipe")
    parser.add_argument(
        "--creep", type=creep_seconds, help="also drive each run with the creep rule after S s stopped"
    )
    args = parser.parse_args()
    if args.seeds < 2:
        parser.error("--seeds must be at least 2: a spread needs two runs")
    out: Path = args.out
    print(f"machine: {machine()}", flush=True)
    index, routes = prepare(out, args.per_scenario, args.eval_per_scenario, args.workers)
    arms, ablations = STUDIES[args.study]
    ways = drives(args.creep)
    results: dict[str, list[dict]] = {name + suffix: [] for suffix in ways for name in arms}
    for seed in range(args.seeds):
        for name, flags in arms.items():
            slug = name.replace(", ", "_").replace(" + ", "+").replace(" ", "_")
            folder = out / "runs" / f"{slug}-seed{seed}"
            common = ["--model", args.model, "--encoder", args.encoder, "--steps", str(args.steps)]
            common += [
                "--batch-size",
                str(args.batch_size),
                "--lr",
                "1e-3",
                "--workers",
                "1",
                "--seed",
                str(seed),
            ]
            train(index, folder, [*common, "--checkpoint-every", "1000", "--val-every", "1000", *flags])
            trained = json.loads((folder / "train.json").read_text())
            for suffix, extra in ways.items():
                eval_dir = folder / ("eval" + suffix.replace(" + ", "+"))
                driven = evaluate(routes, str(folder / "checkpoint.pt"), eval_dir, args.workers, extra)
                results[name + suffix].append({**driven, "val_waypoint_l2_1s": trained["val_waypoint_l2_1s"]})
    (out / f"{args.study}.json").write_text(
        json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "results": results}, indent=1)
    )
    routes_n = results[next(iter(arms))][0]["routes"]
    print(
        f"\n  {args.model} {args.encoder}, {args.steps} steps of {args.batch_size}, {args.seeds} seeds, "
        f"{routes_n} eval routes; machine: {machine()}"
    )
    for title, ours, other in ablations:
        for suffix in ways:
            print(table(results, [ours + suffix, other + suffix], title + suffix))
            print("  " + verdict(results, ours + suffix, other + suffix))
        (a, *_), (b, *_) = (spread(results[n], "val_waypoint_l2_1s") for n in (ours, other))
        print(f"  held-out waypoint error at 1 s: {ours} {a:.2f} m, {other} {b:.2f} m")


def spread(runs: list[dict], key: str) -> tuple[float, float, float]:
    values = np.array([r[key] for r in runs])
    return float(values.mean()), float(values.min()), float(values.max())


def table(results: dict[str, list[dict]], names: list[str], title: str) -> str:
    head = f"  {title:<36}" + "".join(f"{label + ' mean [min, max]':>28}" for _, label in SHOWN)
    lines = [head]
    for name in names:
        cells = ""
        for key, _ in SHOWN:
            m, lo, hi = spread(results[name], key)
            d = 2 if key.startswith("val_") else 1  # metres to the centimetre, scores to a tenth
            cells += f"{f'{m:.{d}f} [{lo:.{d}f}, {hi:.{d}f}]':>28}"
        lines.append(f"  {name:<36}{cells}")
    return "\n".join(lines)


def verdict(results: dict[str, list[dict]], ours: str, other: str, key: str = "driving_score_b2d") -> str:
    """Whether `ours` and `other` differ on `key` by more than their spreads over seeds together
    (the sum of both min-max ranges: with two seeds a gap over the larger range alone appears by
    chance about one time in five)."""
    a, b = spread(results[ours], key), spread(results[other], key)
    gap, noise = a[0] - b[0], (a[2] - a[1]) + (b[2] - b[1])
    label = dict(SHOWN).get(key, key)
    if abs(gap) > noise:
        better = ours if gap > 0 else other
        return f"{better} ahead by {abs(gap):.1f} {label}, more than the spread over seeds ({noise:.1f})"
    return (
        f"{ours} - {other}: {gap:+.1f} {label}, within the spread over seeds ({noise:.1f}): "
        "the spread hides it"
    )


if __name__ == "__main__":
    main()
