"""Bucket tags and the weighted bucket sampler."""

from __future__ import annotations

import math

import numpy as np
import pytest

from buckets.definitions import DEFAULT_WEIGHTS, BucketConfig, tag
from buckets.sampler import BucketSampler
from datagen.errors import InputError


def frames(**columns):
    n = len(next(iter(columns.values())))
    base = {
        "usable": [True] * n,
        "accel": [0.0] * n,
        "speed": [5.0] * n,
        "target_speed": [5.0] * n,
        "lateral": [0.0] * n,
        "travel": [12.5] * n,
        "leading_type": ["none"] * n,
        "leading_distance": [0.0] * n,
        "leading_yaw": [0.0] * n,
        "changed_route": [False] * n,
    }
    base.update(columns)
    return {k: np.asarray(v) for k, v in base.items()}


def test_tags_follow_the_rules_on_hand_made_labels():
    f = frames(
        accel=[-7.0, -2.0, 0.0, 2.0, 6.0, 0.0, 0.0, 0.0, 0.0],
        speed=[5, 5, 0.2, 5, 5, 0.2, 5, 5, 5],
        target_speed=[5, 5, 3.0, 5, 5, 0.3, 5, 5, 5],
        lateral=[0, 0, 0, 0, 0, 0, 0.05, 1.0, -3.0],
        travel=[12, 12, 0.1, 12, 12, 0.0, 12, 12, 12],
    )
    t = tag(f)
    assert t["accel_strong_brake"].tolist() == [1, 0, 0, 0, 0, 0, 0, 0, 0]
    assert t["accel_brake"].tolist() == [0, 1, 0, 0, 0, 0, 0, 0, 0]
    assert t["accel_gentle"].tolist() == [0, 0, 0, 1, 0, 0, 0, 0, 0]
    assert t["accel_strong"].tolist() == [0, 0, 0, 0, 1, 0, 0, 0, 0]
    assert t["start_from_stop"].tolist() == [0, 0, 1, 0, 0, 0, 0, 0, 0]  # stopped, but the expert wants to go
    # Standing before a start: the target still zero, but the ego moves off within the 2.5 s ahead.
    starts = tag(
        frames(speed=[0.0, 0.0, 0.0, 3.0], target_speed=[0.0, 0.0, 0.0, 3.0], travel=[0.0, 0.4, 2.0, 9.0])
    )
    assert starts["start_from_stop"].tolist() == [0, 0, 1, 0]  # 0.5 m ahead is a start, 0.4 m is not
    assert t["steer_slight"].tolist() == [0, 0, 0, 0, 0, 0, 0, 1, 0]
    assert t["steer_strong"].tolist() == [0, 0, 0, 0, 0, 0, 0, 0, 1]
    v = frames(
        leading_type=["vehicle", "vehicle", "vehicle", "vehicle", "walker", "red_light", "stop_sign"],
        leading_yaw=[math.pi - 0.2, -math.pi + 0.3, 1.2, 0.1, 0, 0, 0],
        leading_distance=[10, 10, 10, 20, 5, 5, 5],
        changed_route=[0, 0, 0, 0, 0, 0, 1],
    )
    t = tag(v)
    assert t["vehicle_oncoming"].tolist() == [1, 1, 0, 0, 0, 0, 0]
    assert t["vehicle_crossing"].tolist() == [0, 0, 1, 0, 0, 0, 0]
    assert t["vehicle_leading"].tolist() == [0, 0, 0, 1, 0, 0, 0]
    assert t["walker"].tolist() == [0, 0, 0, 0, 1, 0, 0] and t["red_light"][5] and t["stop_sign"][6]
    assert t["swerving"].tolist() == [0, 0, 0, 0, 0, 0, 1] and t["all"].all()
    unusable = tag(frames(accel=[-7.0], usable=[False]))
    assert not any(col[0] for col in unusable.values())  # filtered frames are in no bucket


def test_config_overrides_and_refuses_bad_files(tmp_path):
    good = tmp_path / "b.toml"
    good.write_text(
        "[thresholds]\nleading_distance = 20.0\nsteer_slight = [0.2, 1.5]\n[weights]\nwalker = 0.5\n"
    )
    cfg = BucketConfig.load(good)
    assert cfg.thresholds.leading_distance == 20.0 and cfg.thresholds.steer_slight == (0.2, 1.5)
    assert cfg.weights["walker"] == 0.5 and cfg.weights["all"] == DEFAULT_WEIGHTS["all"]
    for text, problem in [
        ("[weights]\nbananas = 1", "weights.bananas"),
        ("[thresholds]\nstart_speed = 'x'", "number"),
        ("colour = 3", "unknown key 'colour'"),
    ]:
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        with pytest.raises(InputError, match=problem):
            BucketConfig.load(bad)


