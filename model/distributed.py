"""One process per device: the ranks of a torchrun launch, the device each one trains on, and the
few collectives the trainer needs (a mean for the logged losses, a sum for validation, a barrier
while rank 0 builds what all ranks read)."""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

from datagen.errors import InputError


@dataclass(frozen=True)
class Ranks:
    rank: int = 0
    world: int = 1
    local: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


def init_distributed() -> Ranks:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Ranks()
    dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return Ranks(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))


def close_distributed(ranks: Ranks) -> None:
    if ranks.world > 1:
        dist.destroy_process_group()


def pick_device(name: str, ranks: Ranks) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        if not torch.cuda.is_available():
            raise InputError("--device cuda: no CUDA device here")
        torch.cuda.set_device(ranks.local)
        return torch.device("cuda", ranks.local)
    return torch.device(name)


def cores() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def cpu_threads(workers: int) -> int:
    """Torch threads for a CPU rank: the cores this rank's share leaves after its loader workers.
    Oversubscribed OpenMP threads spin against each other: on 2 loaded cores a tiny-model step
    took 1.3 s with 2 threads and 0.06 s with 1."""
    per_rank = cores() // max(1, int(os.environ.get("LOCAL_WORLD_SIZE", "1")))
    return max(1, per_rank - workers)


def mean_across_ranks(values: torch.Tensor, ranks: Ranks) -> list[float]:
    """The ranks' mean of `values`, read back to the host (a device sync: call it rarely)."""
    return (sum_across_ranks(values, ranks) / ranks.world).tolist()


def sum_across_ranks(values: torch.Tensor, ranks: Ranks) -> torch.Tensor:
    values = values.detach().double().clone()
    if ranks.world > 1:
        dist.all_reduce(values)
    return values


def barrier(ranks: Ranks) -> None:
    if ranks.world > 1:
        dist.barrier()
