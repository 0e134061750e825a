"""The shards one process has open: memory-mapped, at most `cap` of them, least recently used out.

A loader worker at dataset scale visits shards all over the index; keeping each one open once
touched would pass the usual limit of 1,024 open files within an epoch, each mapping holding one
descriptor (Python's mmap keeps a duplicate of the file's) and its touched pages. Opening a shard
here is one open and one mmap (~20 us): everything else a sample needs is in the sample table
(model/samples.py), so an evicted shard costs nothing to open again.

Decoding threads share a process's cache. A shard is pinned while a thread reads from it; one
evicted while pinned leaves the cache at once and is closed by its last reader, so the cache never
holds more than `cap` shards and a reader never sees its mapping closed under it.
"""

from __future__ import annotations

import mmap
import os
import threading
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from datagen.errors import InputError

DEFAULT_CAP = 64  # 64 descriptors and mappings per process: far below 1,024 with 8 workers a rank


@dataclass
class _Entry:
    map: mmap.mmap
    pins: int = 0
    evicted: bool = False


class ShardCache:
    def __init__(self, paths: Sequence[Path], cap: int = DEFAULT_CAP) -> None:
        if cap < 1:
            raise InputError(f"open shards {cap}: at least 1")
        self.paths, self.cap = paths, cap
        self._open: OrderedDict[int, _Entry] = OrderedDict()
        self._lock = threading.Lock()
        self.opened = 0  # shards mapped so far, reopenings included

    def __len__(self) -> int:
        return len(self._open)

    @contextmanager
    def use(self, code: int) -> Iterator[mmap.mmap]:
        """Shard `code` mapped, pinned open for the `with` block."""
        entry = self._pin(code)
        try:
            yield entry.map
        finally:
            with self._lock:
                entry.pins -= 1
                if entry.evicted and entry.pins == 0:
                    _close(entry.map)

    def _pin(self, code: int) -> _Entry:
        with self._lock:
            entry = self._open.get(code)
            if entry is None:
                entry = self._open[code] = _Entry(map_random(self.paths[code]))
                self.opened += 1
                while len(self._open) > self.cap:
                    _, old = self._open.popitem(last=False)
                    old.evicted = True
                    if old.pins == 0:
                        _close(old.map)
            else:
                self._open.move_to_end(code)
            entry.pins += 1
            return entry

    def close(self) -> None:
        """Close every shard (for a process that inherited this cache by fork, too: its copies of
        the mappings and descriptors are its own). Shards reopen on the next use."""
        for entry in self._open.values():
            entry.evicted = True
            if entry.pins == 0:
                _close(entry.map)
        self._open = OrderedDict()


def map_random(path: Path) -> mmap.mmap:
    """`path` mapped read-only for random reads. MADV_RANDOM turns the kernel's read-ahead off for
    it: a sample reads a few kilobytes at a random place of a shard, and with read-ahead a cold
    cache would read up to the device's read-ahead window for each (8 MB on this machine)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError as exc:
        raise InputError(f"{path}: cannot open the shard ({exc.strerror})") from None
    try:
        mapped = mmap.mmap(fd, 0, access=mmap.ACCESS_READ)
    except (OSError, ValueError) as exc:  # ValueError: an empty file
        raise InputError(f"{path}: cannot map the shard ({exc})") from None
    finally:
        os.close(fd)  # the mapping keeps its own duplicate
    if hasattr(mmap, "MADV_RANDOM"):
        mapped.madvise(mmap.MADV_RANDOM)
    return mapped


def window(mapped: mmap.mmap, offset: int, size: int) -> memoryview:
    """The bytes [offset, offset + size) of a map_random mapping, asked of the disk in one go
    (MADV_WILLNEED over their pages: without read-ahead a cold 30 KB JPEG would be eight reads)."""
    start = offset - offset % mmap.PAGESIZE
    if hasattr(mmap, "MADV_WILLNEED") and 0 <= start < len(mapped):
        mapped.madvise(mmap.MADV_WILLNEED, start, min(offset + size, len(mapped)) - start)
    return memoryview(mapped)[offset : offset + size]


def _close(mapped: mmap.mmap) -> None:
    try:
        mapped.close()
    except BufferError:  # a view of it is still alive somewhere: the mapping goes with that view
        pass
