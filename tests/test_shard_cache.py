"""The shards a loader process keeps open: never more than the cap, least recently used out, an
evicted shard reopened with the same bytes, and a shard in use never closed under its reader."""

from __future__ import annotations

import os
import threading

import numpy as np
import pytest

from datagen.errors import InputError
from model.shard_cache import ShardCache


@pytest.fixture
def files(tmp_path):
    paths = []
    for k in range(12):
        path = tmp_path / f"shard{k}.mcap"
        path.write_bytes(bytes([k]) * (1000 + k))
        paths.append(path)
    return paths


def open_descriptors() -> int:
    return len(os.listdir("/proc/self/fd"))


def test_the_cache_never_holds_more_than_its_cap_and_reopens_evicted_shards(files):
    cache = ShardCache(files, cap=3)
    before = open_descriptors()
    rng = np.random.default_rng(0)
    for code in rng.integers(0, len(files), 400).tolist():
        with cache.use(code) as mapped:
            assert mapped[:] == files[code].read_bytes()  # reopened after an eviction: the same bytes
        assert len(cache) <= 3
        assert open_descriptors() - before <= 3  # one descriptor per mapping, none per closed shard
    assert cache.opened > len(files)  # shards were evicted and opened again
    cache.close()
    assert len(cache) == 0 and open_descriptors() == before


def test_the_least_recently_used_shard_goes_first(files):
    cache = ShardCache(files, cap=2)
    for code in (0, 1, 0, 2):  # 1 is the least recently used when 2 comes in
        with cache.use(code):
            pass
    assert cache.opened == 3
    with cache.use(0):
        pass
    assert cache.opened == 3  # 0 stayed open
    with cache.use(1):
        pass
    assert cache.opened == 4  # 1 had gone


def test_a_shard_evicted_while_in_use_stays_readable_until_its_reader_is_done(files):
    cache = ShardCache(files, cap=1)
    with cache.use(0) as first:
        with cache.use(1):  # evicts 0 from the cache while it is pinned
            assert len(cache) == 1
            assert first[:4] == bytes([0]) * 4  # still mapped
    assert first.closed  # closed by its last reader


def test_threads_sharing_a_small_cache_read_the_right_bytes(files):
    cache = ShardCache(files, cap=2)
    wrong = []

    def read(seed: int) -> None:
        for code in np.random.default_rng(seed).integers(0, len(files), 300).tolist():
            with cache.use(code) as mapped:
                if mapped[0] != code or len(mapped) != 1000 + code:
                    wrong.append(code)

    threads = [threading.Thread(target=read, args=(s,)) for s in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not wrong and len(cache) <= 2


def test_a_missing_or_empty_shard_is_one_line_naming_it(files, tmp_path):
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    cache = ShardCache([tmp_path / "none.mcap", empty])
    with pytest.raises(InputError, match="none.mcap: cannot open"):
        with cache.use(0):
            pass
    with pytest.raises(InputError, match="empty.mcap: cannot map"):
        with cache.use(1):
            pass
    with pytest.raises(InputError, match="at least 1"):
        ShardCache(files, cap=0)
