"""The expert on highway-env's merge and intersection over N eval seeds: tests/test_highway.py's
collision check (six seeds, at least five collision-free) widened to N, per route and in total.

highway-env's own cars can lock its junction for good (each yielding to another); standing
`--blocked-s` seconds ends such a route (30, as the test does, not the leaderboard's 180: the rest
of a locked junction is minutes of wall time with nothing left to learn from it).
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

from datagen.drive import drive_route
from datagen.routes.generate import route_seed
from datagen.routes.highway import highway_route
from datagen.rules import RULES
from datagen.scoring import COLLISIONS
from datagen.worlds.highway_scenes import KINDS
from expert.agents import ExpertAgent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=16, help="eval routes per scene (the test drives 6)")
    parser.add_argument("--scenes", default="merge,intersection")
    parser.add_argument("--blocked-s", type=float, default=30.0)
    args = parser.parse_args()
    rules = dataclasses.replace(RULES["lb2"], blocked_s=args.blocked_s)
    cache = Path(tempfile.mkdtemp())
    for name in args.scenes.split(","):
        kind, free, completed = KINDS[name], 0, 0
        for k in range(args.seeds):
            rid = f"{kind.type}-eval-{k:04d}"
            started = time.perf_counter()
            score = drive_route(
                highway_route(kind, rid, route_seed("eval", 0, rid), "eval"),
                ExpertAgent(),
                cache,
                rules=rules,
            )
            hits = [f"{i.detail} at {i.time:.1f} s" for i in score.infractions if i.type in COLLISIONS]
            free += not hits
            completed += score.status.startswith("Completed")
            took = time.perf_counter() - started
            print(f"  {rid}: {score.status}; collisions: {', '.join(hits) or '-'} ({took:.0f} s)", flush=True)
        print(
            f"{name}: collision-free {free} of {args.seeds}, completed {completed} of {args.seeds}",
            flush=True,
        )


if __name__ == "__main__":
    main()
