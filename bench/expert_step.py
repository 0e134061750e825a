"""Median cost of one expert tick on a busy town (150 background vehicles, 100 walkers).

Measured: Expert.step alone (tracking, forecasts, candidates, IDM, controllers, plan and
commentary), with the world stepped in between but not timed. Target (issue 4): <= 1 ms median.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from datagen.drive import RouteMonitor
from datagen.episode import Episode
from datagen.routes.generate import route_seed, single_route
from datagen.scenarios import SCENARIOS
from datagen.worlds.traffic import TrafficSpec
from expert.driver import Expert


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--ticks", type=int, default=1500)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as cache:
        name = "PedestrianCrossing"
        rid = f"{name}-eval-0000"
        route = single_route(SCENARIOS[name], rid, route_seed("eval", 0, rid), "eval", Path(cache))
        route = replace(route, traffic=TrafficSpec(vehicles=150, walkers=100))
        episode = Episode(route, cache)
        view = episode.reset()
        expert = Expert(episode.route, episode.map, dt=episode.world.dt)
        monitor = RouteMonitor(episode)
        times, vehicles = [], []
        for _ in range(args.ticks):
            t = time.perf_counter()
            control, _ = expert.step(view)
            times.append(time.perf_counter() - t)
            vehicles.append(len(view.vehicles))
            view = episode.step(control)
            monitor.observe(view)
            if episode.finished:
                view = episode.reset()
                expert = Expert(episode.route, episode.map, dt=episode.world.dt)
        episode.world.close()
    times.sort()
    median, p90 = statistics.median(times), times[int(0.9 * len(times))]
    mean_vehicles = statistics.mean(vehicles)
    print(f"scene: {route.map.kind} town, {mean_vehicles:.0f} vehicles on average, {len(times)} ticks")
    print(
        f"expert step: median {1e3 * median:.3f} ms, p90 {1e3 * p90:.3f} ms,"
        f" max {1e3 * times[-1]:.2f} ms   target <= 1 ms median"
    )


if __name__ == "__main__":
    main()
