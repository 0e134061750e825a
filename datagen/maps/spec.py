"""What a map is made from: a small, validated record that also names the map in the cache.

A spec is read from TOML (a `[map]` table or top-level keys) or built in code. Everything that
changes the built network is a field here, so equal specs give byte-identical networks.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from datagen.errors import InputError
from datagen.toml_io import read_toml
from datagen.validate import is_integer, is_number, refuse_unknown_keys, suggestion, table_at

KINDS = ("grid", "spider", "random", "highway")
JUNCTION_TYPES = ("traffic_light", "allway_stop", "priority_stop", "priority")
TOWN_SPEEDS_KMH = (30.0, 80.0)
HIGHWAY_SPEEDS_KMH = (60.0, 130.0)


@dataclass(frozen=True)
class MapSpec:
    """Parameters of a generated map.

    kind      grid | spider | random (towns) or highway (a motorway with an on- and an off-ramp).
    size      grid: junctions per side; spider: rings; random: about sqrt(junctions);
              highway: interchanges, each an on-ramp followed by an off-ramp.
    block     metres between junctions (towns) or between interchanges (highway).
    lanes     (min, max) lanes per direction, drawn per street.
    speeds_kmh  (min, max) speed limit, drawn per street in steps of 10 km/h.
    junctions   share of each control type among junctions where three or more roads meet.
    sidewalks   sidewalks on every town street, with crossings at junctions.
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

    def __post_init__(self) -> None:
        problem = self._problem()
        if problem:
            raise ValueError(problem)

    def _problem(self) -> str | None:
        if self.kind not in KINDS:
            return f"kind must be one of {', '.join(KINDS)}, got {self.kind!r}"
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

    @property
    def is_town(self) -> bool:
        return self.kind != "highway"

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["lanes"], d["speeds_kmh"] = list(self.lanes), list(self.speeds_kmh)
        d["junctions"] = dict(sorted(self.junctions.items()))
        return d

    def key(self, builder_version: str) -> str:
        """Cache key: the spec's content plus whatever else changes the built file."""
        blob = json.dumps({"spec": self.to_dict(), "builder": builder_version}, sort_keys=True)
        return f"{self.kind}-{hashlib.sha256(blob.encode()).hexdigest()[:16]}"

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "map spec") -> MapSpec:
        """Build a spec from parsed TOML/JSON; any problem becomes one InputError naming `source`."""
        refuse_unknown_keys(data, (f.name for f in dataclasses.fields(cls)), source)
        values = dict(data)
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
        return cls.from_dict(table_at(data, "map", str(path), default=data), source=str(path))
