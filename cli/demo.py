"""`drivebuckets demo`: the main job on the embedded default map, end to end.

Build the default town and run its traffic (IDM cars, walkers on sidewalks and crossings, cycling
lights) for a simulated minute; generate scenario-centred routes per scenario type for the train and
the eval split; the expert collects the train routes into shards; index them into buckets;
train the tiny model from the buckets; then drive the eval routes with the expert, the naive
baseline and the trained model, and print them side by side. Rerunning it with the same OUT reuses
what is done (shards, index rows, the checkpoint, per-route results).
"""

from __future__ import annotations

import functools
import json
import time
from pathlib import Path

import cv2
from tqdm import tqdm

from buckets.definitions import BucketConfig
from buckets.index import build_index
from buckets.stats import bucket_stats, plot_stats
from cli.report import machine, markdown_agents
from cli.summary import agents_table, map_summary, mean, table
from datagen.camera.topdown import render_topdown
from datagen.collect import CollectConfig, collect
from datagen.errors import InputError
from datagen.evaluate import RECORDING, Drive, evaluate, plot_summaries
from datagen.maps import MapSpec, build_map
from datagen.routes.generate import GenerateConfig, generate_routes
from datagen.scenarios import CORE_SCENARIOS
from datagen.scoring import summarise
from datagen.shards.view import write_preview
from datagen.worlds.sumo import SumoWorld
from datagen.worlds.traffic import TrafficSpec
from expert.agents import AGENTS
from model.agent import AgentConfig, LearnedAgent
from model.train import TrainConfig, train

DEFAULT_MAP = MapSpec(kind="grid", seed=0, size=5, block=150.0, lanes=(1, 2), speeds_kmh=(30.0, 60.0))
DEFAULT_TRAFFIC = TrafficSpec(vehicles=120, walkers=80)
# Per scenario type, 96 routes: ~18,900 frames, about 120 s of collection on 2 cores, ~35 s more
# than 4 per type. The held-out waypoint error at 1 s (2,500 steps, seeds 0 / 1, 10 held-out routes)
# is 0.46 / 0.48 m against 0.52 / 0.64 m on 4 per type (7 held-out routes), and with the creep rule
# the model drives DS(B2D) 62.0 / 67.2 on the 16 eval routes against 64.3 / 62.9. Without it the
# two seeds stand at the start of 12 / 0 routes (5 / 2 on 4 per type): a standing car that predicts
# it stays is a fixed point one run falls into and the next does not. 8 per type drove far better
# in one training run and no better in the next, before the fixed measurement scales. (Those
# figures are of an earlier venv and of waypoints weighted 1/k; with constraints.txt's packages and
# 1/k**2, 0.44 / 0.45 m, 9 / 11 routes standing at their start, with creep 60.9 / 62.1; with the
# stand head since, 0.42 / 0.49 m, 1 / 0 routes standing, DS(B2D) 53.2 / 61.3, with creep 53.5 / 59.3.)
TRAIN_ROUTES = 6
CREEP_S = 20.0  # the creep rule's wait: shorter than most red phases would creep into red lights


