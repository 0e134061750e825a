"""The bucket definitions, in one place: the 15 default buckets of CarLLaVA/SimLingo, their
thresholds and weights, readable from and overridable by a TOML file, and the vectorised rules
that tag frames from their features.

The rules read the columns TAG_INPUTS names (numpy arrays, one row per frame) that the index
stores, so re-bucketing with other thresholds needs the index alone: a frame's features
(`datagen.shards.labels.FrameFeatures`), and two the index adds, `accel` (m/s², the ego's
acceleration, smoothed, at the true frame interval) and `usable` (the route and glitch filters).
A vehicle leading the ego is oncoming, crossing or leading by the expert's own `RelationRule`, with
the thresholds given here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from datagen.errors import InputError
from datagen.toml_io import read_toml
from datagen.validate import increasing, is_number, refuse_unknown_keys, table_at
from expert.geometry import wrap_angle
from expert.relation import RelationRule

TAG_INPUTS = ("speed", "target_speed", "accel", "lateral", "travel", "leading_type", "leading_distance",
              "leading_yaw", "changed_route", "usable")  # fmt: skip
# An epoch draws this share of the usable frames: SimLingo's 650 of every 2900.
EPOCH_FRACTION = 650 / 2900
_RELATION = RelationRule()

# name -> weight (SimLingo's public weights; treated as shares of an epoch's draws, renormalised)
DEFAULT_WEIGHTS = {
    "accel_strong_brake": 0.03,
    "accel_brake": 0.03,
    "accel_gentle": 0.03,
    "accel_strong": 0.03,
    "start_from_stop": 0.07,
    "steer_slight": 0.12,
    "steer_strong": 0.12,
    "vehicle_oncoming": 0.04,
    "vehicle_crossing": 0.08,
    "vehicle_leading": 0.09,
    "stop_sign": 0.07,
    "red_light": 0.07,
    "walker": 0.05,
    "swerving": 0.08,
    "all": 0.082,
}


@dataclass(frozen=True)
class Thresholds:
    accel_bins: tuple[float, ...] = (-20.0, -5.0, -1.0, 1.0, 5.0, 20.0)  # [-20,-5) [-5,-1) gap [1,5) [5,20)
    # Start from stop: speed below start_speed, and the expert's target speed above start_target or
    # at least start_travel metres driven in the next 2.5 s. The travel rule catches the standing
    # frames before a start (up to ~2 s of them), not only the one frame where the target rises:
    # at 5 Hz and 3.5 m/s² the ego is under 0.5 m/s for about one frame per start.
    start_speed: float = 0.5
    start_target: float = 0.8
    start_travel: float = 0.5
    steer_slight: tuple[float, float] = (0.1, 2.0)  # |lateral| in [0.1, 2) m
    steer_strong: float = 2.0  # |lateral| >= 2 m
    oncoming_yaw: float = _RELATION.oncoming_yaw  # relative yaw within pi +- this
    crossing_yaw: float = _RELATION.crossing_yaw  # |relative yaw| above this (and not oncoming)
    leading_distance: float = _RELATION.leading_distance  # a leading vehicle within this many metres

    @property
    def relation(self) -> RelationRule:
        return RelationRule(self.oncoming_yaw, self.crossing_yaw, self.leading_distance)


@dataclass(frozen=True)
class BucketConfig:
    thresholds: Thresholds = field(default_factory=Thresholds)
    weights: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_WEIGHTS))
    epoch_fraction: float = EPOCH_FRACTION

    @property
    def names(self) -> list[str]:
        return list(DEFAULT_WEIGHTS)

    @classmethod
    def load(cls, path: str | Path | None) -> BucketConfig:
        """The defaults, overridden by `[thresholds]`, `[weights]` and `epoch_fraction` of a TOML file."""
        if path is None:
            return cls()
        doc = read_toml(path)
        return cls.from_dict(doc, str(path))

    @classmethod
    def from_dict(cls, doc: dict[str, Any], source: str) -> BucketConfig:
        refuse_unknown_keys(doc, ("thresholds", "weights", "epoch_fraction"), source)
        thresholds = table_at(doc, "thresholds", source)
        refuse_unknown_keys(thresholds, (f.name for f in fields(Thresholds)), source, "thresholds.")
        values = {key: _threshold(key, value, source) for key, value in thresholds.items()}
        weights = dict(DEFAULT_WEIGHTS)
        table = table_at(doc, "weights", source)
        refuse_unknown_keys(table, weights, source, "weights.")
        for key, value in table.items():
            if not is_number(value) or value < 0:
                raise InputError(f"{source}: weights.{key} must be a non-negative number, got {value!r}")
            weights[key] = float(value)
        if sum(weights.values()) <= 0:
            raise InputError(f"{source}: the weights sum to zero")
        fraction = doc.get("epoch_fraction", EPOCH_FRACTION)
        if not is_number(fraction) or not 0 < fraction <= 10:
            raise InputError(f"{source}: epoch_fraction must be a number in (0, 10], got {fraction!r}")
        return cls(replace(Thresholds(), **values), weights, float(fraction))


def _threshold(key: str, value: Any, source: str) -> float | tuple[float, ...]:
    """One threshold, checked so that no bucket is silently empty: a range must increase and,
    except for accelerations, nothing is negative (distances, speeds, offsets, angles); an angle
    is at most pi."""
    default = getattr(Thresholds(), key)
    signed = key == "accel_bins"
    if isinstance(default, tuple):
        if not isinstance(value, list) or len(value) != len(default) or not all(map(is_number, value)):
            raise InputError(
                f"{source}: thresholds.{key} must be a list of {len(default)} numbers, got {value!r}"
            )
        if not increasing(tuple(value)) or (not signed and value[0] < 0):
            low = "" if signed else "non-negative, "
            raise InputError(f"{source}: thresholds.{key} must be {low}increasing, got {value!r}")
        return tuple(float(v) for v in value)
    high = math.pi if key.endswith("_yaw") else math.inf
    if not is_number(value) or not 0 <= value <= high:
        what = "an angle in [0, pi] radians" if key.endswith("_yaw") else "a non-negative number"
        raise InputError(f"{source}: thresholds.{key} must be {what}, got {value!r}")
    return float(value)


def tag(features: dict[str, np.ndarray], cfg: BucketConfig | None = None) -> dict[str, np.ndarray]:
    """Bucket membership, one boolean column per bucket, for every frame (unusable frames in none)."""
    cfg = cfg or BucketConfig()
    t = cfg.thresholds
    rule = t.relation
    usable = np.asarray(features["usable"], dtype=bool)
    accel = np.asarray(features["accel"], dtype=float)
    lateral = np.abs(np.asarray(features["lateral"], dtype=float))
    kind = np.asarray(features["leading_type"])
    distance = np.asarray(features["leading_distance"], dtype=float)
    yaw = np.abs(wrap_angle(np.asarray(features["leading_yaw"], dtype=float)))
    vehicle = kind == "vehicle"
    b = t.accel_bins
    out = {
        "accel_strong_brake": (accel >= b[0]) & (accel < b[1]),
        "accel_brake": (accel >= b[1]) & (accel < b[2]),
        "accel_gentle": (accel >= b[3]) & (accel < b[4]),
        "accel_strong": (accel >= b[4]) & (accel < b[5]),
        "start_from_stop": (np.asarray(features["speed"]) < t.start_speed)
        & (
            (np.asarray(features["target_speed"]) > t.start_target)
            | (np.asarray(features["travel"], dtype=float) >= t.start_travel)
        ),
        "steer_slight": (lateral >= t.steer_slight[0]) & (lateral < t.steer_slight[1]),
        "steer_strong": lateral >= t.steer_strong,
        "vehicle_oncoming": vehicle & rule.oncoming(yaw),
        "vehicle_crossing": vehicle & rule.crossing(yaw),
        "vehicle_leading": vehicle & rule.leading(yaw, distance),
        "stop_sign": kind == "stop_sign",
        "red_light": kind == "red_light",
        "walker": kind == "walker",
        "swerving": np.asarray(features["changed_route"], dtype=bool),
        "all": np.ones(len(usable), dtype=bool),
    }
    return {name: column & usable for name, column in out.items()}
