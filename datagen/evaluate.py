"""Closed-loop evaluation of an agent over many routes, in parallel worker processes.

libsumo holds one simulation per process, so each worker drives its routes one after another; the
parent only collects scores. Every route's result is written to OUT/routes/<id>.json as soon as it
is in, so an interrupted evaluation rerun with the same OUT drives only the routes still missing.
With `record`, each drive is also written as a shard (the agent's own plan as its labels) that
`drivebuckets view` shows.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from datagen.collect import CollectConfig, record_route, shard_path
from datagen.drive import Agent, drive_route
from datagen.errors import InputError, describe_error
from datagen.routes.file import RouteFile
from datagen.rules import RULES
from datagen.scoring import Infraction, RouteScore

# What a recorded evaluation drive writes: the front view only (no augmented view to train on).
RECORDING = CollectConfig(augmented=False)


@dataclass(frozen=True)
class Drive:
    """How to drive a set of routes: which agent, where the results go, how many processes, whether
    the drives are recorded, and the rules (datagen.rules) to score by (a recorded drive: lb2)."""

    make_agent: Callable[[], Agent]
    out: Path
    workers: int = 1
    record: CollectConfig | None = None  # also record each drive as OUT/shards/<scenario>/<id>.mcap
    scoring: str = "lb2"


@dataclass(frozen=True)
class EvalJob:
    route: Path
    drive: Drive


def result_path(out: Path, route_id: str) -> Path:
    return out / "routes" / f"{route_id}.json"


def _run(job: EvalJob) -> tuple[str, dict | None, str]:
    """Drive one route in this worker; (route id, score dict or None, error text)."""
    import cv2

    cv2.setNumThreads(1)
    route, drive = RouteFile.load(job.route), job.drive
    maps = drive.out / "maps"
    try:
        agent = drive.make_agent()
        if drive.record is None:
            score = drive_route(route, agent, maps, source=str(job.route), rules=RULES[drive.scoring])
        else:
            final = shard_path(drive.out / "shards", route)
            score, _ = record_route(route, job.route, final, maps, drive.record, agent)
    except Exception:  # a crash in one route must not lose the others: report it and go on
        return route.id, None, traceback.format_exc(limit=3)
    record = score.to_dict()
    path = result_path(drive.out, route.id)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record, indent=1))
    os.replace(tmp, path)
    return route.id, record, ""


def load_score(record: dict) -> RouteScore:
    """A route's score as `_run` wrote it. One written before the rules were named was scored by the
    old, unofficial rules: it is marked so, and `evaluate` drives that route again."""
    fields = {k: v for k, v in record.items() if k != "success"}
    fields.setdefault("scoring", "unofficial")
    fields["infractions"] = [Infraction(**i) for i in record["infractions"]]
    if record.get("infractions_b2d") is not None:
        fields["infractions_b2d"] = [Infraction(**i) for i in record["infractions_b2d"]]
    return RouteScore(**fields)


def evaluate(
    routes: list[Path], drive: Drive, progress: Callable[[str], None] | None = None
) -> tuple[list[RouteScore], dict[str, str]]:
    """Scores of all `routes` (from earlier runs where OUT already has them, if scored by the same
    rules) and the errors by route."""
    earlier, todo = finished(routes, drive.out, drive.scoring)
    if progress:
        for score in earlier:
            progress(score.route_id)
    scores, errors = drive_routes(todo, drive, progress)
    return sorted(earlier + scores, key=lambda s: s.route_id), errors


def finished(routes: list[Path], out: Path, scoring: str) -> tuple[list[RouteScore], list[Path]]:
    """The scores earlier runs left in OUT under the same rules, and the routes still to drive. A
    result that does not read is refused here, before anything is driven."""
    scores, todo = [], []
    for path in routes:
        done = result_path(out, RouteFile.load(path).id)
        earlier = _earlier_score(done) if done.exists() else None
        if earlier is not None and earlier.scoring == scoring:
            scores.append(earlier)
        else:
            todo.append(path)
    return scores, todo


def drive_routes(
    routes: list[Path], drive: Drive, progress: Callable[[str], None] | None = None
) -> tuple[list[RouteScore], dict[str, str]]:
    """Drive every route (each result written to OUT/routes as it comes in): scores and errors."""
    (drive.out / "routes").mkdir(parents=True, exist_ok=True)
    jobs = [EvalJob(path, drive) for path in routes]
    scores, errors = [], {}
    for route_id, result, error in _map(jobs, drive.workers):
        if result is None:
            errors[route_id] = error
        else:
            scores.append(load_score(result))
        if progress:
            progress(route_id)
    return scores, errors


def _earlier_score(path: Path) -> RouteScore:
    """A result an earlier run left in OUT: one that does not read is refused, not overwritten (it
    may be the only record of a long drive)."""
    try:
        return load_score(json.loads(path.read_text()))
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise InputError(
            f"{path}: not a route result of `drivebuckets eval` ({describe_error(exc)}; "
            "delete it to drive the route again)"
        ) from None


def _map(jobs: list[EvalJob], workers: int) -> Iterable[tuple[str, dict | None, str]]:
    if workers <= 1 or len(jobs) <= 1:
        yield from map(_run, jobs)
        return
    with mp.get_context("spawn").Pool(workers, maxtasksperchild=50) as pool:
        yield from pool.imap_unordered(_run, jobs)


def plot_summaries(summaries: dict[str, dict], path: Path) -> None:
    """Agents side by side: DS, Bench2Drive's DS and RC per scenario type and over all routes (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    types = sorted({t for s in summaries.values() for t in s.get("per_scenario", {})}) + ["all"]
    metrics = (("driving_score", "DS"), ("driving_score_b2d", "DS (Bench2Drive)"), ("route_completion", "RC"))
    fig, axes = plt.subplots(
        len(metrics), 1, figsize=(max(6, 0.22 * len(types) * len(summaries) + 2), 7.5), sharex=True
    )
    width = 0.8 / max(1, len(summaries))
    x = np.arange(len(types))
    for ax, (key, title) in zip(axes, metrics, strict=True):
        for k, (name, summary) in enumerate(summaries.items()):
            rows = summary.get("per_scenario", {})
            values = [(summary if t == "all" else rows.get(t, {})).get(key, np.nan) for t in types]
            ax.bar(x + (k - (len(summaries) - 1) / 2) * width, values, width, label=name)
        ax.set_ylabel(title)
        ax.set_ylim(0, 105)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), ncols=len(summaries), frameon=False)
    axes[-1].set_xticks(x, types, rotation=40, ha="right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
