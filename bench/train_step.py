"""Training step speed of the model on the CPU: optimiser steps/s and samples/s.

One AdamW step (forward, MSE loss, backward, clipping, update) on a synthetic batch of 512x256
front images with labels, per model size, batch size and torch thread count. Data loading is
bench/loader.py's business; this is the model's share of a training step. On 2 cores, with the
loader's worker on one of them, the trainer gives the model the other (model/train.py
cpu_threads), so the 1-thread rows are the ones a `drivebuckets train` on this machine sees.
"""

from __future__ import annotations

import argparse
import time

import torch

from model.model import build_model, count_parameters, model_config


def batch(n: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return {
        # Channels-last, the layout model.dataset.collate hands out.
        "image": torch.randint(0, 256, (n, 3, 256, 512), dtype=torch.uint8, generator=g).contiguous(
            memory_format=torch.channels_last
        ),
        "target_points": torch.randn(n, 2, 2, generator=g) * 20,
        "speed": torch.rand(n, generator=g) * 10,
        "path": torch.randn(n, 20, 2, generator=g),
        "waypoints": torch.randn(n, 10, 2, generator=g),
    }


def steps_per_s(size: str, batch_size: int, threads: int, seconds: float) -> float:
    torch.set_num_threads(threads)
    model = build_model(model_config(size))
    optimiser = torch.optim.AdamW(model.parameter_groups(0.1), lr=1e-4)
    data = batch(batch_size)

    def step() -> None:
        loss = model(data)["loss"]
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimiser.step()

    for _ in range(3):  # warm-up: allocator, autograd graph caches
        step()
    done, started = 0, time.perf_counter()
    while time.perf_counter() - started < seconds or done < 3:
        step()
        done += 1
    return done / (time.perf_counter() - started)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="measured time per row")
    parser.add_argument("--small", action="store_true", help="also the small model (slow on a CPU)")
    args = parser.parse_args()
    rows = [("tiny", b, t) for b in (16, 64) for t in (1, 2)]
    if args.small:
        rows += [("small", 4, t) for t in (1, 2)]
    print(f"  {'model':<6} {'params':>8} {'batch':>6} {'threads':>8} {'steps/s':>9} {'samples/s':>10}")
    for size, b, threads in rows:
        rate = steps_per_s(size, b, threads, args.seconds)
        params = count_parameters(build_model(model_config(size))) / 1e6
        print(f"  {size:<6} {params:>7.2f}M {b:>6} {threads:>8} {rate:>9.1f} {rate * b:>10.0f}")


if __name__ == "__main__":
    main()
