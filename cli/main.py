"""The `drivebuckets` command: parses arguments, calls the packages, prints.

Exit status: 0 done; 2 bad input or usage (one line on stderr naming the file and the problem);
1 an internal failure (with its traceback, since that is a bug to report).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from datagen.errors import InputError
from datagen.validate import finite_float, output_file, output_folder


class _Parser(argparse.ArgumentParser):
    """argparse, but usage errors are one line and exit status 2 like every other bad input."""

    def error(self, message: str) -> None:
        raise InputError(f"{self.prog}: {message}")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="drivebuckets",
        description="A camera-only driving dataset engine: expert data in SUMO, MCAP shards, "
        "bucketed training.",
    )
    groups = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    groups.required = True

    datagen = groups.add_parser("datagen", help="maps, routes and data collection")
    dsub = datagen.add_subparsers(dest="action", metavar="ACTION", parser_class=_Parser)
    dsub.required = True
    dmap = dsub.add_parser("map", help="build a SUMO map from a TOML spec and summarise it")
    dmap.add_argument("spec", type=Path, help="map spec (TOML, keys of datagen.maps.MapSpec)")
    dmap.add_argument("--out", type=output_folder, required=True, help="map cache folder to build into")
    dmap.set_defaults(run=_datagen_map)
    routes = dsub.add_parser(
        "routes",
        help="scenario-centred short routes, one TOML file each",
        description="Generate scenario-centred short routes (one TOML file each) and the maps they use.",
        epilog=_scenario_list(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    routes.add_argument(
        "--out", type=output_folder, required=True, help="folder for the route files (maps under OUT/maps)"
    )
    routes.add_argument(
        "--scenarios", default="all", help="all, core (the demo's 16 types) or a comma-separated list"
    )
    routes.add_argument("--per-scenario", type=int, default=1, help="single-scenario routes per type")
    routes.add_argument("--multi", type=int, default=0, help="routes with three scenarios each")
    routes.add_argument("--seed", type=int, default=0)
    routes.add_argument("--split", choices=("train", "eval"), default="train")
    routes.add_argument(
        "--map",
        type=Path,
        metavar="SPEC",
        help='put every route on this map (a map spec TOML, e.g. kind = "osm" or "opendrive" with a '
        "file) instead of the split's pool of generated maps",
    )
    _world_option(routes, "simulator the routes are for (highway: highway-env's scenarios)", "sumo")
    routes.set_defaults(run=_datagen_routes)
    check = dsub.add_parser("check", help="validate route files on their maps and summarise them")
    check.add_argument("routes", type=Path, nargs="+", help="route files or folders of them")
    check.add_argument("--maps", type=output_folder, help="map cache (default: maps/ beside the route files)")
    check.set_defaults(run=_datagen_check)
    col = dsub.add_parser("collect", help="drive routes with the expert, one MCAP shard per route")
    col.add_argument("routes", type=Path, nargs="+", help="route files or folders of them")
    col.add_argument(
        "--out", type=output_folder, required=True, help="DATA folder: DATA/<scenario>/<route>.mcap"
    )
    col.add_argument("--workers", type=int, default=1, help="parallel worker processes (one simulation each)")
    col.add_argument("--ray", metavar="ADDRESS", help="run the same per-route task on a Ray cluster")
    col.add_argument("--rear", action="store_true", help="also record the low-resolution rear view")
    col.add_argument("--no-augmented", action="store_true", help="skip the shifted front view")
    _world_option(col, "only accept route files for this simulator (default: whatever each file names)")
    col.set_defaults(run=_datagen_collect)
    status = dsub.add_parser(
        "status", help="what DATA holds and how far its collect is (DATA/dataset.json), from any shell"
    )
    status.add_argument("data", type=Path, help="the DATA folder of a collect")
    status.set_defaults(run=_datagen_status)

    buckets = groups.add_parser("buckets", help="the Parquet index of frame tags and its stats")
    bsub = buckets.add_subparsers(dest="action", metavar="ACTION", parser_class=_Parser)
    bsub.required = True
    bb = bsub.add_parser("build", help="index the shards of DATA into a Parquet file")
    bb.add_argument("data", type=Path, help="the DATA folder of a collect")
    bb.add_argument("--out", type=_file("index.parquet"), help="index file (default DATA/index.parquet)")
    bb.add_argument("--config", type=Path, help="bucket thresholds and weights (TOML)")
    bb.add_argument("--strict", action="store_true", help="a truncated or corrupt shard is an error")
    bb.set_defaults(run=_buckets_build)
    bs = bsub.add_parser("stats", help="bucket sizes, shares and a chart")
    bs.add_argument("index", type=Path, help="an index file, or the DATA folder holding index.parquet")
    bs.add_argument("--config", type=Path, help="re-bucket with these thresholds and weights first")
    bs.add_argument("--plot", type=_file("stats.png"), help="write a bar chart (PNG)")
    bs.set_defaults(run=_buckets_stats)

    tr = groups.add_parser("train", help="train the CarLLaVA-style model on weighted buckets")
    _train_arguments(tr)
    tr.set_defaults(run=_train)
    ev = groups.add_parser("eval", help="drive routes closed-loop and score them (CARLA Leaderboard 2.0)")
    ev.add_argument("routes", type=Path, nargs="+", help="route files or folders of them")
    ev.add_argument("--agent", default="expert", help="expert, naive, or RUN/checkpoint.pt")
    ev.add_argument("--out", type=output_folder, required=True)
    ev.add_argument("--workers", type=int, default=1, help="parallel worker processes (one simulation each)")
    ev.add_argument(
        "--scoring",
        default="lb2",
        metavar="RULES",
        help="lb2: CARLA Leaderboard 2.0's rules (Bench2Drive's columns from its own cut of the drive);"
        " strict: as lb2, but a collision ends the route (docs/scoring.md)",
    )
    ev.add_argument(
        "--observation-noise",
        type=finite_float,
        default=0.0,
        metavar="M",
        help="the expert sees other actors' positions with this much Gaussian noise (metres)",
    )
    _world_option(ev, "only accept route files for this simulator (default: whatever each file names)")
    ev.add_argument(
        "--record",
        action="store_true",
        help="also write each drive as a shard (OUT/shards) for `drivebuckets view`",
    )
    ev.add_argument(
        "--early-stop",
        type=finite_float,
        metavar="M",
        help="learned agent: stop for good after M metres once driving straight (the paper's trick)",
    )
    ev.add_argument(
        "--creep",
        type=finite_float,
        metavar="S",
        help="learned agent: after S seconds at a standstill, creep forward for a moment (TF++'s rule)",
    )
    ev.add_argument(
        "--start-speed",
        type=finite_float,
        metavar="V",
        help="learned agent: the m/s it drives at where its waypoints say stop and its stand head"
        " says go (default 2; 0: the stop rule alone; a model trained without the head refuses it)",
    )
    ev.set_defaults(run=_eval)
    view = groups.add_parser("view", help="render a shard to a preview video or contact sheet")
    view.add_argument("shard", type=Path, help="a shard (.mcap) written by datagen collect")
    view.add_argument(
        "--out",
        type=_file("preview.mp4"),
        required=True,
        help="preview.mp4 (every frame) or contact.png (12 frames)",
    )
    view.add_argument("--every", type=int, default=1, metavar="N", help="video: every Nth recorded frame")
    view.add_argument(
        "--maps", type=output_folder, help="map cache to build into (default: a temporary folder)"
    )
    view.set_defaults(run=_view)

    demo = groups.add_parser("demo", help="the main job on the embedded default, end to end")
    demo.add_argument("--out", type=output_folder, default="demo_out", help="folder for everything it writes")
    demo.add_argument("--seconds", type=finite_float, default=60.0, help="simulated seconds of traffic")
    demo.add_argument(
        "--scenarios", default="core", help="core (the 16 types of its table), all, or a comma-separated list"
    )
    demo.add_argument("--workers", type=int, default=2, help="parallel worker processes for driving")
    demo.add_argument("--train-steps", type=int, default=2500, help="training steps of the tiny model")
    demo.add_argument("--train-routes", type=int, help="train routes per scenario type (default 6)")
    demo.add_argument("--encoder", choices=("vit", "cnn"), default="cnn", help="the tiny model's encoder")
    demo.set_defaults(run=_demo)
    return parser


def _train_arguments(parser: argparse.ArgumentParser) -> None:
    from cli.train import add_arguments

    add_arguments(parser)


def _train(args: argparse.Namespace) -> int:
    from cli.train import run

    return run(args)


def _file(example: str) -> Callable[[str], Path]:
    """An output file option (--out of buckets build and view, --plot), checked likewise."""

    def check(text: str) -> Path:
        return output_file(Path(text), example)

    return check


def _world_option(parser: argparse.ArgumentParser, help: str, default: str | None = None) -> None:
    parser.add_argument("--world", choices=("sumo", "highway"), default=default, help=help)


def _datagen_map(args: argparse.Namespace) -> int:
    from cli.summary import map_summary
    from datagen.maps import MapSpec, build_map
    from datagen.maps.roadmap import load_roadmap

    built = build_map(MapSpec.load(args.spec), args.out)
    print(map_summary(built, load_roadmap(built.net_file)))
    return 0


def _scenario_list() -> str:
    from datagen.scenarios import SCENARIOS
    from datagen.worlds.highway_scenes import KINDS

    width = max(map(len, SCENARIOS))
    lines = [f"  {name:<{width}}  {cls.summary} [{'/'.join(cls.worlds)}]" for name, cls in SCENARIOS.items()]
    lines += ["", "with --world highway (highway-env 1.12):"]
    lines += [f"  {k.name:<{width}}  {k.summary} [{k.env}]" for k in KINDS.values()]
    return "scenario types:\n" + "\n".join(lines)


def _datagen_routes(args: argparse.Namespace) -> int:
    from cli.routes import generate

    return generate(args)


def _datagen_collect(args: argparse.Namespace) -> int:
    from cli.collect import run

    return run(args)


def _datagen_status(args: argparse.Namespace) -> int:
    from cli.status import run

    return run(args)


def _datagen_check(args: argparse.Namespace) -> int:
    from cli.routes import check

    return check(args)


def _buckets_build(args: argparse.Namespace) -> int:
    from cli.buckets import build

    return build(args)


def _buckets_stats(args: argparse.Namespace) -> int:
    from cli.buckets import stats

    return stats(args)


def _eval(args: argparse.Namespace) -> int:
    from cli.evaluate import run

    return run(args)


def _view(args: argparse.Namespace) -> int:
    from cli.view import run

    return run(args)


def _demo(args: argparse.Namespace) -> int:
    from cli.demo import TRAIN_ROUTES, run_demo
    from cli.routes import scenario_names

    train_routes = TRAIN_ROUTES if args.train_routes is None else args.train_routes
    for flag, value in (("--train-routes", train_routes), ("--train-steps", args.train_steps)):
        if value < 1:
            raise InputError(f"{flag} must be at least 1, got {value}")
    return run_demo(
        args.out,
        seconds=args.seconds,
        scenarios=scenario_names(args.scenarios),
        workers=args.workers,
        train_steps=args.train_steps,
        train_routes=train_routes,
        encoder=args.encoder,
    )


def main(argv: Sequence[str] | None = None) -> int:
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        run: Callable[[argparse.Namespace], int] = args.run
        return run(args)
    except InputError as exc:
        # The promise is one line, whatever text a library put into the message.
        print("error:", " ".join(str(exc).split("\n")), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