def run_demo(
    out: Path,
    seconds: float = 60.0,
    scenarios: tuple[str, ...] = CORE_SCENARIOS,
    workers: int = 2,
    train_steps: int = 2500,
    train_routes: int = TRAIN_ROUTES,
    encoder: str = "cnn",
) -> int:
    """Each step below prints its part and adds its figures to `summary` (demo_summary.json)."""
    demo_started = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    summary: dict = {}
    run_traffic(out, seconds, summary)
    make_routes(out, scenarios, train_routes, summary)
    rows = collect_train(out, workers, summary)
    index_train(out, rows, summary)
    train_model(out, encoder, train_steps, summary)
    results = drive_eval(out, workers, summary)
    model_drive(out)
    summary["wall_s"] = round(time.perf_counter() - demo_started, 1)
    summary["machine"] = machine()
    (out / "demo_summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    write_table(out / "demo_table.md", results, summary)
    print(
        f"\nWrote {out / 'demo_summary.json'} and {out / 'demo_table.md'}; pictures town.png, buckets.png, "
        f"eval.png; videos preview.mp4 (an expert shard) and model_drive.mp4 (the model's longest eval "
        f"drive); results under {out / 'eval'}\n{summary['machine']}, {summary['wall_s']:.0f} s in all"
    )
    return 0


def run_traffic(out: Path, seconds: float, summary: dict) -> None:
    """Build the default town and run its traffic for `seconds`: town.png and the traffic table."""
    built = build_map(DEFAULT_MAP, out / "maps")
    world = SumoWorld(built)
    print("Map")
    print(map_summary(built, world.map))

    view = world.reset(seed=0, traffic=DEFAULT_TRAFFIC)
    steps = int(round(seconds / world.dt))
    vehicles_seen, walkers_seen = set(view.vehicles.ids), set(view.walkers.ids)
    counts, speeds, walker_metres, light_changes = [], [], 0.0, 0
    last_signals = view.signals
    start = time.perf_counter()
    for _ in tqdm(range(steps), desc="traffic", unit="step", leave=False):
        view = world.step()
        vehicles_seen.update(view.vehicles.ids)
        walkers_seen.update(view.walkers.ids)
        counts.append((len(view.vehicles), len(view.walkers)))
        if len(view.vehicles):
            speeds.append(float(view.vehicles.speed.mean()))
        walker_metres += float(view.walkers.speed.sum()) * world.dt
        light_changes += sum(view.signals[t] != last_signals[t] for t in view.signals)
        last_signals = view.signals
    wall = time.perf_counter() - start
    cv2.imwrite(str(out / "town.png"), render_topdown(view))
    world.close()

    summary.update(
        {
            "map": built.spec.to_dict(),
            "simulated_s": steps * world.dt,
            "wall_s": round(wall, 2),
            "steps_per_s": round(steps / wall, 1),
            "vehicles_seen": len(vehicles_seen),
            "walkers_seen": len(walkers_seen),
            "mean_vehicles": round(mean([c[0] for c in counts]), 1),
            "mean_walkers": round(mean([c[1] for c in counts]), 1),
            "mean_vehicle_speed_kmh": round(mean(speeds) * 3.6, 1),
            "walked_km": round(walker_metres / 1000, 2),
            "signal_changes": light_changes,
        }
    )
    print(f"\nTraffic, {summary['simulated_s']:.0f} simulated seconds")
    on_map = "{} on the map on average, {} in all"
    print(
        table(
            [
                ("vehicles", on_map.format(summary["mean_vehicles"], summary["vehicles_seen"])),
                ("walkers", on_map.format(summary["mean_walkers"], summary["walkers_seen"])),
                ("mean vehicle speed", f"{summary['mean_vehicle_speed_kmh']} km/h"),
                ("walked", f"{summary['walked_km']} km"),
                ("signal changes", str(light_changes)),
                ("speed", f"{summary['steps_per_s']} steps/s ({wall:.1f} s wall)"),
            ]
        )
    )


def make_routes(out: Path, scenarios: tuple[str, ...], train_routes: int, summary: dict) -> None:
    """OUT/routes/{train,eval}/*.toml: `train_routes` per scenario type to train on, one to evaluate."""
    print(f"\nRoutes ({train_routes} per scenario type to train on, one to evaluate)")
    for split in ("train", "eval"):
        cfg = GenerateConfig(
            scenarios=scenarios, per_scenario=train_routes if split == "train" else 1, split=split
        )
        routes = generate_routes(cfg, out / "maps")
        folder = out / "routes" / split
        folder.mkdir(parents=True, exist_ok=True)
        for route in routes:
            route.save(folder / f"{route.id}.toml")
        summary[f"routes_{split}"] = len(routes)
        mean_length = sum(r.length_m for r in routes) / len(routes)
        print(f"  {split:5s}  {len(routes)} routes in {folder}, {mean_length:.0f} m long on average")


def collect_train(out: Path, workers: int, summary: dict) -> list[dict]:
    """The expert drives the train routes into OUT/data, one shard each; the collection's rows."""
    print("\nCollect: the expert drives the train routes, one MCAP shard each (open them in Foxglove)")
    started = time.perf_counter()
    rows = collect(
        sorted((out / "routes" / "train").glob("*.toml")), out / "data", CollectConfig(), workers=workers
    )
    frames = sum(r.get("frames", 0) for r in rows)
    summary["shards"], summary["frames"] = sum(r["status"] != "failed" for r in rows), frames
    rate = frames / (time.perf_counter() - started)
    print(f"  {summary['shards']} shards, {frames} frames in {out / 'data'} ({rate:.0f} frames/s)")
    return rows


def index_train(out: Path, rows: list[dict], summary: dict) -> None:
    """OUT/data/index.parquet and buckets.png; preview.mp4 of the first shard."""
    print("\nIndex: one row per frame, 15 bucket columns (drivebuckets buckets stats for the full table)")
    index, _ = build_index(out / "data", out / "data" / "index.parquet", BucketConfig())
    stats = bucket_stats(index, BucketConfig())
    summary["index_frames"], summary["index_usable"] = stats["frames"], stats["usable"]
    filled = {name: row["frames"] for name, row in stats["buckets"].items() if row["frames"]}
    print(
        f"  {stats['frames']} frames, {stats['usable']} usable; "
        + ", ".join(f"{k} {v}" for k, v in filled.items())
    )
    plot_stats(stats, out / "buckets.png")
    shards = [r["shard"] for r in rows if "shard" in r]
    if shards:
        write_preview(shards[0], out / "preview.mp4", out / "maps", every=2)


def train_model(out: Path, encoder: str, train_steps: int, summary: dict) -> None:
    """OUT/run: the tiny model trained from the buckets (a rerun reuses a finished run)."""
    print(
        f"\nTrain: the tiny model ({encoder}), {train_steps} steps from the buckets "
        "(held-out routes validate)"
    )
    started = time.perf_counter()
    run = out / "run"
    done = run / "train.json"  # written at the end of a run: a rerun of the demo reuses it
    if done.exists():
        trained = json.loads(done.read_text())
    else:
        cfg = TrainConfig(
            index=out / "data" / "index.parquet",
            out=run,
            encoder=encoder,
            steps=train_steps,
            lr=1e-3,
            min_lr=1e-4,
            workers=1,
            checkpoint_every=max(1, train_steps // 4),
            val_every=max(1, train_steps // 4),
            resume=(run / "checkpoint.pt").exists(),
        )
        trained = train(cfg)
    summary["train_steps"] = train_steps
    summary["train"] = {k: v for k, v in trained.items() if k.startswith(("loss", "val_"))}
    summary["train"]["wall_s"] = round(time.perf_counter() - started, 1)
    print(
        f"  loss {trained.get('loss', float('nan')):.2f}, {held_out_error(summary['train'])} "
        f"({summary['train']['wall_s']:.0f} s)"
    )


def drive_eval(out: Path, workers: int, summary: dict) -> dict[str, dict]:
    """Drive the eval routes with the expert, the naive baseline and the model (with and without the
    creep rule); print them side by side and plot eval.png. The summaries by agent."""
    print("\nClosed loop on the eval routes (CARLA Leaderboard 2.0 metrics; DS(B2D) without min speed)")
    checkpoint = out / "run" / "checkpoint.pt"
    eval_routes = sorted((out / "routes" / "eval").glob("*.toml"))
    agents = {
        "expert": AGENTS["expert"],
        "naive": AGENTS["naive"],
        "model": functools.partial(LearnedAgent, checkpoint),
        # The same model with TF++'s creep rule, measured beside it, not instead of it.
        "model+creep": functools.partial(LearnedAgent, checkpoint, AgentConfig(creep_after_s=CREEP_S)),
    }
    results = {}
    for name, make_agent in agents.items():
        record = RECORDING if name == "model" else None
        folder = out / "eval" / name.replace("+", "_")
        scores, _ = evaluate(eval_routes, Drive(make_agent, folder, workers, record))
        results[name] = summarise(scores)
        summary[f"eval_{name}"] = {k: results[name][k] for k in (*SHOWN, "blocked_at_start")}
    print(agents_table(list(results.items())))
    plot_summaries(results, out / "eval.png")
    return results


def model_drive(out: Path) -> None:
    """model_drive.mp4: the model's longest recorded eval drive (a drive ended before its first
    recorded frame has nothing to show; the demo says so and goes on)."""
    drives = sorted((out / "eval" / "model" / "shards").rglob("*.mcap"), key=lambda p: -p.stat().st_size)
    for drive in drives:
        try:
            write_preview(drive, out / "model_drive.mp4", out / "maps", every=2)
            return
        except InputError:  # no recorded frame in this one: try the next longest
            continue
    print("  (no model drive lasted long enough to record a frame: no model_drive.mp4)")


def held_out_error(train: dict) -> str:
    """The model's held-out waypoint error at 1 s beside the guesses that need no image."""
    nan = float("nan")
    return (
        f"held-out waypoint error at 1 s {train.get('val_waypoint_l2_1s', nan):.2f} m (driving on at "
        f"constant speed {train.get('val_constant_speed_l2_1s', nan):.2f} m, at constant acceleration "
        f"{train.get('val_constant_accel_l2_1s', nan):.2f} m)"
    )


def write_table(path: Path, results: dict[str, dict], summary: dict) -> None:
    """The demo's own table, in markdown, with what it ran on: the README quotes this file."""
    train = summary["train"]
    lines = [
        f"`make demo` ({summary['routes_eval']} eval routes on maps no train route uses; "
        f"DS(B2D) without min speed)",
        "",
        markdown_agents(list(results.items())),
        "",
        f"Trained on {summary['index_usable']} usable frames of {summary['shards']} routes, "
        f"{summary['train_steps']} steps ({train['wall_s']:.0f} s); {held_out_error(train)}. "
        "Routes blocked at RC 0: "
        + ", ".join(f"{name} {summary[f'eval_{name}']['blocked_at_start']}" for name in results)
        + f". model+creep: creeps after {CREEP_S:g} s standing. {summary['machine']}; "
        f"{summary['wall_s']:.0f} s in all.",
        "",
    ]
    path.write_text("\n".join(lines))


SHOWN = ("driving_score", "driving_score_b2d", "route_completion", "success_rate", "collision_free")
