"""The expert and the naive baseline on eval routes of a seed drawn fresh: how the expert does on
routes it was never tuned on (issue 21), per scenario type.

A new seed each run (printed; --seed repeats one): N eval routes per type through `drivebuckets
datagen routes` (SUMO's catalogue, or highway-env's scenes with --world highway), each agent through
`drivebuckets eval`, as a user would run them. Prints a table per type (routes, DS, DS(B2D), RC,
collision-free %, the infractions that cost DS(B2D) points) and the totals, lists every expert route
below DS(B2D) 100 (each is a lead to chase), and writes OUT/sweep.json and OUT/sweep.md.
"""

from __future__ import annotations

import argparse
import json
import random
from collections import Counter
from pathlib import Path

from bench.driving import evaluate, run

AGENTS = ("expert", "naive")
COLLISIONS = ("collisions_vehicle", "collisions_pedestrian", "collisions_layout")


def type_rows(results: list[dict]) -> dict[str, dict]:
    """Per scenario type (and "all"): the table's columns from the per-route results of one agent."""
    groups: dict[str, list[dict]] = {"all": results}
    for r in results:
        for t in r["scenarios"]:
            groups.setdefault(t, []).append(r)
    return {t: _row(group) for t, group in sorted(groups.items(), key=lambda kv: (kv[0] == "all", kv[0]))}


def _row(group: list[dict]) -> dict:
    lost: Counter = Counter()
    for r in group:
        if r["driving_score_b2d"] < 100.0:
            lost.update(i["type"] for i in r["infractions_b2d"] if i["type"] != "min_speed_infraction")
            if not r["status_b2d"].startswith("Completed"):
                lost[r["status_b2d"]] += 1
    n = len(group)
    return {
        "routes": n,
        "ds": sum(r["driving_score"] for r in group) / n,
        "ds_b2d": sum(r["driving_score_b2d"] for r in group) / n,
        "rc": sum(r["route_completion"] for r in group) / n,
        "collision_free": 100.0 * sum(not _collided(r) for r in group) / n,
        "lost_to": dict(sorted(lost.items())),
    }


def _collided(result: dict) -> bool:
    return any(i["type"] in COLLISIONS for i in result["infractions"])


def leads(results: list[dict]) -> list[dict]:
    """The routes below DS(B2D) 100, with what cost them."""
    return [
        {
            "route": r["route_id"],
            "ds_b2d": round(r["driving_score_b2d"], 1),
            "status": r["status_b2d"],
            "infractions": [
                f"{i['type']} ({i['detail']})"
                for i in r["infractions_b2d"]
                if i["type"] != "min_speed_infraction"
            ],
        }
        for r in results
        if r["driving_score_b2d"] < 100.0
    ]


def markdown(seed: int, per_type: int, command: str, rows: dict[str, dict[str, dict]]) -> str:
    """One table: a line per type, expert and naive side by side."""
    lines = [
        f"Eval routes of seed {seed}, {per_type} per type (`{command}`).",
        "",
        "| type | routes | expert DS | expert DS(B2D) | expert RC | expert collision-free % "
        "| expert lost DS(B2D) to | naive DS | naive DS(B2D) | naive collision-free % |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for t, e in rows["expert"].items():
        n = rows["naive"].get(t)
        lost = ", ".join(f"{k} {v}" for k, v in e["lost_to"].items()) or "-"
        naive = "| - | - | - |"
        if n is not None:
            naive = f"| {n['ds']:.1f} | {n['ds_b2d']:.1f} | {n['collision_free']:.0f} |"
        name = f"**{t}**" if t == "all" else t
        lines.append(
            f"| {name} | {e['routes']} | {e['ds']:.1f} | {e['ds_b2d']:.1f} | {e['rc']:.1f} "
            f"| {e['collision_free']:.0f} | {lost} {naive}"
        )
    return "\n".join(lines) + "\n"


def print_table(agent: str, rows: dict[str, dict]) -> None:
    print(f"\n{agent}")
    header = f"{'type':<30} {'routes':>6} {'DS':>6} {'DS(B2D)':>8} {'RC':>6} {'coll-free%':>10}"
    print(f"  {header}  lost DS(B2D) to")
    for t, r in rows.items():
        lost = ", ".join(f"{k} {v}" for k, v in r["lost_to"].items()) or "-"
        print(
            f"  {t:<30} {r['routes']:>6} {r['ds']:>6.1f} {r['ds_b2d']:>8.1f} {r['rc']:>6.1f}"
            f" {r['collision_free']:>10.0f}  {lost}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--seed", type=int, help="route seed (default: drawn fresh, printed)")
    parser.add_argument("--per-scenario", type=int, default=5)
    parser.add_argument("--scenarios", default="all", help="all, core or a comma-separated list")
    parser.add_argument("--world", choices=("sumo", "highway"), default="sumo")
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args()
    seed = random.SystemRandom().randrange(1, 2**31 - 1) if args.seed is None else args.seed
    print(f"seed {seed} (repeat with --seed {seed})", flush=True)
    out = args.out / f"seed-{seed}"
    routes = out / "routes"
    if not routes.exists():
        flags = ["--split", "eval", "--seed", str(seed), "--per-scenario", str(args.per_scenario)]
        flags += ["--world", args.world, "--scenarios", args.scenarios]
        run(["datagen", "routes", "--out", str(routes), *flags])
    results, rows = {}, {}
    for agent in AGENTS:
        folder = out / f"eval-{agent}"
        if not (folder / "summary.json").exists():
            evaluate(routes, agent, folder, args.workers)
        results[agent] = [json.loads(p.read_text()) for p in sorted((folder / "routes").glob("*.json"))]
        rows[agent] = type_rows(results[agent])
        print_table(agent, rows[agent])
    below = leads(results["expert"])
    print(f"\nexpert routes below DS(B2D) 100: {len(below)}")
    for lead in below:
        print(f"  {lead['route']}: {lead['ds_b2d']} {lead['status']}; {'; '.join(lead['infractions'])}")
    sweep = {"seed": seed, "per_scenario": args.per_scenario, "rows": rows, "expert_leads": below}
    (out / "sweep.json").write_text(json.dumps(sweep, indent=1) + "\n")
    command = f"python bench/expert_sweep.py --seed {seed} --per-scenario {args.per_scenario}"
    command += f" --world {args.world} --scenarios {args.scenarios}"
    (out / "sweep.md").write_text(markdown(seed, args.per_scenario, command, rows))
    print(f"\nWrote {out / 'sweep.json'} and {out / 'sweep.md'}")


if __name__ == "__main__":
    main()
