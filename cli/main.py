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

# Commands of DESIGN.md whose issue has not landed yet: name -> what brings them.
PENDING = {
    ("datagen", "routes"): "issue 3 (scenarios and scenario-centred routes)",
    ("datagen", "collect"): "issue 6 (MCAP shards and collect)",
    ("buckets", "build"): "issue 7 (the bucket index)",
    ("buckets", "stats"): "issue 7 (the bucket index)",
    ("train",): "issue 8 (the model and the trainer)",
    ("eval",): "issue 9 (closed-loop evaluation)",
    ("view",): "issue 6 (MCAP shards and collect)",
}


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
    dmap.add_argument("--out", type=Path, required=True, help="map cache folder to build into")
    dmap.set_defaults(run=_datagen_map)
    _pending(dsub.add_parser("routes", help="scenario-centred short routes"), ("datagen", "routes"))
    _pending(dsub.add_parser("collect", help="drive routes with the expert, one MCAP shard per route"),
             ("datagen", "collect"))  # fmt: skip

    buckets = groups.add_parser("buckets", help="the Parquet index of frame tags and its stats")
    bsub = buckets.add_subparsers(dest="action", metavar="ACTION", parser_class=_Parser)
    bsub.required = True
    _pending(bsub.add_parser("build", help="index the shards of DATA"), ("buckets", "build"))
    _pending(bsub.add_parser("stats", help="bucket sizes, shares and a chart"), ("buckets", "stats"))

    _pending(
        groups.add_parser("train", help="train the CarLLaVA-style model on weighted buckets"), ("train",)
    )
    _pending(groups.add_parser("eval", help="drive routes closed-loop and score them"), ("eval",))
    _pending(groups.add_parser("view", help="render a shard to a preview video or contact sheet"), ("view",))

    demo = groups.add_parser("demo", help="the main job on the embedded default, end to end")
    demo.add_argument("--out", type=Path, default=Path("demo_out"), help="folder for everything it writes")
    demo.add_argument("--seconds", type=float, default=60.0, help="simulated seconds of traffic")
    demo.set_defaults(run=_demo)
    return parser


def _pending(parser: argparse.ArgumentParser, name: tuple[str, ...]) -> None:
    """A command of DESIGN.md whose issue has not landed: it takes any arguments and says so."""
    parser.set_defaults(run=lambda args: _not_yet(name), pending=True)


def _not_yet(name: tuple[str, ...]) -> int:
    raise InputError(f"drivebuckets {' '.join(name)}: not available yet; it lands with {PENDING[name]}")


def _datagen_map(args: argparse.Namespace) -> int:
    from cli.summary import map_summary
    from datagen.maps import MapSpec, build_map
    from datagen.maps.roadmap import load_roadmap

    built = build_map(MapSpec.load(args.spec), args.out)
    print(map_summary(built, load_roadmap(built.net_file)))
    return 0


def _demo(args: argparse.Namespace) -> int:
    from cli.demo import run_demo

    return run_demo(args.out, seconds=args.seconds)


def main(argv: Sequence[str] | None = None) -> int:
    try:
        parser = build_parser()
        args, unknown = parser.parse_known_args(argv)
        if unknown and not getattr(args, "pending", False):
            parser.error(f"unrecognized arguments: {' '.join(unknown)}")
        run: Callable[[argparse.Namespace], int] = args.run
        return run(args)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
