"""`drivebuckets eval`: drive routes closed-loop with an agent and score them."""

from __future__ import annotations

import argparse
import functools
import json
import sys
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from tqdm import tqdm

from cli.routes import load_routes, route_paths
from datagen.drive import Agent
from datagen.errors import InputError
from datagen.evaluate import RECORDING, Drive, drive_routes, finished, plot_summaries
from datagen.rules import scoring_rules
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
    if args.workers < 1:
        raise InputError("--workers must be at least 1")
    rules = scoring_rules(args.scoring)
    if args.record and rules.name != "lb2":
        raise InputError("--record drives are scored by lb2 only: leave --scoring out")
    make_agent, name = resolve_agent(args)
    paths = route_paths(args.routes)
    load_routes(paths, args.world)
    out: Path = args.out
    record = RECORDING if args.record else None
    earlier, todo = finished(paths, out, rules.name)  # before the bar: a refusal is one line
    with tqdm(total=len(todo), desc=f"eval {name}", unit="route", leave=False) as bar:
        drive = Drive(make_agent, out, args.workers, record, rules.name)
        driven, errors = drive_routes(todo, drive, progress=lambda _: bar.update())
    scores = sorted(earlier + driven, key=lambda s: s.route_id)
    summary = summarise(scores)
    summary["agent"] = args.agent
    summary["scoring"] = rules.name
    summary["errors"] = errors
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    if scores:
        plot_summaries({name: summary}, out / "summary.png")
    print(format_table(summary))
    for route_id, error in errors.items():
        print(f"route {route_id} crashed:\n{error}", file=sys.stderr)
    written = [out / "summary.json", out / "summary.png", f"a result per route in {out / 'routes'}"]
    if record:
        written.append(f"the drives as shards in {out / 'shards'}")
    print(f"\nWrote {', '.join(map(str, written))}")
    return 1 if errors else 0


def resolve_agent(args: argparse.Namespace) -> tuple[Callable[[], Agent], str]:
    """The agent factory for `--agent` (expert, naive, or a checkpoint of `drivebuckets train`) and
    its short name; a bad choice is refused before any driving starts."""
    if args.observation_noise < 0:
        raise InputError("--observation-noise must not be negative")
    if args.observation_noise > 0 and args.agent != "expert":
        raise InputError("--observation-noise applies to the expert only")
    learned = {"--early-stop": args.early_stop, "--creep": args.creep, "--start-speed": args.start_speed}
    for flag, value in learned.items():
        if value is not None and value < 0:  # finite: argparse's type saw to that
            raise InputError(f"{flag} must be a non-negative number, got {value}")
        if value is not None and args.agent in AGENTS:
            raise InputError(f"{flag} applies to a learned agent only")
    if args.agent in AGENTS:
        if args.observation_noise > 0:
            return functools.partial(noisy_expert, args.observation_noise), args.agent
        return AGENTS[args.agent], args.agent
    path = Path(args.agent)
    if path.suffix != ".pt":
        raise InputError(f"--agent: unknown agent {args.agent!r} (expert, naive, or RUN/checkpoint.pt)")
    from model.agent import AgentConfig, LearnedAgent
    from model.train import load_model

    model, _ = load_model(path)  # a missing or foreign file is refused here, not in every worker
    if args.start_speed is not None and model.stand_head is None:
        raise InputError(
            f"{path}: --start-speed needs a model with a stand head (trained with --stand-loss > 0);"
            " this one has none, so the stop rule alone decides when it drives off"
        )
    config = AgentConfig(early_stop_m=args.early_stop, creep_after_s=args.creep)
    if args.start_speed is not None:
        config = replace(config, start_speed=args.start_speed)
    return functools.partial(LearnedAgent, path, config), path.parent.name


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
