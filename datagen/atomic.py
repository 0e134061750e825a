"""Writing a file so that no reader ever sees part of it: a temporary name beside it, then one
rename. A run killed half-way leaves the old file (or none) and a `.tmp` the next write replaces;
another shell watching the file (`drivebuckets datagen status`) reads either version whole."""

from __future__ import annotations

import os
from pathlib import Path


def temporary(path: Path) -> Path:
    """The name a new version of `path` is written under before it is renamed into place."""
    return path.with_name(path.name + ".tmp")


def write_text(path: Path, text: str) -> None:
    tmp = temporary(path)
    tmp.write_text(text)
    os.replace(tmp, path)