def membership(sizes: dict[str, int], n: int = 60_000, seed: int = 0) -> dict[str, np.ndarray]:
    """Disjoint buckets of the given sizes among n frames (the rest in none)."""
    order = np.random.default_rng(seed).permutation(n)
    out, start = {}, 0
    for name, size in sizes.items():
        m = np.zeros(n, dtype=bool)
        m[order[start : start + size]] = True
        out[name] = m
        start += size
    return out


def test_realised_shares_match_the_weights_whatever_the_bucket_sizes():
    sizes = {"tiny": 12, "small": 300, "mid": 5_000, "huge": 50_000}
    weights = {"tiny": 0.1, "small": 0.2, "mid": 0.3, "huge": 0.4}
    m = membership(sizes)
    sampler = BucketSampler(m, weights, epoch_size=10_000, seed=3)
    buckets = np.concatenate([sampler.epoch_draws(epoch)[1] for epoch in range(10)])  # 100,000 draws
    for b, name in enumerate(sampler.names):
        assert abs((buckets == b).mean() - weights[name]) <= 0.01
    draws = np.concatenate([sampler.epoch_list(epoch) for epoch in range(10)])
    assert m["tiny"][draws].mean() == pytest.approx(0.1, abs=0.01)  # 12 frames, a tenth of all draws
    counts = sampler.counts()
    assert counts.sum() == 10_000 and counts.tolist() == [1_000, 2_000, 3_000, 4_000]


def test_each_frame_of_a_bucket_is_seen_once_before_any_twice():
    m = membership({"tiny": 7, "rest": 5_000}, n=6_000)
    sampler = BucketSampler(m, {"tiny": 0.5, "rest": 0.5}, epoch_size=10, seed=1)
    seen = []
    for epoch in range(7):  # 5 tiny draws per epoch: 35 draws of 7 frames, 5 full rounds
        idx, bucket = sampler.epoch_draws(epoch)
        seen += idx[bucket == sampler.names.index("tiny")].tolist()
    tiny = set(np.flatnonzero(m["tiny"]).tolist())
    rounds = [seen[k : k + 7] for k in range(0, 35, 7)]
    assert all(set(r) == tiny for r in rounds)  # every round is the whole bucket: no repeats before that


@pytest.mark.parametrize("ranks", [1, 2, 4])
def test_rank_slices_are_disjoint_and_cover_the_epoch(ranks):
    m = membership({"a": 400, "b": 4_000}, n=10_000)
    samplers = [
        BucketSampler(m, {"a": 0.3, "b": 0.7}, epoch_size=1_003, seed=5, rank=r, world_size=ranks)
        for r in range(ranks)
    ]
    slices = [list(s) for s in samplers]
    assert len({len(s) for s in slices}) == 1  # equal length, as DDP needs
    flat = [i for s in slices for i in s]
    positions = set()
    full = samplers[0].epoch_list(0)
    for r, s in enumerate(slices):
        assert s == [int(x) for x in full[r::ranks][: len(s)]]
        positions |= {r + k * ranks for k in range(len(s))}
    assert len(positions) == len(flat) == 1_003 - 1_003 % ranks  # disjoint draws, all but the last stride


def test_resume_mid_epoch_yields_exactly_the_rest_even_on_more_ranks():
    m = membership({"a": 100, "b": 9_000}, n=10_000)
    weights = {"a": 0.5, "b": 0.5}
    full = BucketSampler(m, weights, epoch_size=2_000, seed=9)
    full.set_epoch(2)
    expected = full.epoch_list(2)
    first = BucketSampler(m, weights, epoch_size=2_000, seed=9)
    first.set_epoch(2)
    taken = [i for _, i in zip(range(700), first, strict=False)]
    first.advance(700)
    state = first.state_dict()
    resumed = BucketSampler(m, weights, epoch_size=2_000, seed=9)
    resumed.load_state_dict(state)
    assert taken + list(resumed) == expected.tolist()
    two = [BucketSampler(m, weights, epoch_size=2_000, seed=9, rank=r, world_size=2) for r in range(2)]
    for s in two:
        s.load_state_dict(state)
    merged = [x for pair in zip(*[list(s) for s in two], strict=True) for x in pair]
    assert merged == expected[700:].tolist()
    with pytest.raises(ValueError):
        BucketSampler(m, weights, epoch_size=1_000, seed=9).load_state_dict(state)


def test_epochs_differ_and_repeat_per_seed():
    m = membership({"a": 500, "b": 5_000}, n=8_000)
    a = BucketSampler(m, {"a": 0.5, "b": 0.5}, seed=1)
    b = BucketSampler(m, {"a": 0.5, "b": 0.5}, seed=1)
    assert np.array_equal(a.epoch_list(3), b.epoch_list(3))
    assert not np.array_equal(a.epoch_list(3), a.epoch_list(4))
    assert a.epoch_size == round(650 / 2900 * len(np.flatnonzero(m["a"] | m["b"])))
