"""The weighted bucket sampler: an epoch is `epoch_size` draws whose bucket shares equal the weights.

Per epoch (seeded by (seed, epoch)) the number of draws of each bucket is its weight times the epoch
size, rounded by largest remainders so the counts add up exactly; the draws are shuffled; each draw
takes the next frame of its bucket's own permutation, which carries over between epochs, so every
frame of a bucket is seen once before any is seen twice. (The public SimLingo sampler weights
samples instead, so a big bucket gets more than its weight; here the weight is the share.)

Every DDP rank takes a disjoint, equal-length, strided slice of the same epoch list. Under a
DataLoader the sampler runs in the main process and the loader hands each index to one of its
workers (tests/test_dataset.py checks every draw arrives once); iterated inside a worker itself (an
IterableDataset around it), it strides by worker too. `state_dict()` records the epoch and how many
draws were consumed, so a run resumes mid-epoch exactly, also on another number of ranks.
"""

from __future__ import annotations

import numpy as np
from torch.utils.data import Sampler, get_worker_info

from buckets.definitions import EPOCH_FRACTION


class BucketSampler(Sampler[int]):
    def __init__(
        self,
        membership: dict[str, np.ndarray],
        weights: dict[str, float],
        *,
        epoch_size: int | None = None,
        seed: int = 0,
        rank: int = 0,
        world_size: int = 1,
    ) -> None:
        names = [n for n in membership if weights.get(n, 0.0) > 0 and np.asarray(membership[n]).any()]
        if not names:
            raise ValueError("no bucket with a positive weight has any frame")
        self.names = names
        self.members = [np.flatnonzero(np.asarray(membership[n], dtype=bool)) for n in names]
        w = np.array([weights[n] for n in names], dtype=float)
        self.shares = w / w.sum()
        usable = np.unique(np.concatenate(self.members))
        self.epoch_size = int(
            epoch_size if epoch_size is not None else max(1, round(EPOCH_FRACTION * len(usable)))
        )
        self.seed, self.rank, self.world_size = seed, rank, world_size
        self.epoch = 0
        self.consumed = 0  # draws of this epoch already handed out, over all ranks and workers

    # -- the epoch list ----------------------------------------------------------------------------

    def counts(self) -> np.ndarray:
        """Draws per bucket in one epoch: the shares times the epoch size, largest remainders."""
        raw = self.shares * self.epoch_size
        counts = np.floor(raw).astype(int)
        short = self.epoch_size - counts.sum()
        counts[np.argsort(-(raw - counts), kind="stable")[:short]] += 1
        return counts

    def epoch_draws(self, epoch: int) -> tuple[np.ndarray, np.ndarray]:
        """(frame index, bucket index into `names`) of every draw of `epoch`, in draw order; the
        same on every rank."""
        counts = self.counts()
        rng = np.random.default_rng([self.seed, epoch])
        order = rng.permutation(np.repeat(np.arange(len(self.names)), counts))
        out = np.empty(self.epoch_size, dtype=np.int64)
        for b, members in enumerate(self.members):
            slots = np.flatnonzero(order == b)
            out[slots] = self._take(b, members, epoch, counts[b])
        return out, order

    def epoch_list(self, epoch: int) -> np.ndarray:
        """All frame indices of `epoch`, in draw order."""
        return self.epoch_draws(epoch)[0]

    def _take(self, b: int, members: np.ndarray, epoch: int, count: int) -> np.ndarray:
        """The next `count` frames of bucket b's permutation sequence at `epoch`: permutations of
        the bucket drawn one after another (seeded per bucket and round), read from where the
        epochs before left off."""
        start = epoch * count  # every epoch draws the same count from each bucket
        n = len(members)
        idx = np.arange(start, start + count)
        rounds = idx // n
        out = np.empty(count, dtype=np.int64)
        for r in np.unique(rounds):
            perm = np.random.default_rng([self.seed, 1_000_003, b, int(r)]).permutation(n)
            sel = rounds == r
            out[sel] = members[perm[idx[sel] - r * n]]
        return out

    # -- torch Sampler -----------------------------------------------------------------------------

    def set_epoch(self, epoch: int) -> None:
        if epoch != self.epoch:
            self.epoch, self.consumed = epoch, 0

    def _slots(self) -> tuple[int, int]:
        """This reader's position among all readers (ranks x DataLoader workers) and their count."""
        info = get_worker_info()
        workers, worker = (info.num_workers, info.id) if info is not None else (1, 0)
        return self.rank * workers + worker, self.world_size * workers

    def __len__(self) -> int:
        return self._remaining_per_reader(self.world_size)

    def _remaining_per_reader(self, readers: int) -> int:
        return (
            self.epoch_size - self.consumed
        ) // readers  # equal length: the last partial stride is dropped

    def __iter__(self):
        for row, _ in self.keyed():
            yield row

    def keyed(self):
        """This reader's draws as (frame index, draw number): the number is the draw's place in the
        whole run (epoch x epoch size + position in the epoch), the same on every rank and after a
        resume, so a choice made per draw (which camera a frame is seen through) can be seeded by it
        and differs each time the frame is drawn again."""
        slot, readers = self._slots()
        items = self.epoch_list(self.epoch)[self.consumed :]
        n = self._remaining_per_reader(readers)
        base = self.epoch * self.epoch_size + self.consumed
        for k in range(n):
            position = k * readers + slot
            yield int(items[position]), base + position

    def advance(self, draws: int) -> None:
        """Record that `draws` more draws of this epoch were consumed (all ranks together)."""
        self.consumed = min(self.epoch_size, self.consumed + draws)

    def state_dict(self) -> dict:
        return {
            "epoch": self.epoch,
            "consumed": self.consumed,
            "seed": self.seed,
            "epoch_size": self.epoch_size,
        }

    def load_state_dict(self, state: dict) -> None:
        if state["seed"] != self.seed or state["epoch_size"] != self.epoch_size:
            raise ValueError("the sampler state belongs to another seed or epoch size")
        self.epoch, self.consumed = int(state["epoch"]), int(state["consumed"])


class KeyedDraws(Sampler[tuple[int, int]]):
    """A BucketSampler handing a DataLoader (frame index, draw number) pairs (see `keyed`); the
    trainer keeps driving the sampler itself (advance, set_epoch, state_dict)."""

    def __init__(self, sampler: BucketSampler) -> None:
        self.sampler = sampler

    def __len__(self) -> int:
        return len(self.sampler)

    def __iter__(self):
        return self.sampler.keyed()
