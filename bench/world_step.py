"""World steps per second on a 5x5 town with ~150 vehicles and ~100 pedestrians.

Measured: the ego moved by its bicycle model and pushed into SUMO, SUMO stepped, a full WorldView
built and our event checks run, every step. Peer, in the same run and scene: SUMO stepping alone.
Target (DESIGN.md / issue 2): >= 500 world steps/s on one core.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import libsumo

from datagen.maps import MapSpec, build_map
from datagen.worlds.sumo import EgoStart, SumoWorld
from datagen.worlds.traffic import TrafficSpec
from expert.world import Control

SPEC = MapSpec(kind="grid", seed=0, size=5, block=150.0, lanes=(1, 2), speeds_kmh=(30.0, 60.0))
TRAFFIC = TrafficSpec(vehicles=150, walkers=100)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--warmup", type=int, default=200)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as cache:
        world = SumoWorld(build_map(SPEC, cache))
        lane = next(ln for ln in sorted(world.map.lanes) if ln.startswith("A0A1_") and ln.endswith("_1"))
        start = EgoStart(route=("A0A1", "A1A2", "A2A3", "A3A4"), lane=lane, s=5.0, speed=4.0)

        def world_run() -> tuple[float, int, int, int]:
            view = world.reset(seed=1, traffic=TRAFFIC, ego=start)
            for _ in range(args.warmup):
                view = world.step(Control(throttle=0.1))
            vehicles = walkers = 0
            t = time.perf_counter()
            for _ in range(args.steps):
                hold = Control(throttle=0.3) if view.ego.speed < 4.0 else Control(brake=0.05)
                view = world.step(hold)
                vehicles += len(view.vehicles)
                walkers += len(view.walkers)
            return (
                args.steps / (time.perf_counter() - t),
                vehicles // args.steps,
                walkers // args.steps,
                len(world.events),
            )

        def sumo_alone() -> float:
            world.reset(seed=1, traffic=TRAFFIC, ego=start)
            for _ in range(args.warmup):
                world.step(Control(throttle=0.1))
            t = time.perf_counter()
            for _ in range(args.steps):
                libsumo.simulationStep()
            return args.steps / (time.perf_counter() - t)

        ours, vehicles, walkers, events = world_run()
        peer = sumo_alone()
        world.close()
    print(f"scene: 5x5 town, {vehicles} vehicles and {walkers} pedestrians on average, {args.steps} steps")
    print(f"world step (ego + SUMO + WorldView + events): {ours:8.0f} steps/s   target >= 500")
    print(f"SUMO step alone (peer, same scene):            {peer:8.0f} steps/s")
    print(f"ratio world / SUMO alone:                       {ours / peer:8.2f}")
    print(f"(ego events during the run: {events})")


if __name__ == "__main__":
    main()
