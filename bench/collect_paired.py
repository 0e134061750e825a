"""This tree's collector against another tree's, paired: recorded frames/s of both, and the median
of the per-route time ratios.

The peer is another checkout (`git worktree add /tmp/peer REV`). Two long-lived worker processes,
one per tree, collect the same routes (those of bench/collect.py) turn about, in ABBA order, so
both see the same phase of a shared machine whose speed swings +-15 % from one minute to the next;
the ratio of each pair is what to read. Each worker warms up first (imports, map, static scene).

    python bench/collect_paired.py --peer /tmp/peer [--rounds 4]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def serve() -> None:
    """Worker: collect route i for every line i read; answer seconds and frames."""
    import cv2
    from collect import bench_routes  # bench/collect.py, this script's neighbour

    from datagen.collect import CollectConfig, collect_route

    cv2.setNumThreads(1)
    tmp = Path(tempfile.mkdtemp())
    paths = [tmp / f"{route.id}.toml" for route in bench_routes(tmp)]
    for path in paths:
        collect_route(path, tmp / "warm", tmp / "maps", CollectConfig())
    print(len(paths), flush=True)
    for k, line in enumerate(sys.stdin):
        t = time.perf_counter()
        row = collect_route(paths[int(line)], tmp / f"run{k}", tmp / "maps", CollectConfig())
        print(time.perf_counter() - t, row["frames"], flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--peer", type=Path, help="the other checkout's root")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.serve:
        serve()
        return
    if args.peer is None:
        ap.error("--peer is required")
    if not (args.peer / "datagen" / "collect.py").is_file():
        ap.error(f"{args.peer}: not a drivebuckets checkout (no datagen/collect.py)")
    trees = {"this tree": ROOT, "peer": args.peer.resolve()}
    workers = {
        name: subprocess.Popen(
            [sys.executable, __file__, "--serve"],
            cwd=tree,
            text=True,
            env=dict(os.environ, PYTHONPATH=str(tree)),
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
        )  # fmt: skip
        for name, tree in trees.items()
    }
    answers = {name: w.stdout.readline().strip() for name, w in workers.items()}
    for name, answer in answers.items():
        if not answer.isdigit():
            print(f"{trees[name]}: its collect worker failed to start (its error is above)", file=sys.stderr)
            sys.exit(2)
    if len(set(answers.values())) != 1:
        print(f"{args.peer}: generated other routes than this tree", file=sys.stderr)
        sys.exit(2)
    n = int(answers["peer"])
    seconds, frames, ratios = dict.fromkeys(workers, 0.0), dict.fromkeys(workers, 0), []
    for r in range(args.rounds):
        for i in range(n):
            order = list(workers) if (r + i) % 2 == 0 else list(workers)[::-1]
            took = {}
            for name in order:
                workers[name].stdin.write(f"{i}\n")
                workers[name].stdin.flush()
                s, f = workers[name].stdout.readline().split()
                took[name] = float(s)
                seconds[name] += float(s)
                frames[name] += int(f)
            ratios.append(took["peer"] / took["this tree"])
    for w in workers.values():
        w.stdin.close()
        w.wait()
    for name, tree in trees.items():
        rate = frames[name] / seconds[name]
        print(f"{name:9s} ({tree}): {rate:6.1f} recorded frames/s over {frames[name]} frames")
    q = statistics.quantiles(ratios, n=4)
    print(f"peer time / this tree's, per route: median {statistics.median(ratios):.3f} "
          f"(quartiles {q[0]:.3f}-{q[2]:.3f}, {len(ratios)} pairs)")  # fmt: skip


if __name__ == "__main__":
    main()
