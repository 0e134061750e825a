"""Fuzzing the readers of what users hand the commands (issue 23): route files, map specs and bucket
configs generated valid, then mutated (keys dropped or misspelt, types swapped, numbers made huge,
negative, nan or inf, strings cut short, bytes flipped), and shards cut short or bit-flipped at
random offsets.

The property, per example: the reader returns a result, or raises InputError whose message is one
line naming the file (which `drivebuckets` prints with exit status 2); anything else would be a
traceback. The file read is never changed. Bounded in examples and derandomised, so the suite takes
seconds and fails the same way on every machine; each test prints how many examples it ran.
"""

from __future__ import annotations

import hashlib
import math
import string
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from buckets.definitions import DEFAULT_WEIGHTS, BucketConfig
from buckets.index import read_shard
from datagen.errors import InputError
from datagen.maps.spec import JUNCTION_TYPES, KINDS, MapSpec
from datagen.routes.file import RouteFile
from datagen.shards.reader import ShardReader, is_complete
from datagen.toml_io import parse_toml

FUZZ = settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

ANY_VALUE = st.one_of(
    st.booleans(),
    st.integers(-(2**63), 2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(string.printable, max_size=8),
    st.lists(st.integers(-5, 5), max_size=3),
    st.dictionaries(st.text(string.ascii_lowercase, min_size=1, max_size=6), st.integers(-5, 5), max_size=2),
)
ODD_NUMBERS = st.sampled_from([math.nan, math.inf, -math.inf, -1, -1e9, 1e300, 2**63 - 1, 0, 0.5])


def _slots(doc: Any) -> list[tuple[Any, Any]]:
    """Every (container, key) in a parsed TOML document, tables and arrays alike, depth first."""
    items = doc.items() if isinstance(doc, dict) else enumerate(doc)
    out = []
    for key, value in list(items):
        out.append((doc, key))
        if isinstance(value, (dict, list)):
            out += _slots(value)
    return out


def _typo(data: st.DataObject, key: str) -> str:
    """A key misspelt as a person would: a letter doubled, dropped or swapped."""
    if not key:
        return "x"
    i = data.draw(st.integers(0, len(key) - 1))
    return data.draw(st.sampled_from([key[:i] + key[i] + key[i:], key[:i] + key[i + 1 :] or "x", key + "s"]))


def mutate(data: st.DataObject, doc: dict) -> dict:
    """One to three edits of a valid document, each at a random place in it."""
    for _ in range(data.draw(st.integers(1, 3))):
        slots = _slots(doc)
        if not slots:
            break
        container, key = data.draw(st.sampled_from(slots))
        value = container[key]
        edit = data.draw(st.sampled_from(["drop", "rename", "swap", "number", "truncate"]))
        if edit == "drop":
            del container[key]
        elif edit == "rename" and isinstance(container, dict):
            container[_typo(data, key)] = container.pop(key)
        elif edit == "number" or (edit == "truncate" and not isinstance(value, str)):
            container[key] = data.draw(ODD_NUMBERS)
        elif edit == "truncate":
            container[key] = value[: data.draw(st.integers(0, max(0, len(value) - 1)))]
        else:
            container[key] = data.draw(ANY_VALUE)
    return doc


def flip_bytes(data: st.DataObject, blob: bytes) -> bytes:
    """`blob` with a few bytes replaced at random offsets (may leave invalid UTF-8 or TOML)."""
    out = bytearray(blob)
    for _ in range(data.draw(st.integers(0, 3))):
        if out:
            out[data.draw(st.integers(0, len(out) - 1))] = data.draw(st.integers(0, 255))
    return bytes(out)


def toml_bytes(data: st.DataObject, doc: dict) -> bytes:
    try:
        text = tomli_w.dumps(mutate(data, doc)).encode()
    except (TypeError, ValueError):  # a mutation TOML cannot write (an array of tables and values)
        text = b"[broken\n"
    return flip_bytes(data, text)


class Outcomes:
    """Per reader: how many examples gave a result and how many a one-line InputError."""

    def __init__(self) -> None:
        self.counts: Counter[str] = Counter()

    def run(self, path: Path, read: Callable[[Path], object]) -> None:
        before = hashlib.sha256(path.read_bytes()).hexdigest()
        try:
            read(path)
            self.counts["valid"] += 1
        except InputError as exc:
            message = str(exc)
            assert "\n" not in message and str(path) in message, message
            self.counts["refused"] += 1
        assert hashlib.sha256(path.read_bytes()).hexdigest() == before  # nothing written changes

    def report(self, capsys, reader: str) -> None:
        total = sum(self.counts.values())
        with capsys.disabled():
            print(
                f"\n  fuzz {reader}: {total} examples, {self.counts['valid']} valid, "
                f"{self.counts['refused']} refused with one line, 0 tracebacks"
            )
        assert self.counts["refused"] > 0


def fuzz_files(tmp_path: Path, name: str, documents, read: Callable[[Path], object]) -> Outcomes:
    """Write each mutated document to one file and read it back with `read`."""
    path = tmp_path / name
    outcomes = Outcomes()

    @FUZZ
    @given(data=st.data())
    def one(data):
        path.write_bytes(toml_bytes(data, data.draw(documents)))
        outcomes.run(path, read)

    one()
    return outcomes


def test_fuzz_route_files(routes, tmp_path, capsys):
    texts = [p.read_text() for p in sorted(routes.glob("*.toml"))]
    documents = st.sampled_from(texts).map(lambda text: parse_toml(text, "fixture"))
    fuzz_files(tmp_path, "route.toml", documents, RouteFile.load).report(capsys, "route files")


MAP_SPECS = st.builds(
    lambda kind, seed, size, lanes, speeds, shares, sidewalks: {
        "map": {
            "kind": kind,
            "seed": seed,
            "size": size if kind != "highway" else min(size, 4),
            "block": 150.0 if kind != "highway" else 1000.0,
            "lanes": sorted(lanes),
            "speeds_kmh": sorted(speeds) if kind != "highway" else [80.0, 120.0],
            "junctions": shares,
            "sidewalks": sidewalks,
        }
    },
    st.sampled_from(KINDS),
    st.integers(0, 1000),
    st.integers(2, 12),
    st.lists(st.integers(1, 3), min_size=2, max_size=2),
    st.lists(st.sampled_from([30.0, 40.0, 50.0, 60.0]), min_size=2, max_size=2),
    st.dictionaries(st.sampled_from(JUNCTION_TYPES), st.floats(0.1, 1.0), min_size=1),
    st.booleans(),
)


def test_fuzz_map_specs(tmp_path, capsys):
    fuzz_files(tmp_path, "spec.toml", MAP_SPECS, MapSpec.load).report(capsys, "map specs")


BUCKET_CONFIGS = st.builds(
    lambda distance, slight, weights, fraction: {
        "thresholds": {"leading_distance": distance, "steer_slight": sorted(slight)},
        "weights": weights,
        "epoch_fraction": fraction,
    },
    st.floats(1.0, 100.0),
    st.lists(st.floats(0.0, 5.0), min_size=2, max_size=2, unique=True),
    st.dictionaries(st.sampled_from(sorted(DEFAULT_WEIGHTS)), st.floats(0.01, 1.0), min_size=1),
    st.floats(0.01, 2.0),
)


def test_fuzz_bucket_configs(tmp_path, capsys):
    fuzz_files(tmp_path, "buckets.toml", BUCKET_CONFIGS, BucketConfig.load).report(capsys, "bucket configs")


def _read_whole_shard(path: Path) -> None:
    """What collect, buckets build and view read of a shard: completeness, the index's features and
    route facts, every label, and the first frame's image."""
    is_complete(path)
    read_shard(path, path.name)
    with ShardReader(path) as reader:
        labels = reader.labels()
        if labels:
            reader.image(reader.log_time(labels[0]["time"]))


def test_fuzz_shards(train_index, tmp_path, capsys):
    shard = sorted(train_index.parent.rglob("*.mcap"))[0]
    blob = shard.read_bytes()
    path = tmp_path / "shard.mcap"
    outcomes = Outcomes()

    @settings(FUZZ, max_examples=60)
    @given(data=st.data())
    def one(data):
        if data.draw(st.booleans()):
            broken = blob[: data.draw(st.integers(0, len(blob) - 1))]
        else:
            broken = bytearray(blob)
            for _ in range(data.draw(st.integers(1, 8))):
                broken[data.draw(st.integers(0, len(blob) - 1))] ^= 1 << data.draw(st.integers(0, 7))
        path.write_bytes(bytes(broken))
        outcomes.run(path, _read_whole_shard)

    one()
    outcomes.report(capsys, "shards")
