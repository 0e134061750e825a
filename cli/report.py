"""What a run's own report needs to be reproducible: the commit it ran, the machine's speed, and
the agents' table as markdown (the README quotes such a table, named by the command that wrote it).
"""

from __future__ import annotations

import platform
import subprocess
import time
from pathlib import Path

COLUMNS = (
    ("driving_score", "DS"),
    ("driving_score_b2d", "DS(B2D)"),
    ("route_completion", "RC"),
    ("success_rate", "success %"),
    ("collision_free", "no-collision %"),
)


def speed_probe(additions: int = 3_000_000) -> float:
    """Seconds for a plain Python loop of `additions` additions in a function (best of three):
    ~0.09 s on the 2-core machine at its usual speed (the same loop at module level, as earlier
    notes timed it, ~0.22 s). Printed beside every timing, so a slow day reads as one."""
    best = float("inf")
    for _ in range(3):
        start, total = time.perf_counter(), 0
        for i in range(additions):
            total += i
        best = min(best, time.perf_counter() - start)
    return best


def commit(folder: Path | None = None) -> str:
    """The checkout's commit (short hash, "+dirty" with uncommitted changes), or "unknown"."""
    cwd = folder or Path(__file__).resolve().parent
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=cwd, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], cwd=cwd, capture_output=True, text=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def machine() -> str:
    """One line: the commit, the cores, and the speed probe."""
    import os

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return (
        f"commit {commit()}, {platform.python_implementation()} {platform.python_version()}, "
        f"{cores} cores, speed probe {speed_probe():.2f} s (3M additions; ~0.09 s on the 2-core machine)"
    )


def markdown_agents(rows: list[tuple[str, dict]]) -> str:
    """Agents side by side on the same routes, as a markdown table."""
    head = "| agent | " + " | ".join(title for _, title in COLUMNS) + " |"
    rule = "|---" * (len(COLUMNS) + 1) + "|"
    body = ["| " + name + " | " + " | ".join(f"{r[k]:.1f}" for k, _ in COLUMNS) + " |" for name, r in rows]
    return "\n".join([head, rule, *body])
