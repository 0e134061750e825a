"""Instructions per recorded frame of one collect worker, counted by valgrind's callgrind: this
tree's and, with --peer, another checkout's (`git worktree add /tmp/peer REV`), side by side.

Seconds on a shared machine swing from one minute to the next (+-15 %, and some days the whole
machine runs 3-4x slower than on others); an instruction count does not: the same code, routes and
libraries give the same count on any day, so a change of a few per cent shows in one run. It is
not time (a cache miss or an anti-aliased fill costs more per instruction than a numpy add), so
frames/s stay bench/collect.py's figure; this one is for telling whether a change made the
collector do less work, and how much.

What is counted: the routes of bench/collect.py, each cut after its first --ticks ticks (the
episode reports itself finished; the recorder then drops the frames without a full future, as at
any route's end), collected by a warm worker: every route is collected once first (imports,
maps, static scenes, caches) with valgrind's instrumentation off, then again with it on. Route
start-up (SUMO's load of the network, the episode's reset) is counted, as a worker pays it per
route. Both trees run at once, one per core.

    python bench/collect_instructions.py [--peer /tmp/peer] [--ticks 160]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def serve(ticks: int) -> None:
    """Worker (under valgrind): warm up, say READY, wait for a line, collect, say FRAMES n."""
    import cv2
    from collect import bench_routes  # bench/collect.py, this script's neighbour

    import datagen.episode
    from datagen.collect import CollectConfig, collect_route

    episode = datagen.episode.Episode
    step, finished = episode.step, episode.finished

    def counted_step(self, *args, **kwargs):
        self.bench_ticks = getattr(self, "bench_ticks", 0) + 1
        return step(self, *args, **kwargs)

    episode.step = counted_step
    episode.finished = property(lambda self: finished.fget(self) or getattr(self, "bench_ticks", 0) >= ticks)
    cv2.setNumThreads(1)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        paths = [tmp / f"{route.id}.toml" for route in bench_routes(tmp)]
        for path in paths:
            collect_route(path, tmp / "warm", tmp / "maps", CollectConfig())
        print("READY", flush=True)
        sys.stdin.readline()
        frames = sum(collect_route(p, tmp / "run", tmp / "maps", CollectConfig())["frames"] for p in paths)
        print(f"FRAMES {frames}", flush=True)


class Count:
    """One tree's worker under callgrind, instrumentation switched on once it is warm."""

    def __init__(self, root: Path, ticks: int, out: Path) -> None:
        self.root, self.out = root, out
        cmd = ["valgrind", "--tool=callgrind", "--instr-atstart=no", f"--callgrind-out-file={out}",
               sys.executable, __file__, "--serve", str(ticks)]  # fmt: skip
        env = dict(os.environ, PYTHONPATH=str(root))  # the tree's own packages
        self.proc = subprocess.Popen(cmd, cwd=root, env=env, text=True, stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)  # fmt: skip

    def start(self) -> None:
        line = self.proc.stdout.readline()
        if line.strip() != "READY":
            raise SystemExit(f"{self.root}: the worker did not start ({line.strip() or 'no output'})")
        subprocess.run(["callgrind_control", "-i", "on", str(self.proc.pid)], check=True,
                       capture_output=True)  # fmt: skip
        self.proc.stdin.write("go\n")
        self.proc.stdin.flush()

    def result(self) -> tuple[int, int]:
        """(instructions, recorded frames)."""
        frames = int(self.proc.stdout.readline().split()[1])
        self.proc.wait()
        totals = next(line for line in self.out.read_text().splitlines() if line.startswith("totals:"))
        return int(totals.split()[1]), frames


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--peer", type=Path, help="another checkout to count beside this one")
    ap.add_argument("--ticks", type=int, default=160, help="ticks of each route counted (4 per frame)")
    ap.add_argument("--serve", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.serve is not None:
        return serve(args.serve)
    if shutil.which("valgrind") is None or shutil.which("callgrind_control") is None:
        ap.error("valgrind (with callgrind_control) is needed: apt-get install valgrind")
    if args.peer is not None and not (args.peer / "datagen" / "collect.py").is_file():
        ap.error(f"{args.peer}: not a drivebuckets checkout (no datagen/collect.py)")
    trees = [("this tree", ROOT)] + ([("peer", args.peer.resolve())] if args.peer else [])
    with tempfile.TemporaryDirectory() as tmp:
        counts = [Count(root, args.ticks, Path(tmp) / f"{k}.out") for k, (_, root) in enumerate(trees)]
        for count in counts:  # warm up side by side, then count side by side
            count.start()
        results = [count.result() for count in counts]
    for (name, root), (instructions, frames) in zip(trees, results, strict=True):
        print(f"{name:9s} ({root}): {instructions / frames / 1e6:7.2f} M instructions per recorded frame "
              f"({instructions / 1e9:.3f} G over {frames} frames)")  # fmt: skip
    if len(results) == 2:
        (a, fa), (b, fb) = results
        print(f"this tree / peer, per frame: {(a / fa) / (b / fb):.3f}")


if __name__ == "__main__":
    main()
