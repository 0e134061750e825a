"""`drivebuckets eval`: drive routes closed-loop with an agent and score them."""

from __future__ import annotations

import argparse
import functools
import json
import sys
from pathlib import Path

from tqdm import tqdm

from cli.routes import load_routes, route_paths
from datagen.errors import InputError
from datagen.evaluate import evaluate
from datagen.scoring import summarise
from expert.agents import AGENTS, noisy_expert

COLUMNS = [
    ("routes", "routes", "{:d}"),
    ("driving_score", "DS", "{:.1f}"),
    ("driving_score_b2d", "DS(B2D)", "{:.1f}"),
    ("route_completion", "RC", "{:.1f}"),
    ("infraction_penalty", "IS", "{:.2f}"),
    ("collisions", "coll", "{:d}"),
    ("red_lights", "red", "{:d}"),
    ("stop_signs", "stop", "{:d}"),
    ("timeouts", "t/o", "{:d}"),
]


def run(args: argparse.Namespace) -> int:
    if args.agent not in AGENTS:
        if str(args.agent).endswith(".pt"):
            raise InputError(
                f"--agent {args.agent}: learned agents are not available yet; they land with issue 9"
            )
        raise InputError(f"--agent: unknown agent {args.agent!r} (expert, naive, or RUN/checkpoint.pt)")
    if args.workers < 1:
        raise InputError("--workers must be at least 1")
    if args.observation_noise < 0:
        raise InputError("--observation-noise must not be negative")
    make_agent = AGENTS[args.agent]
    if args.observation_noise > 0:
        if args.agent != "expert":
            raise InputError("--observation-noise applies to the expert only")
        make_agent = functools.partial(noisy_expert, args.observation_noise)
    paths = route_paths(args.routes)
    load_routes(paths, args.world)
    out: Path = args.out
    with tqdm(total=len(paths), desc=f"eval {args.agent}", unit="route", leave=False) as bar:
        scores, errors = evaluate(
            paths, make_agent, out, workers=args.workers, progress=lambda _: bar.update()
        )
    summary = summarise(scores)
    summary["agent"] = args.agent
    summary["errors"] = errors
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(format_table(summary))
    for route_id, error in errors.items():
        print(f"route {route_id} crashed:\n{error}", file=sys.stderr)
    print(f"\nWrote {out / 'summary.json'} and one result per route in {out / 'routes'}")
    return 1 if errors else 0


def format_table(summary: dict) -> str:
    if not summary.get("routes"):
        return "  (no routes)"
    names = list(summary["per_scenario"]) + ["all"]
    rows = [*summary["per_scenario"].values(), summary]
    width = max(map(len, names))
    head = f"  {'scenario':<{width}}  " + "  ".join(f"{title:>7}" for _, title, _ in COLUMNS)
    lines = [head]
    for name, row in zip(names, rows, strict=True):
        cells = "  ".join(f"{fmt.format(row[key]):>7}" for key, _, fmt in COLUMNS)
        lines.append(f"  {name:<{width}}  {cells}")
    lines.append(
        f"  success rate {summary['success_rate']:.1f} %, collision-free {summary['collision_free']:.1f} %, "
        f"comfort {summary['comfort']:.1f} %, {summary['km_driven']:.2f} km driven"
    )
    return "\n".join(lines)
