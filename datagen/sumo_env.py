"""Where SUMO lives: SUMO_HOME and the binaries come from the installed `eclipse-sumo` wheel, never
from a system path, so every machine runs the SUMO version pyproject pins."""

from __future__ import annotations

import functools
import os
import subprocess
from pathlib import Path

import sumo


@functools.cache
def sumo_home() -> Path:
    return Path(sumo.SUMO_HOME)


def binary(name: str) -> Path:
    path = sumo_home() / "bin" / name
    if not path.exists():
        raise FileNotFoundError(f"SUMO binary {name!r} not found in the eclipse-sumo wheel at {path}")
    return path


@functools.cache
def sumo_version() -> str:
    from importlib.metadata import version

    return version("eclipse-sumo")


def run_tool(name: str, args: list[str], cwd: Path) -> None:
    """Run a SUMO command-line tool; raise with its own error text when it fails."""
    env = dict(os.environ, SUMO_HOME=str(sumo_home()))
    proc = subprocess.run(
        [str(binary(name)), *args], cwd=cwd, env=env, capture_output=True, text=True, check=False
    )
    if proc.returncode != 0:
        errors = [ln for ln in (proc.stderr + proc.stdout).splitlines() if "Error" in ln] or [proc.stderr]
        raise RuntimeError(f"{name} failed ({proc.returncode}): {' '.join(errors).strip()}")
