"""Plain-text summaries the commands print: one screen each."""

from __future__ import annotations

from collections import Counter

import numpy as np

from datagen.maps import BuiltMap
from expert.world import LaneKind, RoadMap


def map_summary(built: BuiltMap, roadmap: RoadMap) -> str:
    spec = built.spec
    driving = [ln for ln in roadmap.lanes.values() if ln.kind is LaneKind.DRIVING and not ln.junction]
    sidewalks = [ln for ln in roadmap.lanes.values() if ln.kind is LaneKind.SIDEWALK]
    crossings = [ln for ln in roadmap.lanes.values() if ln.kind is LaneKind.CROSSING]
    controls = Counter(j.control for j in roadmap.junctions.values())
    limits = sorted({round(ln.speed_limit * 3.6) for ln in driving})
    xmin, ymin, xmax, ymax = roadmap.bounds
    roads = Counter(ln.road for ln in driving)
    links = sum(len(t.links) for t in roadmap.traffic_lights.values())
    rows = [
        (
            "map",
            f"{spec.kind}, {spec.file} (sha256 {spec.sha256[:12]})"
            if spec.is_imported
            else f"{spec.kind}, seed {spec.seed}, size {spec.size}, block {spec.block:g} m",
        ),
        ("file", str(built.net_file)),
        ("extent", f"{xmax - xmin:.0f} x {ymax - ymin:.0f} m"),
        ("roads", f"{len(roads)}, {sum(ln.length for ln in driving) / 1000:.1f} lane-km"),
        ("lanes per road", ", ".join(f"{k}: {v}" for k, v in sorted(Counter(roads.values()).items()))),
        ("speed limits", ", ".join(f"{v} km/h" for v in limits)),
        ("junctions", ", ".join(f"{k} {v}" for k, v in sorted(controls.items()))),
        ("traffic lights", f"{len(roadmap.traffic_lights)} ({links} links)"),
        ("stop signs", f"{len(roadmap.stop_signs)} lanes"),
        (
            "sidewalks",
            f"{len(sidewalks)} ({sum(ln.length for ln in sidewalks) / 1000:.1f} km), "
            f"{len(crossings)} crossings",
        ),
    ]
    return table(rows)


def table(rows: list[tuple[str, str]]) -> str:
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k:<{width}}  {v}" for k, v in rows)


def mean(values) -> float:
    return float(np.mean(values)) if len(values) else 0.0


def agents_table(rows: list[tuple[str, dict]]) -> str:
    """Agents side by side on the same routes."""
    cols = [
        ("driving_score", "DS"),
        ("driving_score_b2d", "DS(B2D)"),
        ("route_completion", "RC"),
        ("success_rate", "success %"),
        ("collision_free", "no-collision %"),
    ]
    head = "  agent       " + "".join(f"{title:>16}" for _, title in cols)
    lines = [head] + ["  " + f"{name:<12}" + "".join(f"{r[k]:>16.1f}" for k, _ in cols) for name, r in rows]
    return "\n".join(lines)
