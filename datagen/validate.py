"""What users write, checked in one place: the keys of a table, numbers, and the paths commands
write to. Route files, map specs, bucket configs and the command line all use these, so a typo or
a `nan` gets the same answer wherever it is made.

Two kinds of helper: predicates (`is_number`, `is_integer`) that readers combine with their own
ranges, and checks that raise InputError with the project's one-line message.
"""

from __future__ import annotations

import argparse
import difflib
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from datagen.errors import InputError


def is_number(value: Any) -> bool:
    """A finite int or float: TOML's `true` is not 1, and `nan`/`inf` are never a setting."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def is_integer(value: Any) -> bool:
    """An int that is not a bool (Python's bool is an int subclass, TOML's is not)."""
    return isinstance(value, int) and not isinstance(value, bool)


def suggestion(name: str, known: Iterable[str], prefix: str = "") -> str:
    """The hint after an unknown name: the nearest known one (with the table's dotted `prefix`, so
    it can be pasted), or all of them when none is near."""
    known = sorted(known)
    near = difflib.get_close_matches(name, known, n=1)
    return f"did you mean {prefix + near[0]!r}?" if near else f"known: {', '.join(known)}"


def refuse_unknown_keys(table: dict[str, Any], known: Iterable[str], source: str, prefix: str = "") -> None:
    """Refuse a key the reader would otherwise ignore: a misspelt `start_speeed` must not fall back to
    the default without a word. `prefix` is the dotted path of the table ("ego.")."""
    known = set(known)
    unknown = sorted(set(table) - known)
    if unknown:
        key = prefix + unknown[0]
        raise InputError(f"{source}: unknown key {key!r} ({suggestion(unknown[0], known, prefix)})")


def table_at(doc: dict[str, Any], key: str, source: str, default: Any = None) -> dict[str, Any]:
    """The table `doc[key]` (`default`, or an empty table, where it is absent): a value of another
    type there is refused here rather than failing as it is walked."""
    value = doc.get(key, {} if default is None else default)
    if not isinstance(value, dict):
        raise InputError(f"{source}: {key} must be a table, got {value!r}")
    return value


def increasing(values: tuple[float, ...]) -> bool:
    """Each value above the one before: a range [lo, hi) written the wrong way round is empty."""
    return all(a < b for a, b in zip(values[:-1], values[1:], strict=True))


def output_folder(path: str | Path) -> Path:
    """A folder a command may create and write into: refused when it, or a folder above it, is an
    existing file (mkdir would fail half-way, after the command had started). argparse's type for
    every --out folder, so the check comes before any work."""
    path = Path(path)
    for part in (path, *path.parents):
        if part.exists() or part.is_symlink():
            if not part.is_dir():
                kind = "a link to nothing" if not part.exists() else "a file"
                what = f"is {kind}" if part == path else f"{part} is {kind}"
                raise InputError(f"{path}: {what}, not a folder (name a folder to write into)")
            break
    return path


def output_file(path: Path, example: str) -> Path:
    """A file a command may write (its folder created if missing): refused when it is an existing
    folder, or a folder above it is a file. `example` is a file name to suggest inside a folder."""
    if path.is_dir():
        raise InputError(f"{path}: is a folder (name the file to write, e.g. {path / example})")
    output_folder(path.parent)
    return path


def finite_float(text: str) -> float:
    """argparse's type for a number option: `float` alone takes "nan" and "inf", which then pass
    every `< 0` check and mean nothing."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value
