"""Training step speed of the model: optimiser steps/s and samples/s, on the CPU or a CUDA GPU.

One AdamW step (forward, MSE loss, backward, clipping, update) on a synthetic batch of 512x256
front images with labels, per model size, batch size and torch thread count. Data loading is
bench/loader.py's business; this is the model's share of a training step. On 2 cores, with the
loader's worker on one of them, the trainer gives the model the other (model/distributed.py
cpu_threads), so the 1-thread rows are the ones a `drivebuckets train` on this machine sees.

`--device cuda`: the step as the trainer takes it on a GPU (bf16 autocast, fused AdamW), for
tiny, small and base at a batch each, with the peak GPU memory; refused in one line where torch
sees no CUDA device.
"""

from __future__ import annotations

import argparse
import sys
import time

import torch

from model.model import build_model, count_parameters, model_config

CUDA_BATCHES = {"tiny": 64, "small": 32, "base": 8}


def batch(n: int, device: torch.device) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    data = {
        # Channels-last, the layout model.dataset.collate hands out.
        "image": torch.randint(0, 256, (n, 3, 256, 512), dtype=torch.uint8, generator=g).contiguous(
            memory_format=torch.channels_last
        ),
        "target_points": torch.randn(n, 2, 2, generator=g) * 20,
        "speed": torch.rand(n, generator=g) * 10,
        "accel": torch.randn(n, generator=g),
        "path": torch.randn(n, 20, 2, generator=g),
        "waypoints": torch.randn(n, 10, 2, generator=g),
    }
    return {k: v.to(device) for k, v in data.items()}


def steps_per_s(size: str, batch_size: int, threads: int, seconds: float, device: torch.device) -> float:
    torch.set_num_threads(threads)
    model = build_model(model_config(size)).to(device)
    cuda = device.type == "cuda"
    optimiser = torch.optim.AdamW(model.parameter_groups(0.1), lr=1e-4, fused=cuda)
    autocast = torch.autocast("cuda", dtype=torch.bfloat16, enabled=cuda)
    data = batch(batch_size, device)

    def step() -> None:
        with autocast:
            loss = model(data)["loss"]
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimiser.step()

    for _ in range(3):  # warm-up: allocator, autograd graph caches, cuDNN's choice of kernels
        step()
    if cuda:
        torch.cuda.synchronize()
    done, started = 0, time.perf_counter()
    while time.perf_counter() - started < seconds or done < 3:
        step()
        done += 1
        if cuda and done % 10 == 0:
            torch.cuda.synchronize()  # the clock measures finished steps, not queued ones
    if cuda:
        torch.cuda.synchronize()
    return done / (time.perf_counter() - started)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="measured time per row")
    parser.add_argument("--small", action="store_true", help="CPU: also the small model (slow)")
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    args = parser.parse_args()
    if args.device == "cuda" and not torch.cuda.is_available():
        print("bench/train_step.py --device cuda: no CUDA device here (torch sees none)", file=sys.stderr)
        sys.exit(2)
    device = torch.device(args.device)
    if device.type == "cuda":
        rows = [(size, b, 1) for size, b in CUDA_BATCHES.items()]
        print(f"  {torch.cuda.get_device_name()}, bf16 autocast, fused AdamW")
    else:
        rows = [("tiny", b, t) for b in (16, 64) for t in (1, 2)]
        rows += [("small", 4, t) for t in (1, 2)] if args.small else []
    head = f"{'steps/s':>9} {'samples/s':>10} {'GPU GB':>7}"
    print(f"  {'model':<6} {'params':>8} {'batch':>6} {'threads':>8} {head}")
    for size, b, threads in rows:
        if device.type == "cuda":
            torch.cuda.reset_peak_memory_stats()
        rate = steps_per_s(size, b, threads, args.seconds, device)
        params = count_parameters(build_model(model_config(size))) / 1e6
        memory = f"{torch.cuda.max_memory_allocated() / 1e9:7.1f}" if device.type == "cuda" else f"{'':>7}"
        print(f"  {size:<6} {params:>7.2f}M {b:>6} {threads:>8} {rate:>9.1f} {rate * b:>10.0f} {memory}")


if __name__ == "__main__":
    main()
