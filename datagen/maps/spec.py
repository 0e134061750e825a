"""What a map is made from: a small, validated record that also names the map in the cache.

A spec is read from TOML (a `[map]` table or top-level keys) or built in code. Everything that
changes the built network is a field here, so equal specs give byte-identical networks.

Two families of kind: generated (grid, spider, random, highway: netgenerate or our own plain XML,
drawn from `seed`) and imported (osm, opendrive: netconvert reads `file`). Each family refuses the
other's keys, so a spec never carries a setting that changes nothing. An imported spec carries the
file's sha256: the cache keys on the content, not the path, and a route made on a file that has
since changed is refused rather than driven on a different network.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from datagen.errors import InputError
from datagen.toml_io import read_toml
from datagen.validate import is_integer, is_number, refuse_unknown_keys, suggestion, table_at

KINDS = ("grid", "spider", "random", "highway")
IMPORTED_KINDS = ("osm", "opendrive")
GENERATED_KEYS = ("seed", "size", "block", "lanes", "speeds_kmh", "junctions")
IMPORTED_KEYS = ("file", "sha256", "guess_lights")
JUNCTION_TYPES = ("traffic_light", "allway_stop", "priority_stop", "priority")
TOWN_SPEEDS_KMH = (30.0, 80.0)
HIGHWAY_SPEEDS_KMH = (60.0, 130.0)


@dataclass(frozen=True)
class MapSpec:
    """Parameters of a generated or an imported map.

    kind      grid | spider | random (towns), highway (a motorway with an on- and an off-ramp),
              or osm | opendrive (a file netconvert imports).
    size      grid: junctions per side; spider: rings; random: about sqrt(junctions);
              highway: interchanges, each an on-ramp followed by an off-ramp.
    block     metres between junctions (towns) or between interchanges (highway).
    lanes     (min, max) lanes per direction, drawn per street.
    speeds_kmh  (min, max) speed limit, drawn per street in steps of 10 km/h.
    junctions   share of each control type among junctions where three or more roads meet.
    sidewalks   sidewalks on every town street, with crossings at junctions; on an imported map,
                the file's own sidewalks, footways and crossings, and netconvert's guess on the
                town streets that have none; false imports the roads alone.
    file        imported: the OSM or OpenDRIVE file (made absolute; a spec file's own is taken
                relative to its folder).
    sha256      imported: the file's content hash; filled in when absent, checked when given.
    guess_lights  imported: netconvert also guesses traffic lights at busy junctions the file
                leaves unsignalised (the file's own lights are always kept).
    """

    kind: str = "grid"
    seed: int = 0
    size: int = 4
    block: float = 150.0
    lanes: tuple[int, int] = (1, 2)
    speeds_kmh: tuple[float, float] = (30.0, 60.0)
    junctions: dict[str, float] = field(
        default_factory=lambda: {
            "traffic_light": 0.4,
            "allway_stop": 0.2,
            "priority_stop": 0.2,
            "priority": 0.2,
        }
    )
    sidewalks: bool = True
    file: str = ""
    sha256: str = ""
    guess_lights: bool = False

    def __post_init__(self) -> None:
        problem = self._problem()
        if problem:
            raise ValueError(problem)

    def _problem(self) -> str | None:
        if self.kind not in KINDS + IMPORTED_KINDS:
            return f"kind must be one of {', '.join(KINDS + IMPORTED_KINDS)}, got {self.kind!r}"
        if not isinstance(self.sidewalks, bool):
            return f"sidewalks must be true or false, got {self.sidewalks!r}"
        if self.is_imported:
            return self._imported_problem()
        if self.file or self.sha256 or self.guess_lights:
            return f"file, sha256 and guess_lights apply to {' and '.join(IMPORTED_KINDS)} maps only"
        if not is_integer(self.seed) or self.seed < 0:
            return f"seed must be a non-negative integer, got {self.seed!r}"
        lo_size, hi_size = (1, 4) if self.kind == "highway" else (2, 12)
        if not is_integer(self.size) or not lo_size <= self.size <= hi_size:
            return (
                f"size must be an integer in [{lo_size}, {hi_size}] for a {self.kind} map, got {self.size!r}"
            )
        lo_block, hi_block = (800.0, 5000.0) if self.kind == "highway" else (60.0, 500.0)
        if not is_number(self.block) or not lo_block <= self.block <= hi_block:
            return f"block must be a number of metres in [{lo_block:g}, {hi_block:g}], got {self.block!r}"
        lanes = self.lanes
        if len(lanes) != 2 or not all(is_integer(n) and 1 <= n <= 3 for n in lanes) or lanes[0] > lanes[1]:
            return f"lanes must be [min, max] with 1 <= min <= max <= 3, got {list(lanes)!r}"
        lo, hi = HIGHWAY_SPEEDS_KMH if self.kind == "highway" else TOWN_SPEEDS_KMH
        speeds = self.speeds_kmh
        if (
            len(speeds) != 2
            or not all(is_number(v) and lo <= v <= hi for v in speeds)
            or speeds[0] > speeds[1]
        ):
            return f"speeds_kmh must be [min, max] within [{lo:g}, {hi:g}] km/h, got {list(speeds)!r}"
        unknown = sorted(set(self.junctions) - set(JUNCTION_TYPES))
        if unknown:
            return f"junctions has unknown type {unknown[0]!r} ({suggestion(unknown[0], JUNCTION_TYPES)})"
        shares = list(self.junctions.values())
        if not all(is_number(v) and v >= 0 for v in shares) or sum(shares) <= 0:
            return f"junctions shares must be finite non-negative numbers with a positive sum, got {shares!r}"
        return None

    def _imported_problem(self) -> str | None:
        """An imported spec names a readable file whose content is `sha256`. The path is made
        absolute and the hash filled in here when absent: a frozen record that always knows its
        file and the content it was made from, wherever it is written to and read back."""
        if not isinstance(self.file, str) or not self.file:
            return f"file must name the {self.kind} file to import, got {self.file!r}"
        if not isinstance(self.guess_lights, bool):
            return f"guess_lights must be true or false, got {self.guess_lights!r}"
        object.__setattr__(self, "file", os.path.abspath(self.file))
        try:
            digest = file_sha256(self.file)
        except OSError as exc:
            return f"file {self.file}: cannot read it ({exc.strerror or exc})"
        if not self.sha256:
            object.__setattr__(self, "sha256", digest)
        elif self.sha256 != digest:
            return (
                f"file {self.file} has changed since this spec was written (sha256 {digest[:12]}..., "
                f"the spec says {str(self.sha256)[:12]}...): restore the file, or remove sha256 and "
                f"make the routes on it again"
            )
        return None

    @property
    def is_town(self) -> bool:
        """A generated town (sidewalks, streets drawn from the seed); not a highway, not a file."""
        return self.kind in KINDS and self.kind != "highway"

    @property
    def is_imported(self) -> bool:
        return self.kind in IMPORTED_KINDS

    @property
    def name(self) -> str:
        """A short name for summaries: the kind and seed, or the kind and the file's name."""
        return f"{self.kind}-{Path(self.file).name}" if self.is_imported else f"{self.kind}-{self.seed}"

    def to_dict(self) -> dict[str, Any]:
        """The spec as its file holds it: only the keys of its kind's family."""
        d = dataclasses.asdict(self)
        d["lanes"], d["speeds_kmh"] = list(self.lanes), list(self.speeds_kmh)
        d["junctions"] = dict(sorted(self.junctions.items()))
        for key in GENERATED_KEYS if self.is_imported else IMPORTED_KEYS:
            del d[key]
        return d

    def key(self, builder_version: str) -> str:
        """Cache key: the spec's content plus whatever else changes the built file; for an imported
        map the file's content (sha256), not where it lies."""
        content = {k: v for k, v in self.to_dict().items() if k != "file"}
        blob = json.dumps({"spec": content, "builder": builder_version}, sort_keys=True)
        return f"{self.kind}-{hashlib.sha256(blob.encode()).hexdigest()[:16]}"

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "map spec", base: Path | None = None) -> MapSpec:
        """Build a spec from parsed TOML/JSON; any problem becomes one InputError naming `source`.
        A relative `file` is taken from `base` (the spec file's folder), else the working folder."""
        refuse_unknown_keys(data, (f.name for f in dataclasses.fields(cls)), source)
        imported = data.get("kind") in IMPORTED_KINDS
        foreign = sorted(set(data) & set(GENERATED_KEYS if imported else IMPORTED_KEYS))
        if foreign:
            family = ", ".join(IMPORTED_KINDS if not imported else KINDS)
            raise InputError(
                f"{source}: {foreign[0]} does not apply to kind {data.get('kind', 'grid')!r} "
                f"(only to {family} maps)"
            )
        values = dict(data)
        if imported and isinstance(values.get("file"), str) and values["file"]:
            values["file"] = os.path.abspath(Path(base or ".") / values["file"])
        for name in ("lanes", "speeds_kmh"):
            if name in values:
                if not isinstance(values[name], (list, tuple)):
                    raise InputError(f"{source}: {name} must be a list [min, max], got {values[name]!r}")
                values[name] = tuple(values[name])
        if "junctions" in values and not isinstance(values["junctions"], dict):
            raise InputError(f"{source}: junctions must be a table of shares, got {values['junctions']!r}")
        try:
            return cls(**values)
        except (ValueError, TypeError) as exc:
            raise InputError(f"{source}: {exc}") from None

    @classmethod
    def load(cls, path: str | Path) -> MapSpec:
        data = read_toml(path)
        table = table_at(data, "map", str(path), default=data)
        return cls.from_dict(table, source=str(path), base=Path(path).parent)


def file_sha256(path: str | Path) -> str:
    """The file's content hash. Every route file of an imported map checks its file on load, so a
    hash is remembered per (path, size, modification time) rather than read again each time."""
    stat = os.stat(path)
    return _sha256_of(os.path.abspath(path), stat.st_size, stat.st_mtime_ns)


@functools.lru_cache(maxsize=64)
def _sha256_of(path: str, size: int, mtime_ns: int) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
